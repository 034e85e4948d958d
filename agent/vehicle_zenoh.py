"""The direct `zenoh` vehicle backend (agent.vehicle.Vehicle): sensed state from the
simulator's sensor frames (sim/<id>/bearings: one SimBearings per period with the bearings
and the state; the backend holds that subscription and hands each frame to its listeners,
the agent's own-bearing handler: one decode per frame), commands to sim/<id>/command. The
simulator plays the flight controller's rate loop; it has no autopilot modes on this path,
so autopilot_hold() and land() only change the reported mode (the agent keeps sending its
braking command, or stops sending and the simulator's command timeout holds the vehicle)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from agent.vehicle import CommandStamp, OffboardExit, VehicleError, VehicleStatus
from formation.types import ThrustRates, VehicleState
from protocol import keys
from protocol.messages import SimBearings, VehicleCommand
from transport.bus import Bus

LINK_TIMEOUT_S = 0.5


class ZenohVehicle:
    """A simulated vehicle reached over Zenoh (no MAVLink)."""

    commands_on_bus = True

    def __init__(self, bus: Bus, agent_id: int) -> None:
        self.agent_id = agent_id
        self._bus = bus
        self._lock = threading.Lock()
        self._state: VehicleState | None = None
        self._armed = True
        """False once the simulator reports the vehicle crashed (its sensor frames)."""
        self._received_s = 0.0
        self._listeners: list[Callable[[SimBearings, str], None]] = []
        self._command = bus.publisher(keys.sim_command(bus.swarm, agent_id), VehicleCommand)
        bus.subscribe(keys.sim_bearings(bus.swarm, agent_id), SimBearings, self._on_frame)
        self.mode = "offboard"
        self._exit = OffboardExit.NONE
        self._sends = 0
        self._resumes = 0

    def add_frame_listener(self, listener: Callable[[SimBearings, str], None]) -> None:
        """Call listener(frame, key) with each sensor frame, after its state is taken."""
        self._listeners.append(listener)

    def _on_frame(self, msg: SimBearings, key: str) -> None:
        if msg.has_state and msg.agent_id == self.agent_id:
            self._on_state(msg)
        for listener in self._listeners:
            listener(msg, key)

    def _on_state(self, msg: SimBearings) -> None:
        state = VehicleState(stamp_s=msg.stamp_s, quaternion=np.asarray(msg.quaternion),
                             rates_body_rad_s=np.asarray(msg.rates_body),
                             velocity_world_m_s=np.asarray(msg.velocity_world),
                             accel_body_m_s2=np.asarray(msg.accel_body))
        with self._lock:
            self._state = state
            self._armed = bool(msg.armed)
            self._received_s = time.time()

    def start(self, timeout_s: float = 10.0, cancel: threading.Event | None = None) -> None:
        """Wait for the simulator's first state message."""
        deadline = time.monotonic() + timeout_s
        while self.state() is None:
            if cancel is not None and cancel.is_set():
                raise VehicleError("start: stopped (SIGTERM or Ctrl-C)")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no state from the simulator for agent {self.agent_id} "
                                   f"within {timeout_s:.0f} s (is `formation sim` running?)")
            time.sleep(0.02)

    def state(self) -> VehicleState | None:
        """The newest state."""
        with self._lock:
            return self._state

    @property
    def link_ok(self) -> bool:
        return time.time() - self._received_s < LINK_TIMEOUT_S

    def send(self, command: ThrustRates, stamp: CommandStamp) -> int:
        if not command.is_finite():
            raise ValueError("refusing to send a non-finite command")
        self._sends += 1
        self._command.put(agent_id=self.agent_id, thrust_n=float(command.thrust_n),
                          rates_body=np.asarray(command.rates_body_rad_s, float),
                          built_stamp_s=stamp.built_s,
                          source_bearing_stamp_s=stamp.source_bearing_s or stamp.built_s)
        return 0

    def autopilot_hold(self) -> None:
        self.mode, self._exit = "hold", OffboardExit.AUTOPILOT_HOLD

    def land(self) -> None:
        self.mode, self._exit = "land", OffboardExit.LAND

    def resume_offboard(self, timeout_s: float = 5.0) -> None:
        self.mode, self._exit = "offboard", OffboardExit.NONE
        self._resumes += 1

    def status(self) -> VehicleStatus:
        with self._lock:
            armed = self._armed
        return VehicleStatus(link_ok=self.link_ok, mode=self.mode, armed=armed,
                             offboard=self._exit is OffboardExit.NONE,
                             offboard_exit=self._exit, sends=self._sends, watchdog_trips=0,
                             link_losses=0, offboard_resumes=self._resumes)

    def shutdown(self) -> None:
        """The simulator's failsafe takes over when commands stop."""
