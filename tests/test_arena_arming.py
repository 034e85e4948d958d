"""The arena hold's arming, with hysteresis (groundstation/pilot.py FlightDirector, on a real
ground station session): the hold arms once the formation is inside the safety margin by the
standoff, not at the margin itself, so a formation that crosses the margin during its first
convergence and drifts back out by a centimetre is not held (docs/results.md section 2: an
E3 start held within its first second, the cause not found then)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from formation.spec import load_formation, resolve_formation
from groundstation.autopilot import ArenaAutopilot, default_arena_path, load_arena
from groundstation.pilot import FlightDirector
from groundstation.process import GroundStation
from protocol import messages as m
from tests.conftest import free_port
from transport.session import open_bus

pytestmark = pytest.mark.serial


def test_ready_to_arm_is_inside_the_margin_by_the_standoff() -> None:
    arena = load_arena(default_arena_path())
    autopilot = ArenaAutopilot(arena)
    inside = np.array([[0.0, 0.0, 2.0], [0.5, 0.5, 2.0]])
    assert autopilot.ready_to_arm(inside)
    edge = inside.copy()
    edge[1, 0] = arena.inner_max[0] - 0.01  # inside the margin, not by the standoff
    assert not autopilot.outside_margin(edge) and not autopilot.ready_to_arm(edge)
    edge[1, 0] = arena.stop_max[0] - 0.01
    assert autopilot.ready_to_arm(edge)
    edge[1, 0] = np.nan
    assert not autopilot.ready_to_arm(edge)


def test_a_formation_that_touches_the_margin_and_drifts_back_out_is_not_held() -> None:
    spec = load_formation(resolve_formation("fig4-3"))
    arena = load_arena(default_arena_path())
    bus = open_bus("arming", "gs", listen=[f"tcp/127.0.0.1:{free_port()}"])
    try:
        station = GroundStation(bus, spec)
        director = FlightDirector(station, [spec], arena=arena)
        now = time.time()
        director.handle("start", now)
        base = np.array([[0.0, 0.0, 2.0], [0.6, 0.3, 2.0], [0.3, 0.6, 2.0]])

        def fly(agent_1_x: float, ticks: int = 3) -> None:
            nonlocal now
            positions = base.copy()
            positions[1, 0] = agent_1_x
            for _ in range(ticks):
                now += 0.06  # past the autopilot's 20 Hz
                station.view.mocap = m.MocapFrame(tuple(spec.ids), positions, np.zeros(3), (),
                                                  sender="sim", seq=0, stamp_s=now)
                director.tick(now)

        margin_x = float(arena.inner_max[0])
        fly(margin_x + 0.15)  # the E3 start: agent 1 outside the margin
        assert not director.state.arena_armed
        fly(margin_x - 0.01)  # crosses in by a centimetre ...
        fly(margin_x + 0.01)  # ... and its own motion takes it back out
        assert not director.state.arena_armed and not director.state.arena_hold
        fly(float(arena.stop_max[0]) - 0.05)  # brought in past the standoff: armed
        assert director.state.arena_armed and not director.state.arena_hold
        fly(margin_x + 0.01)  # now leaving the margin holds
        assert director.state.arena_hold
    finally:
        bus.close()
