"""`Vehicle`: the one interface the agent flies through. Backends: agent/vehicle_zenoh.py
(the simulator's direct path) and agent/vehicle_mavsdk.py (PX4 over MAVLink). Everything
crossing it is ENU/FLU, SI units (formation/types.py).

Life cycle: start(timeout_s) brings the vehicle to an offboard-ready hover (connect, arm,
take off, offboard); then the control loop calls state() and send() at its rate.
autopilot_hold() and land() hand control back to the autopilot (PX4's HOLD and LAND modes;
the agent's own "hold" is a different thing: it keeps flying offboard and brakes to rest).
resume_offboard() takes control back after the backend left offboard (a watchdog trip).
shutdown() leaves the vehicle landed and disarmed (or holding, if it cannot land) and
releases the link.

Leaving offboard: a backend may leave offboard by itself (the mavsdk watchdog, when send() is
not called for watchdog_s) and the autopilot may leave it (a pilot switching mode, a
failsafe). Either way status().offboard turns False and status().offboard_exit says why; the
agent reads it every control step (agent/process.py).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol, runtime_checkable

from formation.types import ThrustRates, VehicleState
from protocol.messages import SimBearings


class VehicleError(RuntimeError):
    """A start-up step, or a command, failed; the message names the step."""


class OffboardExit(StrEnum):
    """Why the backend's setpoints no longer fly the vehicle (status().offboard_exit)."""

    NONE = ""
    """Still in offboard (or never started)."""
    WATCHDOG = "watchdog"
    """The backend's watchdog: send() was not called for watchdog_s; it handed the vehicle to
    the autopilot's HOLD. The cause is gone once the control loop runs again."""
    AUTOPILOT_HOLD = "autopilot_hold"
    """autopilot_hold() was called (the agent's emergency stop)."""
    LAND = "land"
    """land() was called."""
    AUTOPILOT = "autopilot"
    """The autopilot left offboard by itself: a pilot switched mode, or a failsafe."""


@dataclass(frozen=True)
class CommandStamp:
    """Travels with each command to the vehicle and into its record on sim/<id>/command.

    sequence counts the agent's commands (0, 1, ...); built_s is when the command was computed
    (time.time()); source_bearing_s is the stamp of the newest bearing it used (0.0: none),
    for the end-to-end latency."""

    sequence: int
    built_s: float
    source_bearing_s: float


@dataclass(frozen=True)
class VehicleStatus:
    """Link, mode and counters; the agent puts every field in its AgentStatus message (next to
    its CommandGate's replaced_nonfinite and clamped: backends do not clamp)."""

    link_ok: bool
    """Telemetry (state) is fresh."""
    mode: str
    """Lower-case flight mode as the autopilot reports it: 'offboard', 'hold', 'land', ..."""
    armed: bool
    offboard: bool
    """This backend's setpoints fly the vehicle (False after autopilot_hold, land, a watchdog
    trip, or the autopilot leaving offboard)."""
    offboard_exit: OffboardExit
    """Why offboard is False (NONE while it is True)."""
    sends: int
    """send() calls."""
    watchdog_trips: int
    link_losses: int
    offboard_resumes: int
    """Successful resume_offboard() calls."""


@runtime_checkable
class Vehicle(Protocol):
    """What AgentProcess needs from a vehicle backend (see the module docstring)."""

    @property
    def commands_on_bus(self) -> bool:
        """True: send() itself publishes sim/<id>/command (zenoh). False: the agent
        publishes a record of each command there (the monitor, recorder and latency report
        read it)."""
        ...

    def start(self, timeout_s: float, cancel: threading.Event | None = None) -> None:
        """Bring the vehicle to an offboard-ready hover; raises VehicleError naming the step
        (also when `cancel` is set meanwhile: a SIGTERM during start-up)."""
        ...

    def state(self) -> VehicleState | None:
        """Latest onboard estimate, or None before the first one."""
        ...

    def send(self, command: ThrustRates, stamp: CommandStamp) -> int:
        """One setpoint: finite and within the bounds (agent.command.CommandGate, the one
        clamp, ran just before; a backend only converts it). Returns the stamp the vehicle's
        link carries it with (mavsdk: MAVLink time_boot_ms from, see
        simulator/setpoint_match.py), 0 if none; it goes into the record."""
        ...

    def autopilot_hold(self) -> None:
        """Leave offboard for the autopilot's HOLD (position hold)."""
        ...

    def land(self) -> None: ...

    def resume_offboard(self, timeout_s: float) -> None:
        """Back to offboard after a watchdog trip or autopilot_hold(); raises VehicleError."""
        ...

    def shutdown(self) -> None: ...

    @property
    def link_ok(self) -> bool: ...

    @property
    def mode(self) -> str:
        """Lower-case flight mode: 'offboard', 'hold', 'land', 'takeoff', 'posctl', ..."""
        ...

    def status(self) -> VehicleStatus: ...


@runtime_checkable
class SensorFrameSource(Protocol):
    """A backend that itself receives its vehicle's sensor frames (sim/<id>/bearings, with
    the state: the zenoh backend); the agent then takes its own bearings from it instead of
    subscribing a second time (each frame decoded once)."""

    def add_frame_listener(self, listener: Callable[[SimBearings, str], None]) -> None: ...
