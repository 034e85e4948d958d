"""The pygame joystick path end to end, with an SDL virtual joystick (no mocks)."""

from __future__ import annotations

import math

import pytest

from groundstation.input_mapping import load_mapping
from groundstation.joystick import JoystickInput, VirtualJoystick

MAPPING_TOML = """
name = "test"
[axes.vx]
index = 4
invert = true
deadband = 0.1
limit = 2.5
[axes.vy]
index = 3
limit = 2.0
[axes.yaw_rate]
index = 0
limit = 45.0
[buttons]
takeoff = 0
next_formation = 5
emergency_stop = 6
"""


@pytest.fixture
def mapping(tmp_path):
    path = tmp_path / "map.toml"
    path.write_text(MAPPING_TOML)
    return load_mapping(path)


@pytest.fixture
def stick():
    joystick = VirtualJoystick(axes=6, buttons=10)
    joystick.attach()
    yield joystick
    joystick.detach()


def test_axes_map_to_trivial_motion_through_pygame(mapping, stick):
    reader = JoystickInput(mapping)
    reader.poll()
    stick.set_axis(4, -1.0)   # full up -> +vx after inversion
    stick.set_axis(3, 0.5)    # half right -> +1 m/s vy (no expo, dead-band 0.05)
    stick.set_axis(0, 0.04)   # inside the dead-band
    sample = reader.poll()
    assert sample.connected
    vx, vy, vz = sample.motion.velocity_world
    assert vx == pytest.approx(2.5, abs=1e-3)
    assert vy == pytest.approx(2.0 * (0.5 - 0.05) / 0.95, abs=1e-3)
    assert vz == 0.0 and sample.motion.yaw_rate_rad_s == 0.0
    stick.set_axis(0, -1.0)
    assert reader.poll().motion.yaw_rate_rad_s == pytest.approx(-math.radians(45.0), rel=1e-3)


def test_button_presses_become_events_once_with_emergency_stop_first(mapping, stick):
    reader = JoystickInput(mapping)
    reader.poll()
    stick.set_axis(4, -1.0)
    stick.set_button(5, True)
    assert reader.poll().events == ["next_formation"]
    assert reader.poll().events == []          # an edge, not a level
    stick.set_button(5, False)
    stick.set_button(0, True)
    stick.set_button(6, True)
    sample = reader.poll()
    assert sample.events == ["emergency_stop", "takeoff"]
    assert sample.motion.as_array().tolist() == [0.0] * 5   # e-stop held: zero M_d
    stick.set_button(6, False)
    assert reader.poll().motion.velocity_world[0] == pytest.approx(2.5, abs=1e-3)


def test_disconnect_zeroes_motion_and_reconnect_resumes(mapping):
    stick = VirtualJoystick(axes=6, buttons=10)
    stick.attach()
    reader = JoystickInput(mapping)
    stick.set_axis(3, 1.0)
    assert reader.poll().motion.velocity_world[1] == pytest.approx(2.0, abs=1e-3)
    stick.detach()
    sample = reader.poll()
    assert not sample.connected
    assert sample.motion.as_array().tolist() == [0.0] * 5
    assert not reader.poll().connected
    again = VirtualJoystick(axes=6, buttons=10)
    again.attach()
    try:
        reader.poll()
        again.set_axis(3, -1.0)
        sample = reader.poll()
        assert sample.connected
        assert sample.motion.velocity_world[1] == pytest.approx(-2.0, abs=1e-3)
    finally:
        again.detach()
    assert not reader.poll().connected
