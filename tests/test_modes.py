"""The mode, hold-reason and solver-status enums: one definition of a fallback, strings on
the wire, and what the agent reports for each kind of hold."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig, ControlStep
from agent.modes import AgentMode, HoldReason, SolverStatus, StepMode
from agent.process import AgentLoopConfig, AgentProcess
from formation.types import ThrustRates, VehicleState
from protocol import messages as m
from protocol.codec import decode, encode
from simulator.modes import CommandMode
from simulator.world import SimulatedSwarm
from tests.test_reliability_input import (
    PARAMS,
    FakeVehicle,
    fake_bus,
    formation_message,
    sent_statuses,
)

# data stamped with the wall clock, then the agent ticked: on a starved worker it goes stale
pytestmark = pytest.mark.serial

HOVER_COMMAND = ThrustRates(PARAMS.weight_n, np.zeros(3))


def level_state(stamp_s: float) -> VehicleState:
    return VehicleState(stamp_s=stamp_s, quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
                        rates_body_rad_s=np.zeros(3), velocity_world_m_s=np.zeros(3),
                        accel_body_m_s2=np.zeros(3))


def test_every_agent_mode_is_a_protocol_mode() -> None:
    assert {str(mode) for mode in AgentMode} <= m.MODES


def test_only_ok_is_not_a_solver_fallback() -> None:
    assert [s for s in SolverStatus if not s.is_fallback] == [SolverStatus.OK]


def test_only_missing_data_or_state_is_a_fallback_hold() -> None:
    assert {r for r in HoldReason if r.is_fallback} == {HoldReason.NO_STATE, HoldReason.NO_DATA}


@pytest.mark.parametrize(("step", "fallback", "text"), [
    (ControlStep(HOVER_COMMAND, None, StepMode.FLYING), False, "ok"),
    (ControlStep(HOVER_COMMAND, None, StepMode.FLYING,
                 solver_status=SolverStatus.FALLBACK_SHIFTED), True, "fallback_shifted"),
    (ControlStep(HOVER_COMMAND, None, StepMode.HOLD, solver_status=None,
                 hold_reason=HoldReason.NO_DATA), True, "no_data"),
    (ControlStep(HOVER_COMMAND, None, StepMode.HOLD, solver_status=None,
                 hold_reason=HoldReason.HOVER), False, "hover"),
])
def test_a_step_counts_as_a_fallback_and_reports_its_status(step: ControlStep, fallback: bool,
                                                            text: str) -> None:
    assert step.is_fallback is fallback
    assert step.status_text == text and type(step.status_text) is str


@pytest.mark.parametrize("kwargs", [
    {"mode": StepMode.HOLD},  # a hold without a reason (and with a solver status)
    {"mode": StepMode.HOLD, "hold_reason": HoldReason.NO_DATA},  # a hold with a solver status
    {"mode": StepMode.FLYING, "hold_reason": HoldReason.NO_DATA},
    {"mode": StepMode.FLYING, "solver_status": None},
])
def test_a_step_whose_mode_reason_and_status_disagree_is_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        ControlStep(HOVER_COMMAND, None, **kwargs)


def test_the_core_holds_without_a_state_and_without_data() -> None:
    core = AgentCore(0, PARAMS, AgentCoreConfig(controller="rigidity"))
    no_state = core.step(10.0)
    assert (no_state.mode, no_state.hold_reason, no_state.solver_status) == (
        StepMode.HOLD, HoldReason.NO_STATE, None)
    core.on_state(level_state(10.0))
    no_data = core.step(10.0)
    assert (no_data.mode, no_data.hold_reason) == (StepMode.HOLD, HoldReason.NO_DATA)
    assert no_state.is_fallback and no_data.is_fallback


def test_an_unknown_d_hat_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="d_hat_mode"):
        AgentCore(0, PARAMS, AgentCoreConfig(controller="rigidity",
                                             d_hat_mode="estimate"))  # type: ignore[arg-type]  # on purpose


def _process(autostart: bool, with_formation: bool) -> AgentProcess:
    core = AgentCore(0, PARAMS, AgentCoreConfig(controller="rigidity"))
    vehicle = FakeVehicle()
    vehicle.current = level_state(time.time())
    process = AgentProcess(core, fake_bus(), vehicle,
                           AgentLoopConfig(autostart=autostart, status_hz=50.0))
    if with_formation:
        process._on_formation(formation_message(), "formation/t/gs/formation")
    return process


def _last_status(process: AgentProcess) -> m.AgentStatus:
    return sent_statuses(process)[-1]


@pytest.mark.parametrize(("command", "reason", "wire_mode"), [
    ("takeoff", HoldReason.HOVER, "hover"),
    ("hold", HoldReason.HOLD, "hold"),
    ("emergency_stop", HoldReason.EMERGENCY, "emergency"),
    ("land", HoldReason.LANDING, "landing"),
])
def test_a_commanded_hold_reports_its_reason(command: str, reason: HoldReason,
                                             wire_mode: str) -> None:
    process = _process(autostart=True, with_formation=True)
    process.apply_command(command)
    step = process.tick(time.time())
    assert (step.mode, step.hold_reason, step.is_fallback) == (StepMode.HOLD, reason, False)
    status = _last_status(process)
    assert (status.mode, status.solver_status) == (wire_mode, str(reason))
    assert process.fallbacks == 0


def test_flying_without_a_formation_holds_and_says_why() -> None:
    process = _process(autostart=True, with_formation=False)
    step = process.tick(time.time())
    assert step.hold_reason is HoldReason.NO_FORMATION
    status = _last_status(process)
    assert (status.mode, status.solver_status) == ("hold", "no_formation")


def test_a_ground_station_timeout_holds_and_says_why() -> None:
    process = _process(autostart=True, with_formation=True)
    now = time.time()
    process.modes.heartbeat(now - 2 * process.config.gs_timeout_s)
    step = process.tick(now)
    assert step.hold_reason is HoldReason.GS_TIMEOUT
    assert _last_status(process).mode == "hold"


def test_modes_go_on_the_wire_as_plain_strings() -> None:
    status = m.AgentStatus(0, AgentMode.FLYING, "mpc", 1.0, 2, SolverStatus.OK, 0, 0, 0,
                           {"state": 0.01}, 0.1, -1.0, True, sender="agent/0", seq=0,
                           stamp_s=1.0)
    back = decode(encode(status), m.AgentStatus)
    assert (back.mode, back.solver_status) == ("flying", "ok")
    assert type(back.mode) is str and type(back.solver_status) is str


def test_the_simulator_reports_each_vehicles_command_mode() -> None:
    swarm = SimulatedSwarm(PARAMS, 3, noise=False)
    assert swarm.modes == [CommandMode.VELOCITY] * 3
    swarm.command_thrust_rates(0, HOVER_COMMAND)
    swarm.command_failsafe_hold(2)
    assert swarm.modes == [CommandMode.THRUST_RATES, CommandMode.VELOCITY, CommandMode.FAILSAFE]
    swarm.advance(0.01)  # the object array still drives the vectorised inner loops
    assert np.all(np.isfinite(swarm.positions_world))
