"""The agent's flight modes and how ground-station commands and its heartbeat move them.

The modes are agent.modes.AgentMode (AgentMode.HOLD is the agent's braking 'hold'). Pure
logic (no bus, no vehicle): AgentProcess feeds it commands and heartbeats and asks it
for the mode to fly in; the vehicle side effect of a command comes back as a VehicleRequest.

    hover      after start-up without --autostart: brake to rest in offboard
    flying     the formation controller flies the vehicle
    hold       the agent brakes to rest and stays there, still in offboard (the ground
               station's 'hold'; also 'flying' without a ground-station heartbeat for
               gs_timeout_s, after one was seen). Not the autopilot's HOLD mode.
    emergency  'emergency_stop': the vehicle goes to the autopilot's HOLD; latched until 'land'
    landing    'land': the autopilot lands the vehicle; final
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from agent.modes import AgentMode


class VehicleRequest(StrEnum):
    """What a command asks of the vehicle backend, besides the setpoints."""

    NONE = ""
    AUTOPILOT_HOLD = "autopilot_hold"
    LAND = "land"


@dataclass
class ModeMachine:
    mode: AgentMode
    gs_timeout_s: float
    gs_seen_s: float | None = None
    """Last ground-station heartbeat or command (None: none seen yet, no timeout applies)."""

    @classmethod
    def initial(cls, autostart: bool, gs_timeout_s: float) -> ModeMachine:
        return cls(AgentMode.FLYING if autostart else AgentMode.HOVER, gs_timeout_s)

    def heartbeat(self, now_s: float) -> None:
        self.gs_seen_s = now_s

    def command(self, command: str, now_s: float) -> VehicleRequest:
        """A ground-station command (also a heartbeat). Emergency stop latches until land;
        land is final."""
        self.heartbeat(now_s)
        if command == "emergency_stop":
            self.mode = AgentMode.EMERGENCY
            return VehicleRequest.AUTOPILOT_HOLD
        if command == "land":
            self.mode = AgentMode.LANDING
            return VehicleRequest.LAND
        if self.mode in (AgentMode.EMERGENCY, AgentMode.LANDING):
            return VehicleRequest.NONE
        if command == "hold":
            self.mode = AgentMode.HOLD
        elif command == "start":
            self.mode = AgentMode.FLYING
        elif command == "takeoff":
            self.mode = AgentMode.HOVER
        return VehicleRequest.NONE

    def gs_lost(self, now_s: float) -> bool:
        return self.gs_seen_s is not None and now_s - self.gs_seen_s > self.gs_timeout_s

    def effective(self, now_s: float) -> AgentMode:
        """The mode to fly now: 'flying' brakes ('hold') while the ground station is lost."""
        if self.mode is AgentMode.FLYING and self.gs_lost(now_s):
            return AgentMode.HOLD
        return self.mode

    def wants_offboard(self) -> bool:
        """Whether the agent's setpoints should be flying the vehicle in this mode."""
        return self.mode not in (AgentMode.EMERGENCY, AgentMode.LANDING)
