"""Ground-station configuration files, pure input mapping, keyboard, script and monitor view."""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest
from rich.console import Console

from formation.errors import ConfigError
from formation.spec import resolve_formation
from formation.trivial import TrivialMotion
from groundstation.autopilot import load_arena
from groundstation.input_mapping import (
    AxisMapping,
    InputMapping,
    axes_to_motion,
    default_mapping_path,
    load_mapping,
    shape_axis,
)
from groundstation.keyboard import (
    KeyAction,
    KeyboardInput,
    KeyboardState,
    key_to_action,
    strip_escape_sequences,
)
from groundstation.monitor_view import AgentStatus, MonitorSnapshot, render_monitor
from groundstation.script_input import load_script
from groundstation.sequence import load_sequence, sequences_dir


def write(tmp_path: Path, text: str, name: str = "cfg.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_mapping_loads_with_documented_limits():
    mapping = load_mapping(default_mapping_path())
    assert mapping.axes["vy"].limit == 2.5 and mapping.axes["yaw_rate"].limit == 45.0
    assert "emergency_stop" in mapping.buttons


def test_axis_shaping_is_deadband_then_expo_then_scale():
    axis = AxisMapping(index=0, deadband=0.1, expo=0.5, limit=2.0)
    assert shape_axis(0.09, axis) == 0.0
    assert shape_axis(1.0, axis) == pytest.approx(2.0)
    x = (0.55 - 0.1) / 0.9
    assert shape_axis(-0.55, axis) == pytest.approx(-2.0 * (0.5 * x + 0.5 * x**3))
    assert shape_axis(7.0, axis) == pytest.approx(2.0)   # clipped
    mapping = InputMapping(axes={"yaw_rate": AxisMapping(1, invert=True, deadband=0.0,
                                                         limit=45.0)})
    motion = axes_to_motion(mapping, [0.3, 1.0])
    assert motion.yaw_rate_rad_s == pytest.approx(-math.radians(45.0))
    assert axes_to_motion(mapping, []) == TrivialMotion()


@pytest.mark.parametrize("text, field", [
    ("[axes.vw]\nindex = 0", "axes.vw"),
    ("[axes.vx]\ninvert = true", "axes.vx.index"),
    ("[axes.vx]\nindex = -1", "axes.vx.index"),
    ("[axes.vx]\nindex = 0\ndeadband = 1.0", "axes.vx.deadband"),
    ("[axes.vx]\nindex = 0\nexpo = 2", "axes.vx.expo"),
    ("[axes.vx]\nindex = 0\nlimt = 2", "axes.vx.limt"),
    ("[buttons]\nfire = 1", "buttons.fire"),
    ("[buttons]\ntakeoff = 1\nland = 1", "buttons.land"),
    ("[axes.vx\n", "<toml>"),
])
def test_bad_mapping_names_the_field(tmp_path, text, field):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_mapping(path)
    assert err.value.field == field and str(path) in str(err.value)


def test_keyboard_keys_map_to_actions():
    def action(key: str) -> KeyAction:
        found = key_to_action(key)
        assert found is not None, key
        return found

    assert action("w").axis == "vx" and action("w").direction == 1.0
    assert action("D").axis == "vy" and action("d").direction == -1.0
    assert action(" ").event == "emergency_stop"
    assert action("n").event == "next_formation"
    assert action("c").zero and key_to_action("?") is None
    state = KeyboardState()
    assert state.apply("aaaq") == []
    assert state.values["vy"] == pytest.approx(3 * 0.2 * 2.5)
    assert state.values["yaw_rate"] == pytest.approx(9.0)
    assert state.apply("aaaaaaaa") == [] and state.values["vy"] == 2.5      # clamped
    assert state.apply("tn ") == ["emergency_stop", "takeoff", "next_formation"]
    assert all(v == 0.0 for v in state.values.values())
    assert strip_escape_sequences("\x1b[Aw\x1b[1;5Dd") == "wd"


def test_keyboard_without_a_tty_reads_nothing():
    reader = KeyboardInput(stream=io.StringIO("wwww"))
    with reader:
        sample = reader.poll()
    assert not sample.connected and sample.events == [] and sample.motion == TrivialMotion()


def test_script_is_piecewise_constant_and_fires_events_once(tmp_path):
    script = load_script(write(tmp_path, """
[[step]]
t = 2.0
vy = 1.0
[[step]]
t = 4.0
yaw_rate_deg_s = 10.0
[[event]]
t = 5.0
name = "next_formation"
[[event]]
t = 5.0
name = "emergency_stop"
"""))
    assert script.sample(1.0).motion == TrivialMotion()
    assert script.sample(2.0).motion.velocity_world == (0.0, 1.0, 0.0)
    assert script.sample(4.5).motion.yaw_rate_rad_s == pytest.approx(math.radians(10.0))
    assert script.sample(4.9).events == []
    assert script.sample(6.0).events == ["emergency_stop", "next_formation"]
    assert script.sample(7.0).events == []


@pytest.mark.parametrize("text, field", [
    ("[[step]]\nvy = 1.0", "step[0].t"),
    ("[[step]]\nt = 1.0\nvy = 'fast'", "step[0].vy"),
    ("[[step]]\nt = 2.0\n[[step]]\nt = 1.0", "step[1].t"),
    ("[[step]]\nt = 1.0\nvw = 1.0", "step[0].vw"),
    ("[[event]]\nt = 1.0\nname = 'jump'", "event[0].name"),
])
def test_bad_script_names_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_script(write(tmp_path, text))
    assert err.value.field == field


@pytest.mark.parametrize("name, n", [("e3", 3), ("e4", 4)])
def test_shipped_sequences_have_three_formations_and_paced_legs(name, n):
    seq = load_sequence(sequences_dir() / f"{name}.toml")
    assert len(seq.entries) == 3 and len(seq.agent_ids) == n
    starts = [e.t_s for e in seq.entries if e.t_s is not None]
    assert len(starts) == len(seq.entries)
    assert [seq.active_index(t + 0.1) for t in starts] == [0, 1, 2]
    peak = max(max(abs(v) for v in leg.motion.velocity_world) for leg in seq.legs)
    assert peak == 2.5
    for start in starts:   # 10-15 s without steering after each formation change
        first_leg = min(leg.t_start_s for leg in seq.legs if leg.t_start_s >= start)
        assert 10.0 <= first_leg - start <= 15.0
    assert seq.duration_s >= max(leg.t_end_s for leg in seq.legs)


def test_sequence_button_advance_and_steering_legs(tmp_path):
    (tmp_path / "seq").mkdir()   # a formation given by a path relative to the sequence file
    (tmp_path / "shipped-copy.toml").write_text(resolve_formation("triangle").read_text())
    seq = load_sequence(write(tmp_path, """
name = "mixed"
[[formation]]
file = "fig4-3"
[[formation]]
file = "triangle"
advance = "button"
[[formation]]
file = "../shipped-copy.toml"
t_s = 40.0
[[leg]]
t_start = 5.0
t_end = 8.0
vy = 1.5
""", "seq/mixed.toml"))
    assert seq.active_index(10.0) == 0
    assert seq.active_index(10.0, [3.0]) == 1 and seq.active_index(2.0, [3.0]) == 0
    assert seq.active_index(10.0, 1) == 1
    assert seq.active_index(41.0) == 2 and seq.active_index(41.0, [3.0, 50.0]) == 2
    assert seq.motion_at(6.0).velocity_world == (0.0, 1.5, 0.0)
    assert seq.motion_at(8.0) == TrivialMotion()
    assert seq.duration_s == 55.0


@pytest.mark.parametrize("body, field", [
    ('[[formation]]\nfile = "nope"', "formation[0].file"),
    ('[[formation]]\nfile = "fig4-3"\n[[formation]]\nfile = "square"\nt_s = 5.0',
     "formation[1].file"),
    ('[[formation]]\nfile = "fig4-3"\n[[formation]]\nfile = "triangle"', "formation[1].t_s"),
    ('[[formation]]\nfile = "fig4-3"\n[[formation]]\nfile = "triangle"\nadvance = "auto"',
     "formation[1].advance"),
    ('[[formation]]\nfile = "fig4-3"\nt_s = 3.0', "formation[0].t_s"),
    ('[[formation]]\nfile = "fig4-3"\n[[leg]]\nt_start = 2.0\nt_end = 1.0', "leg[0].t_end"),
    ('[[formation]]\nfile = "fig4-3"\n[[leg]]\nt_start = 1.0\nt_end = 3.0\n'
     '[[leg]]\nt_start = 2.0\nt_end = 4.0', "leg[1].t_start"),
    ('[[formation]]\nfile = "fig4-3"\n[[leg]]\nt_start = 1.0\nt_end = 3.0\nyaw = 1',
     "leg[0].yaw"),
    ("name = 'x'", "formation"),
])
def test_bad_sequence_names_the_field(tmp_path, body, field):
    with pytest.raises(ConfigError) as err:
        load_sequence(write(tmp_path, body))
    assert err.value.field == field


@pytest.mark.parametrize("text, field", [
    ('drives = ["vx", "pitch"]', "drives"),
    ("[box]\nmin = [0, 0]", "box.min"),
    ("[box]\nsafety_margin_m = 3.0", "box.max"),
    ("[set_point]\ncentre = [0, 0, 5]", "set_point.centre"),
    ("[set_point]\nscale_m = 0", "set_point.scale_m"),
    ("[gains]\nposition_1_s = -1", "gains.position_1_s"),
    ("[gains]\nyaw = 1", "gains.yaw"),
    ("[limits]\nvelocity_m_s = 'x'", "limits.velocity_m_s"),
])
def test_bad_arena_names_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_arena(write(tmp_path, text))
    assert err.value.field == field


def test_monitor_renders_in_a_plain_terminal():
    snapshot = MonitorSnapshot(
        agents=[AgentStatus(1, False), AgentStatus(0, True, "nmpc", {1: 0.02, 2: 0.91}, 0.052,
                                                   7.9, 2, 1, 15.8, 80.0)],
        bearing_error=0.26, formation_name="fig4-3", formation_index=0, formation_count=3,
        motion=TrivialMotion((0.0, 1.0, 0.0), math.radians(20.0), 0.0),
        joystick_connected=False, time_s=12.3)
    console = Console(record=True, width=100, color_system=None)
    console.print(render_monitor(snapshot))
    text = console.export_text()
    assert text.isascii()
    for expected in ("0.260", "14.9 deg", "fig4-3 (1/3)", "+20.0 deg/s", "DISCONNECTED",
                     "nmpc", "1:0.02 2:0.91", "7.9", "15.8V 80%", "NO"):
        assert expected in text, expected
    assert text.index("|  0 ") < text.index("|  1 ")
