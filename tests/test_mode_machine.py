"""The agent's mode machine (agent/mode_machine.py): every ground-station command in every mode,
the emergency-stop latch, the ground-station timeout; then the same commands through a real
AgentProcess on a real (in-process) Zenoh session with the real zenoh vehicle backend."""

from __future__ import annotations

import time
import uuid

import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.mode_machine import ModeMachine, VehicleRequest
from agent.modes import AgentMode
from agent.process import AgentLoopConfig, AgentProcess
from agent.vehicle import OffboardExit
from agent.vehicle_zenoh import ZenohVehicle
from formation.vehicle import VehicleParams
from protocol.messages import COMMANDS
from tests.conftest import free_port
from transport.session import open_bus

pytestmark = pytest.mark.serial

HOVER, FLYING, EMERGENCY, LANDING = (AgentMode.HOVER, AgentMode.FLYING, AgentMode.EMERGENCY,
                                     AgentMode.LANDING)
BRAKE = AgentMode.HOLD  # the agent's braking hold, not the autopilot's HOLD
MODES = tuple(AgentMode)
GS_TIMEOUT_S = 5.0

# (mode, command) -> (mode after, what the vehicle is asked to do)
EXPECTED = {
    **{(mode, "emergency_stop"): (EMERGENCY, VehicleRequest.AUTOPILOT_HOLD) for mode in MODES},
    **{(mode, "land"): (LANDING, VehicleRequest.LAND) for mode in MODES},
    **{(mode, command): (mode, VehicleRequest.NONE) for mode in (EMERGENCY, LANDING)
       for command in ("takeoff", "start", "hold")},
    **{(mode, "takeoff"): (HOVER, VehicleRequest.NONE) for mode in (HOVER, FLYING, BRAKE)},
    **{(mode, "start"): (FLYING, VehicleRequest.NONE) for mode in (HOVER, FLYING, BRAKE)},
    **{(mode, "hold"): (BRAKE, VehicleRequest.NONE) for mode in (HOVER, FLYING, BRAKE)},
}


def test_the_table_covers_every_command_in_every_mode() -> None:
    assert set(EXPECTED) == {(mode, command) for mode in MODES for command in COMMANDS}


@pytest.mark.parametrize(("mode", "command"), sorted(EXPECTED))
def test_command_in_mode(mode: AgentMode, command: str) -> None:
    machine = ModeMachine(mode, GS_TIMEOUT_S)
    request = machine.command(command, now_s=100.0)
    assert (machine.mode, request) == EXPECTED[(mode, command)]
    assert machine.gs_seen_s == 100.0  # a command is a sign of life of the ground station


def test_emergency_stop_latches_until_land() -> None:
    machine = ModeMachine.initial(autostart=True, gs_timeout_s=GS_TIMEOUT_S)
    assert machine.mode == FLYING
    machine.command("emergency_stop", 1.0)
    for command in ("start", "takeoff", "hold", "start"):
        machine.command(command, 2.0)
        assert machine.mode == EMERGENCY and machine.effective(2.0) == EMERGENCY
        assert not machine.wants_offboard()
    assert machine.command("land", 3.0) is VehicleRequest.LAND
    assert machine.mode == LANDING
    machine.command("start", 4.0)
    assert machine.mode == LANDING  # land is final


def test_ground_station_timeout_brakes_flying_until_it_is_back() -> None:
    machine = ModeMachine.initial(autostart=True, gs_timeout_s=GS_TIMEOUT_S)
    assert machine.effective(1000.0) == FLYING  # no heartbeat seen yet: no timeout
    machine.heartbeat(10.0)
    assert machine.effective(10.0 + GS_TIMEOUT_S) == FLYING
    assert machine.effective(10.0 + GS_TIMEOUT_S + 0.01) == BRAKE
    assert machine.mode == FLYING  # the commanded mode is kept
    machine.heartbeat(20.0)
    assert machine.effective(20.5) == FLYING


@pytest.mark.parametrize("mode", [HOVER, BRAKE, EMERGENCY, LANDING])
def test_ground_station_timeout_changes_only_flying(mode: AgentMode) -> None:
    machine = ModeMachine(mode, GS_TIMEOUT_S, gs_seen_s=0.0)
    assert machine.effective(100.0) == mode


def test_without_autostart_the_agent_hovers() -> None:
    assert ModeMachine.initial(autostart=False, gs_timeout_s=GS_TIMEOUT_S).mode == HOVER


def test_commands_reach_the_vehicle_and_the_status() -> None:
    """A real AgentProcess: its ZenohVehicle on a real session, no simulator (no state)."""
    bus = open_bus(f"t-{uuid.uuid4().hex[:8]}", "agent/0",
                   connect=[f"tcp/127.0.0.1:{free_port()}"])
    try:
        vehicle = ZenohVehicle(bus, 0)
        core = AgentCore(0, VehicleParams(), AgentCoreConfig(controller="rigidity"))
        process = AgentProcess(core, bus, vehicle, AgentLoopConfig(autostart=True))
        step = process.tick(time.time())
        assert process.status_mode(time.time(), step) == BRAKE  # flying, but no state: brake
        process.apply_command("emergency_stop")
        step = process.tick(time.time())
        assert vehicle.status().offboard_exit is OffboardExit.AUTOPILOT_HOLD
        assert process.status_mode(time.time(), step) == EMERGENCY
        assert vehicle.status().sends == 3  # each tick, and the stop's braking command
        process.apply_command("land")
        sends = vehicle.status().sends
        step = process.tick(time.time())
        assert vehicle.mode == "land" and vehicle.status().offboard_exit is OffboardExit.LAND
        assert process.status_mode(time.time(), step) == LANDING
        assert vehicle.status().sends == sends  # landing: no more setpoints
    finally:
        bus.close()
