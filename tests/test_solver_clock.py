"""The agent's solver clock (agent/solver_clock.py): the same solves as BearingNmpc, and
the thread CPU time they took, which AgentProcess reports as AgentStatus.solve_s."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.nmpc import BearingNmpc, NmpcConfig, NmpcInputs
from agent.process import AgentLoopConfig, AgentProcess
from agent.solver_clock import CpuTimedNmpc
from tests.test_modes import level_state
from tests.test_reliability_input import PARAMS, SPEC, FakeVehicle, fake_bus, formation_message

# data stamped with the wall clock, then the agent ticked: on a starved worker it goes stale
pytestmark = pytest.mark.serial


def _inputs() -> NmpcInputs:
    k = NmpcConfig().slots
    bearings = np.tile([1.0, 0.0, 0.0], (k, 1))
    desired = np.tile([0.0, 1.0, 0.0], (k, 1))
    return NmpcInputs(quaternion_world=np.array([1.0, 0.0, 0.0, 0.0]),
                      velocity_world=np.zeros(3), bearings_yaw=bearings,
                      desired_bearings_yaw=desired, slot_weights=np.ones(k),
                      d_hat_m=np.full(k, 2.0))


def test_the_timed_nmpc_solves_the_same_and_counts_its_cpu_time() -> None:
    timed, plain = CpuTimedNmpc(NmpcConfig(), PARAMS), BearingNmpc(NmpcConfig(), PARAMS)
    for _ in range(3):
        a, b = timed.solve(_inputs()), plain.solve(_inputs())
        assert a.command.thrust_n == b.command.thrust_n
        assert np.array_equal(a.command.rates_body_rad_s, b.command.rates_body_rad_s)
    assert timed.solve_cpu_s > 0.0
    # the agent process reports it
    timed.reset()
    core = AgentCore(SPEC.ids[0], PARAMS, AgentCoreConfig(controller="mpc"), timed)
    vehicle = FakeVehicle()
    process = AgentProcess(core, fake_bus(), vehicle, AgentLoopConfig(autostart=True))
    process._on_formation(formation_message(), "formation/t/gs/formation")
    before = timed.solve_cpu_s
    vehicle.current = level_state(time.time())
    targets = core.reference.out_neighbours(SPEC.ids[0]) if core.reference else []
    core.on_own_bearings(targets, np.tile([1.0, 0.0, 0.0], (len(targets), 1)), time.time())
    process.tick(time.time())
    assert timed.solve_cpu_s > before and process.solve_s == timed.solve_cpu_s
