"""The agent process: AgentCore plus I/O. One per vehicle.

Inputs (Zenoh): its bearings (sim/<id>/bearings or the mocap bridge), its neighbours' yaws and
bearings (agent/*/yaw, agent/*/bearings), the ground station's formation, motion, commands
and heartbeat. Its vehicle's state and commands go through a vehicle backend (zenoh, mavsdk).
Outputs: agent/<id>/{yaw,bearings,status,trajectory} and a liveliness token.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.command import CommandGate
from agent.core import AgentCore, ControlStep
from agent.fallback import braking_hover_command
from agent.messages_io import motion_from_message, reference_from_message
from agent.modes import AgentMode, HoldReason, StepMode
from agent.reference import FormationReference
from agent.vehicle import VehicleInterface
from formation.metrics import normalized_bearing_error
from formation.quaternion import yaw_from_quaternion
from formation.trivial import TrivialMotion
from formation.types import ThrustRates, VehicleState
from protocol import keys
from protocol import messages as m
from transport.bus import Bus, TypedPublisher
from transport.realtime import RealTimeLoop

LOG = logging.getLogger("agent")
_COMMANDED_HOLDS = {AgentMode.HOVER: HoldReason.HOVER, AgentMode.HOLD: HoldReason.HOLD,
                    AgentMode.EMERGENCY: HoldReason.EMERGENCY,
                    AgentMode.LANDING: HoldReason.LANDING}


@dataclass(frozen=True)
class AgentLoopConfig:
    rate_hz: float = 50.0
    status_hz: float = 5.0
    trajectory_hz: float = 10.0
    motion_timeout_s: float = 0.5
    """No MotionRef for this long: the trivial motion goes to zero."""
    gs_timeout_s: float = 5.0
    """No ground-station heartbeat for this long (after one was seen): hold."""
    autostart: bool = False
    """Fly as soon as a formation arrives, without waiting for the 'start' command."""


class AgentProcess:
    """Wires one AgentCore to the bus and a vehicle; `run()` is the 50 Hz control loop."""

    def __init__(self, core: AgentCore, bus: Bus, vehicle: VehicleInterface,
                 config: AgentLoopConfig) -> None:
        self.core = core
        self.bus = bus
        self.vehicle = vehicle
        self.config = config
        self.id = core.agent_id
        self.mode = AgentMode.FLYING if config.autostart else AgentMode.HOVER
        self.loop = RealTimeLoop(1.0 / config.rate_hz)
        self.gate = CommandGate(core.params)
        self.fallbacks = 0
        """Steps flown on a fallback command (solver fallback, no data, no state)."""
        self.steps = 0
        self.last_step: ControlStep | None = None
        self._lock = threading.Lock()
        self._motion_s = 0.0
        self._gs_seen_s: float | None = None
        self._alive_agents: set[int] = set()
        self._neighbours: frozenset[int] = frozenset()
        self._publish = self._declare_publishers()
        self._mirror: TypedPublisher[m.VehicleCommand] | None = None
        if not getattr(vehicle, "publishes_commands", False):
            self._mirror = bus.publisher(keys.sim_command(bus.swarm, self.id), m.VehicleCommand)
        self._subscribe()

    # ---- wiring -------------------------------------------------------------------------
    def _declare_publishers(self) -> dict[str, TypedPublisher[Any]]:
        swarm, i = self.bus.swarm, self.id
        self.bus.declare_token(keys.agent_alive(swarm, i))
        return {
            "yaw": self.bus.publisher(keys.agent_yaw(swarm, i), m.AgentYaw),
            "bearings": self.bus.publisher(keys.agent_bearings(swarm, i), m.AgentBearings),
            "status": self.bus.publisher(keys.agent_status(swarm, i), m.AgentStatus),
            "trajectory": self.bus.publisher(keys.agent_trajectory(swarm, i),
                                             m.AgentTrajectory),
        }

    def _subscribe(self) -> None:
        swarm = self.bus.swarm
        sub = self.bus.subscribe
        sub(keys.sim_bearings(swarm, self.id), m.SimBearings, self._on_own_bearings)
        sub(keys.expr(swarm, keys.Kind.AGENT_YAW), m.AgentYaw, self._on_neighbour_yaw,
            accept_key=self._from_neighbour)
        sub(keys.expr(swarm, keys.Kind.AGENT_BEARINGS), m.AgentBearings,
            self._on_neighbour_bearings, accept_key=self._from_neighbour)
        sub(keys.gs_formation(swarm), m.FormationRef, self._on_formation)
        sub(keys.gs_motion(swarm), m.MotionRef, self._on_motion)
        sub(keys.gs_command(swarm), m.Command, self._on_command)
        sub(keys.gs_heartbeat(swarm), m.GsHeartbeat, self._on_heartbeat)
        self.bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE), self._on_join,
                                  self._on_leave)

    def _from_neighbour(self, key: str) -> bool:
        """Only the agents this one measures or is measured by matter (O(degree), not O(n)).

        Its own id is accepted too: anything on it is somebody else's and is rejected and
        counted after decoding."""
        try:
            source = keys.parse_key(key, self.bus.swarm)[1]
            return source == self.id or source in self._neighbours
        except Exception:  # noqa: BLE001 - a malformed key is decoded and rejected as usual
            return True

    def _on_own_bearings(self, msg: m.SimBearings, key: str) -> None:
        if msg.agent_id != self.id:
            self.bus.rejects.reject(key, f"bearings of agent {msg.agent_id} on our key")
            return
        with self._lock:
            self.core.on_own_bearings(list(msg.targets), np.asarray(msg.bearings),
                                      msg.measured_stamp_s, msg.frame)

    def _on_neighbour_yaw(self, msg: m.AgentYaw, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        if msg.sender != f"agent/{agent_id}":
            self.bus.rejects.reject(key, f"sender {msg.sender!r} on agent {agent_id}'s key")
        elif agent_id != self.id:
            with self._lock:
                self.core.on_neighbour_yaw(agent_id, msg.yaw_rad, msg.stamp_s)

    def _on_neighbour_bearings(self, msg: m.AgentBearings, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        if msg.sender != f"agent/{agent_id}" or msg.agent_id != agent_id:
            self.bus.rejects.reject(key, f"agent {msg.agent_id} from {msg.sender!r} on "
                                    f"agent {agent_id}'s key")
        elif msg.agent_id != self.id:
            with self._lock:
                self.core.on_neighbour_bearings(msg.agent_id, list(msg.targets),
                                                np.asarray(msg.bearings),
                                                list(msg.measured_stamp_s))

    def _on_formation(self, msg: m.FormationRef, _key: str) -> None:
        if self.id not in msg.ids:
            LOG.warning("formation %r (v%d) has no agent %d", msg.name, msg.version, self.id)
            return
        reference = reference_from_message(msg)
        with self._lock:
            self.core.set_reference(reference)
        self._neighbours = frozenset(reference.out_neighbours(self.id)
                                     + reference.in_neighbours(self.id))

    def _on_motion(self, msg: m.MotionRef, _key: str) -> None:
        with self._lock:
            self.core.set_motion(motion_from_message(msg))
            self._motion_s = time.time()

    def _on_heartbeat(self, _msg: m.GsHeartbeat, _key: str) -> None:
        self._gs_seen_s = time.time()

    def _on_command(self, msg: m.Command, _key: str) -> None:
        if msg.target not in ("all", self.id):
            return
        self._gs_seen_s = time.time()
        self.apply_command(msg.command)

    def apply_command(self, command: str) -> None:
        """Mode changes; an emergency stop latches until 'land'."""
        if command == "emergency_stop":
            self.mode = AgentMode.EMERGENCY
            self.vehicle.hold()
            self._send(braking_hover_command(self.vehicle.state(), self.core.params))
        elif command == "land":
            self.mode = AgentMode.LANDING
            self.vehicle.land()
        elif self.mode in (AgentMode.EMERGENCY, AgentMode.LANDING):
            return
        elif command == "hold":
            self.mode = AgentMode.HOLD
        elif command in ("start", "takeoff"):
            self.mode = AgentMode.FLYING if command == "start" else AgentMode.HOVER

    def _on_join(self, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        self._alive_agents.add(agent_id)
        with self._lock:
            self.core.rejoin_agent(agent_id)

    def _on_leave(self, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        if agent_id == self.id:  # our own token: this session lost the router, we did not leave
            LOG.warning("own liveliness token gone: the link to the swarm is down")
            return
        self._alive_agents.discard(agent_id)
        with self._lock:
            self.core.forget_agent(agent_id, time.time())
        LOG.info("agent %s left: its data is dropped", agent_id)

    # ---- the loop -----------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """tick() at rate_hz on a transport.realtime loop: a tick that ends after the next
        one was due is a deadline miss; a lag beyond one period is dropped, not caught up."""
        self.loop.run(stop, self._tick_now)

    def _tick_now(self) -> None:
        self.tick(time.time())

    @property
    def deadline_misses(self) -> int:
        return self.loop.overruns

    def _gs_timed_out(self, now: float) -> bool:
        return self._gs_seen_s is not None and now - self._gs_seen_s > self.config.gs_timeout_s

    def _effective_mode(self, now: float) -> AgentMode:
        if self.mode is AgentMode.FLYING and self._gs_timed_out(now):
            return AgentMode.HOLD
        return self.mode

    def _hold_reason(self, now: float) -> HoldReason:
        """Why a tick does not fly the controller (see tick)."""
        if self.mode is not AgentMode.FLYING:
            return _COMMANDED_HOLDS[self.mode]
        return HoldReason.GS_TIMEOUT if self._gs_timed_out(now) else HoldReason.NO_FORMATION

    def tick(self, now: float) -> ControlStep:
        state = self.vehicle.state()
        with self._lock:
            if state is not None:
                self.core.on_state(state)
            if now - self._motion_s > self.config.motion_timeout_s:
                self.core.set_motion(TrivialMotion())
            mode = self._effective_mode(now)
            if mode is AgentMode.FLYING and self.core.reference is not None:
                step = self.core.step(now)
                self.fallbacks += step.is_fallback
            else:
                step = ControlStep(braking_hover_command(state, self.core.params), None,
                                   StepMode.HOLD, solver_status=None,
                                   hold_reason=self._hold_reason(now))
            published_bearings = self.core.fresh_own_bearings(now)
            reference = self.core.reference  # the one these bearings were chosen for
            source_stamp = self.core.newest_bearing_stamp()
        if mode is not AgentMode.LANDING:
            self.vehicle.source_bearing_stamp_s = source_stamp
            self._send(step.thrust_rates)
        self.last_step = step
        self.steps += 1
        self._publish_outputs(now, state, step, published_bearings, reference)
        return step

    def _send(self, command: ThrustRates) -> None:
        """Every command passes the one clamp (agent.command.CommandGate: finite, within
        VehicleParams' bounds) right before the vehicle.

        Backends that do not carry commands over Zenoh (mavsdk) get a mirror published on
        sim/<id>/command: a record for the monitor, the recorder and the latency report.
        """
        safe = self.gate(command)
        self.vehicle.send(safe)
        if self._mirror is not None:
            now = time.time()
            self._mirror.put(agent_id=self.id, thrust_n=float(safe.thrust_n),
                             rates_body=np.asarray(safe.rates_body_rad_s, float),
                             built_stamp_s=now,
                             source_bearing_stamp_s=self.core.newest_bearing_stamp() or now)

    # ---- outputs ------------------------------------------------------------------------
    def _publish_outputs(self, now: float, state: VehicleState | None, step: ControlStep,
                         bearings: dict[int, np.ndarray],
                         reference: FormationReference | None) -> None:
        if state is not None:
            yaw = float(yaw_from_quaternion(state.quaternion))
            self._publish["yaw"].put(yaw_rad=yaw,
                                     yaw_rate_rad_s=float(state.rates_body_rad_s[2]))
        targets = tuple(sorted(bearings))
        with self._lock:
            stamps = self.core.bearing_stamps(list(targets))
        self._publish["bearings"].put(
            agent_id=self.id, targets=targets,
            bearings=np.array([bearings[j] for j in targets]).reshape(-1, 3),
            measured_stamp_s=np.array(stamps, float))
        every_status = max(int(self.config.rate_hz / self.config.status_hz), 1)
        if self.steps % every_status == 0:
            self.publish_status(now, step, bearings, reference)
        every_traj = max(int(self.config.rate_hz / self.config.trajectory_hz), 1)
        if step.predicted_positions_yaw is not None and self.steps % every_traj == 0 \
                and state is not None:
            self._publish["trajectory"].put(
                agent_id=self.id, positions_yaw=np.asarray(step.predicted_positions_yaw),
                yaw_rad=float(yaw_from_quaternion(state.quaternion)))

    def own_bearing_error(self, bearings: dict[int, np.ndarray],
                          reference: FormationReference | None) -> float:
        """Error of these bearings against `reference`, the formation they were chosen for (a
        switch may land on another thread between the control step and this status)."""
        if reference is None or not bearings:
            return -1.0
        targets = sorted(j for j in bearings if (self.id, j) in reference.desired_bearings)
        if not targets:
            return -1.0
        desired = np.array([reference.desired_bearings[(self.id, j)] for j in targets])
        return normalized_bearing_error(np.array([bearings[j] for j in targets]), desired)

    def publish_status(self, now: float, step: ControlStep, bearings: dict[int, np.ndarray],
                       reference: FormationReference | None) -> None:
        mode = self._effective_mode(now)
        status_mode = mode
        if mode is AgentMode.FLYING and step.mode is StepMode.HOLD:
            status_mode = AgentMode.HOLD
        self._publish["status"].put(
            agent_id=self.id, mode=status_mode,
            controller=self.core.config.controller,
            solve_ms=float(step.solve_ms), iterations=int(step.iterations),
            solver_status=step.status_text[:64], deadline_misses=self.deadline_misses,
            rejected_messages=self.bus.rejects.total,
            dropped_messages=self.bus.callback_errors + self.bus.ignored,
            data_ages_s={k: float(min(max(v, -1.0), 1e6)) for k, v in step.data_ages_s.items()},
            bearing_error=float(self.own_bearing_error(bearings, reference)), battery_fraction=-1.0,
            link_ok=bool(self.vehicle.link_ok))
