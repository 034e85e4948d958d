"""A formation switch that drops edges must not break an agent's control loop.

Found in the scripted e2e sequence (fig4-3 -> triangle): agent 2 still held a fresh bearing
of agent 1, an edge the triangle does not have; its status computation raised KeyError, the
process died and its vehicle went into the simulator's failsafe.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.process import AgentLoopConfig, AgentProcess
from formation.spec import load_formation, resolve_formation
from formation.types import VehicleState
from protocol.messages import FormationRef
from tests.test_reliability_input import (
    PARAMS,
    FakeVehicle,
    fake_bus,
    sent_statuses,
    within_bounds,
)

FIG4 = load_formation(resolve_formation("fig4-3"))
# data stamped with the wall clock, then the agent ticked: on a starved worker it goes stale
pytestmark = pytest.mark.serial

TRIANGLE = load_formation(resolve_formation("triangle"))


def reference(spec, version: int) -> FormationRef:
    return FormationRef(version=version, name=spec.name, ids=tuple(spec.ids),
                        edges=tuple((int(i), int(j)) for i, j in spec.edge_ids()),
                        desired_bearings=spec.desired_bearings(),
                        desired_positions=spec.positions, scale=1.0,
                        sender="gs", seq=version, stamp_s=time.time())


class SwitchingVehicle(FakeVehicle):
    """The new formation arrives (on a Zenoh thread) while this tick's command is being sent:
    after the control step, before its status is published."""

    def __init__(self, switch) -> None:
        super().__init__()
        self.switch = switch

    def send(self, command, stamp) -> int:
        super().send(command, stamp)
        if self.switch is not None:
            self.switch()
            self.switch = None
        return 0


def test_a_switch_during_a_tick_to_a_formation_without_an_edge_keeps_the_agent_flying() -> None:
    assert (2, 1) in FIG4.edge_ids() and (2, 1) not in TRIANGLE.edge_ids()
    core = AgentCore(2, PARAMS, AgentCoreConfig(controller="rigidity"))
    vehicle = SwitchingVehicle(None)
    process = AgentProcess(core, fake_bus(), vehicle, AgentLoopConfig(autostart=True,
                                                                      status_hz=50.0))
    vehicle.switch = lambda: process._on_formation(reference(TRIANGLE, 2), "gs/formation")
    process._on_formation(reference(FIG4, 1), "gs/formation")
    now = time.time()
    vehicle.current = VehicleState(stamp_s=now, quaternion=np.array([1.0, 0, 0, 0]),
                                   rates_body_rad_s=np.zeros(3), velocity_world_m_s=np.zeros(3),
                                   accel_body_m_s2=np.zeros(3))
    bearings = dict(zip(FIG4.edge_ids(), FIG4.desired_bearings()))
    core.on_own_bearings([0, 1], np.array([bearings[(2, 0)], bearings[(2, 1)]]), now)
    for _ in range(3):
        process.tick(time.time())
    assert process.core.reference is not None and process.core.reference.version == 2
    assert len(vehicle.sent) == 3 and all(within_bounds(c) for _, c in vehicle.sent)
    statuses = sent_statuses(process)
    assert [s.mode for s in statuses] == ["flying"] * 3
    assert statuses[0].bearing_error < 1e-9         # fig4-3's bearings against fig4-3
    assert statuses[-1].bearing_error > 0.0         # the bearing of 0 against the triangle
