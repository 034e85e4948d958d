"""The ground station's motion reference (groundstation/process.py): sent when the motion
or the measured scale changes, else only when forced (the run loop forces it at
GsOptions.motion_keepalive_hz), received by a subscriber over a real Zenoh session. The
keep-alive's timing in the run loop is checked end to end in tests/test_groundstation_e2e.py
(no gap near the agents' 0.5 s motion timeout)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from formation.spec import load_formation, resolve_formation
from formation.trivial import TrivialMotion
from groundstation.process import SCALE_CHANGE, GroundStation
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from transport.session import open_bus, swarm_router_config
from transport.zenoh_config import open_session

pytestmark = pytest.mark.serial


def _frame(spread: float) -> m.MocapFrame:
    """Three vehicles in a row, `spread` metres apart (the measured scale grows with it)."""
    positions = np.array([[0, 0, 1.5], [spread, 0, 1.5], [2 * spread, 0, 1.5]])
    return m.MocapFrame((0, 1, 2), positions, np.zeros(3), (), sender="sim", seq=0,
                        stamp_s=time.time())


def test_a_motion_reference_goes_out_when_it_changes_or_is_forced() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "motionrate"
    router = open_session(swarm_router_config([endpoint]))
    gs_bus = open_bus(swarm, "gs", connect=[endpoint])
    probe = open_bus(swarm, "probe", connect=[endpoint])
    got: list[m.MotionRef] = []
    try:
        probe.subscribe(keys.gs_motion(swarm), m.MotionRef, lambda msg, _k: got.append(msg))
        station = GroundStation(gs_bus, load_formation(resolve_formation("fig4-3")))
        sent = []

        def step(force: bool = False) -> None:
            sent.append(station.publish_motion(time.time(), force=force))

        deadline = time.monotonic() + 10.0  # the subscriber's declaration reaches the gs
        while not got and time.monotonic() < deadline:
            step(force=True)
            time.sleep(0.05)
        assert got, "no motion reference arrived"
        sent.clear()
        step()  # unchanged, no scale: nothing
        step()
        station.motion = TrivialMotion(velocity_world=(0.5, 0.0, 0.0))
        step()  # changed: once
        step()
        station.view.mocap, station.view.mocap_received_s = _frame(1.0), time.time()
        step()  # a scale where there was none
        station.view.mocap = _frame(1.0 + 0.5 * SCALE_CHANGE)
        step()  # within SCALE_CHANGE: not news
        station.view.mocap = _frame(1.0 + 3 * SCALE_CHANGE)
        step()  # beyond it
        step(force=True)  # the keep-alive
        assert sent == [False, False, True, False, True, False, True, True]
        deadline = time.monotonic() + 5.0  # delivery: the four sent above, and nothing else
        while sum(float(msg.velocity_world[0]) == 0.5 for msg in got) < 4 \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        last = [msg for msg in got if float(msg.velocity_world[0]) == 0.5]
        assert len(last) == 4, len(last)
        scales = [float(msg.scale_m) for msg in last]
        assert scales[0] == -1.0 and scales[1] > 0 and scales[2] > scales[1] * (1 + SCALE_CHANGE)
        assert scales[3] == scales[2] and np.isfinite(scales).all()
    finally:
        probe.close()
        gs_bus.close()
        router.close()
