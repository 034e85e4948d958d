"""The vehicle interface the agent flies through, with a zenoh (simulator) and a mavsdk
(PX4) backend. Everything crossing it is ENU/FLU, SI units (formation/types.py).

Life cycle: start(timeout_s) brings the vehicle to an offboard-ready hover (connect, arm,
take off, offboard); then the control loop calls state() and send() at its rate; hold()
and land() hand control back to the autopilot; shutdown() leaves the vehicle landed and
disarmed (or holding, if it cannot land) and releases the link.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from formation.types import ThrustRates, VehicleState


class VehicleError(RuntimeError):
    """A start-up step, or a command, failed; the message names the step."""


@dataclass(frozen=True)
class VehicleStatus:
    """Counters and flags for monitoring (backends that have them: vehicle_mavsdk)."""

    link_ok: bool
    """Telemetry is fresh."""
    mode: str
    """Lower-case flight mode as the autopilot reports it: 'offboard', 'hold', 'land', ..."""
    armed: bool
    offboard: bool
    """This backend is streaming setpoints in offboard (False after hold/land/watchdog)."""
    sends: int
    """send() calls."""
    watchdog_trips: int
    link_losses: int


@runtime_checkable
class VehicleInterface(Protocol):
    def start(self, timeout_s: float = 60.0) -> None: ...

    def state(self) -> VehicleState | None:
        """Latest onboard estimate, or None before the first one."""
        ...

    def send(self, command: ThrustRates) -> None:
        """A finite command within the bounds (agent.command.CommandGate ran before)."""
        ...

    def hold(self) -> None: ...

    def land(self) -> None: ...

    def shutdown(self) -> None: ...

    source_bearing_stamp_s: float
    """Stamp of the newest bearing the next command was computed from (set by the agent)."""

    @property
    def link_ok(self) -> bool: ...

    @property
    def mode(self) -> str:
        """Lower-case flight mode: 'offboard', 'hold', 'land', 'takeoff', 'posctl', ..."""
        ...
