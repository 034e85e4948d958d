"""The agent process: AgentCore plus I/O. One per vehicle.

Inputs (Zenoh): its bearings (sim/<id>/bearings or the mocap bridge), its neighbours' yaws and
bearings (agent/<j>/bearings for each agent j it measures or is measured by: one subscription
per neighbour, re-declared when the formation changes), the ground station's formation,
motion, commands and heartbeat. Its vehicle's state and commands go through an
agent.vehicle.Vehicle backend (zenoh, mavsdk). Outputs: agent/<id>/{bearings,status,trajectory}
and a liveliness token.

Event-driven: a control step runs when a new own-bearing sample arrives (rate-limited to
the control rate), and by the timer fallback when bearings stop (transport/realtime.py
run_on_trigger; the fallback steps are counted in the status's timer_ticks). The high-rate
streams a step reads (the neighbours' bearings, the motion) are polled subscriptions,
handled at the start of each step on the control thread; the own sensor frame (bearings, and
with the zenoh backend the vehicle's state: one SimBearings, the trigger), the formation, the
commands and the heartbeat keep their callbacks.

Modes: agent/mode_machine.py. Offboard: every step reads the vehicle's status. While the
vehicle is out of offboard the agent brakes (its setpoints reach nothing but keep the stream
PX4 needs to re-enter offboard) and its status reports the vehicle's true mode, never
'flying'. After a watchdog trip (its own loop stalled) it resumes offboard once the loop has
run on time for RESUME_AFTER_S and PX4 is still in the HOLD the watchdog left it in; any
other mode means a pilot or a failsafe took over, and the agent leaves the vehicle to it. A
disarmed vehicle (landed, or crashed: PX4 disarms it) is reported 'landed'.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.command import CommandGate
from agent.core import AgentCore, ControlStep
from agent.fallback import braking_hover_command
from agent.messages_io import motion_from_message, reference_from_message, scale_from_message
from agent.mode_machine import ModeMachine, VehicleRequest
from agent.modes import AgentMode, DHatMode, HoldReason, StepMode
from agent.reference import FormationReference
from agent.vehicle import (
    CommandStamp,
    OffboardExit,
    SensorFrameSource,
    Vehicle,
    VehicleError,
    VehicleStatus,
)
from formation.metrics import normalized_bearing_error
from formation.trivial import TrivialMotion
from formation.types import ThrustRates, VehicleState
from protocol import keys
from protocol import messages as m
from transport.bus import Bus, Subscription, TypedPublisher
from transport.realtime import RealTimeLoop, Trigger

LOG = logging.getLogger("agent")
RESUME_AFTER_S = 0.5
"""After a watchdog trip: the loop runs on time this long before offboard is resumed."""
RESUME_TIMEOUT_S = 5.0
VEHICLE_STATUS_MODES: dict[str, str] = {
    "hold": AgentMode.HOLD, "land": AgentMode.LANDING, "takeoff": "takeoff", "rtl": "failsafe",
    "offboard": AgentMode.HOLD}
"""A vehicle out of offboard: its autopilot mode -> the agent's status mode; any other (a
pilot's posctl, altctl, manual, ...) is 'manual'. ('offboard' here: the backend stopped
streaming and PX4 has not reported the switch yet.)"""
LANDED = "landed"
"""The status mode of a disarmed vehicle, whatever the agent's own mode."""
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

    def __init__(self, core: AgentCore, bus: Bus, vehicle: Vehicle,
                 config: AgentLoopConfig) -> None:
        self.core = core
        self.bus = bus
        self.vehicle = vehicle
        self.config = config
        self.id = core.agent_id
        self.modes = ModeMachine.initial(config.autostart, config.gs_timeout_s)
        self.loop = RealTimeLoop(1.0 / config.rate_hz)
        self.gate = CommandGate(core.params)
        self.fallbacks = 0
        """Steps flown on a fallback command (solver fallback, no data, no state)."""
        self.steps = 0
        self.last_step: ControlStep | None = None
        self.vehicle_status: VehicleStatus = vehicle.status()
        self._lock = threading.Lock()
        self._motion_s = 0.0
        self._alive_agents: set[int] = set()
        self._neighbours: frozenset[int] = frozenset()
        """The agents this one measures or is measured by (the formation's), set on a
        formation; the control thread re-declares the subscriptions to match."""
        self._neighbour_subs: dict[int, Subscription] = {}
        self._plan_subs: dict[int, Subscription] = {}
        """agent/<j>/trajectory of the same neighbours, when the NMPC avoids collisions (the
        separation constraint's neighbour prediction: agent/neighbour_plans.py)."""
        self.bearing_trigger = Trigger()
        """Set by each new own-bearing sample: it releases a control step."""
        self.control_cpu_s = 0.0
        """Thread CPU time of the control steps (AgentCore.step), for the status."""
        self.solve_s = 0.0
        """The solver's CPU time in those steps (agent/solver_clock.py; without that clock,
        the sum of their solve_ms, wall time), for the status."""
        self._publish = self._declare_publishers()
        self._command_record: TypedPublisher[m.VehicleCommand] | None = None
        if not vehicle.commands_on_bus:
            self._command_record = bus.publisher(keys.sim_command(bus.swarm, self.id),
                                                 m.VehicleCommand)
        self._commands_sent = 0
        self._last_tick_s: float | None = None
        self._on_time_since_s = 0.0
        self._resuming: threading.Thread | None = None
        self._subscribe()

    @property
    def mode(self) -> AgentMode:
        """The commanded agent mode (agent/mode_machine.py)."""
        return self.modes.mode

    # ---- wiring -------------------------------------------------------------------------
    def _declare_publishers(self) -> dict[str, TypedPublisher[Any]]:
        swarm, i = self.bus.swarm, self.id
        self.bus.declare_token(keys.agent_alive(swarm, i))
        return {
            "bearings": self.bus.publisher(keys.agent_bearings(swarm, i), m.AgentBearings),
            "status": self.bus.publisher(keys.agent_status(swarm, i), m.AgentStatus),
            "trajectory": self.bus.publisher(keys.agent_trajectory(swarm, i),
                                             m.AgentTrajectory),
        }

    def _subscribe(self) -> None:
        swarm = self.bus.swarm
        sub = self.bus.subscribe
        if isinstance(self.vehicle, SensorFrameSource):  # it holds sim/<id>/bearings
            self.vehicle.add_frame_listener(self._on_own_bearings)
        else:
            sub(keys.sim_bearings(swarm, self.id), m.SimBearings, self._on_own_bearings)
        sub(keys.gs_formation(swarm), m.FormationRef, self._on_formation)
        self._motion_sub = sub(keys.gs_motion(swarm), m.MotionRef, self._on_motion,
                               polled=True)
        sub(keys.gs_command(swarm), m.Command, self._on_command)
        sub(keys.gs_heartbeat(swarm), m.GsHeartbeat, self._on_heartbeat)
        self.bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE), self._on_join,
                                  self._on_leave)

    def _match_neighbour_subscriptions(self) -> None:
        """One subscription per neighbour's agent/<j>/bearings (O(degree), not O(n)): the
        formation's neighbours, declared and undeclared on the control thread (never from a
        Zenoh callback)."""
        wanted = self._neighbours
        _reconcile(self._neighbour_subs, wanted, lambda j: self.bus.subscribe(
            keys.agent_bearings(self.bus.swarm, j), m.AgentBearings, self._on_neighbour,
            polled=True))
        nmpc = self.core.nmpc
        plans_wanted = wanted if nmpc is not None and nmpc.config.collision_avoidance \
            and self.core.config.neighbour_plans else frozenset()
        _reconcile(self._plan_subs, plans_wanted, lambda j: self.bus.subscribe(
            keys.agent_trajectory(self.bus.swarm, j), m.AgentTrajectory,
            self._on_neighbour_plan, polled=True))

    @property
    def subscribed_neighbours(self) -> frozenset[int]:
        return frozenset(self._neighbour_subs)

    def _on_own_bearings(self, msg: m.SimBearings, key: str) -> None:
        if msg.agent_id != self.id:
            self.bus.rejects.reject(key, f"bearings of agent {msg.agent_id} on our key")
            return
        with self._lock:
            self.core.on_own_bearings(list(msg.targets), np.asarray(msg.bearings),
                                      msg.measured_stamp_s, msg.frame)
            if msg.detected:
                self.core.on_detections(list(msg.detected), np.asarray(msg.detected_bearings),
                                        msg.detected_ranges_m.tolist(), msg.measured_stamp_s)
        self.bearing_trigger.set()

    def _neighbour_sender(self, msg: m.AgentBearings | m.AgentTrajectory, key: str,
                          what: str) -> int | None:
        """The id of the neighbour whose key `msg` came on, or None (counted and dropped)
        when another agent sent it, it names another agent, or it is our own."""
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        if msg.sender != _agent_sender(agent_id) or msg.agent_id != agent_id \
                or agent_id == self.id:
            self.bus.rejects.reject(key, f"{what} of agent {msg.agent_id} from {msg.sender!r} "
                                    f"on agent {agent_id}'s key")
            return None
        return agent_id

    def _on_neighbour(self, msg: m.AgentBearings, key: str) -> None:
        """A neighbour's yaw and bearings (one message per neighbour per control step)."""
        agent_id = self._neighbour_sender(msg, key, "bearings")
        if agent_id is None:
            return
        with self._lock:
            self.core.on_neighbour_yaw(agent_id, msg.yaw_rad, msg.stamp_s)
            self.core.on_neighbour_bearings(agent_id, list(msg.targets),
                                            np.asarray(msg.bearings),
                                            list(msg.measured_stamp_s))
            if msg.ranges_of:
                self.core.on_neighbour_detections(agent_id, {
                    j: (direction, float(r), float(t)) for j, direction, r, t in
                    zip(msg.ranges_of, msg.ranges_directions, msg.ranges_m,
                        msg.ranges_stamp_s)})

    def _on_neighbour_plan(self, msg: m.AgentTrajectory, key: str) -> None:
        """A neighbour's NMPC plan, stamped when it was published (the solve's time)."""
        agent_id = self._neighbour_sender(msg, key, "trajectory")
        if agent_id is None:
            return
        with self._lock:
            self.core.on_neighbour_plan(agent_id, np.asarray(msg.positions_yaw), msg.yaw_rad,
                                        msg.stamp_s)

    def _on_formation(self, msg: m.FormationRef, _key: str) -> None:
        if self.id not in msg.ids:
            LOG.warning("formation %r (v%d) has no agent %d", msg.name, msg.version, self.id)
            return
        reference = reference_from_message(msg)
        with self._lock:
            self.core.set_reference(reference)
        if self.core.config.d_hat_mode == DHatMode.SHAPE:  # the shape needs every bearing
            self._neighbours = frozenset(msg.ids) - {self.id}
        else:
            self._neighbours = frozenset(reference.out_neighbours(self.id)
                                         + reference.in_neighbours(self.id))

    def _on_motion(self, msg: m.MotionRef, _key: str) -> None:
        with self._lock:
            self.core.set_motion(motion_from_message(msg), scale_from_message(msg))
            self._motion_s = time.time()

    def _on_heartbeat(self, _msg: m.GsHeartbeat, _key: str) -> None:
        self.modes.heartbeat(time.time())

    def _on_command(self, msg: m.Command, _key: str) -> None:
        if msg.target not in ("all", self.id):
            return
        self.apply_command(msg.command)

    def apply_command(self, command: str) -> None:
        """A ground-station command: the mode machine, then what it asks of the vehicle."""
        request = self.modes.command(command, time.time())
        if request is VehicleRequest.AUTOPILOT_HOLD:
            self.vehicle.autopilot_hold()
            self._send(braking_hover_command(self.vehicle.state(), self.core.params),
                       time.time(), 0.0)
        elif request is VehicleRequest.LAND:
            self.vehicle.land()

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
        """tick() on each new own-bearing sample, at most at rate_hz, with the timer
        fallback at 1.5 periods (transport.realtime run_on_trigger): a tick that ends more
        than one period after the sample (or the fallback's due time) is a deadline miss."""
        self.loop.run_on_trigger(stop, self._tick_now, self.bearing_trigger)
        self.wait_for_resume()

    def _tick_now(self) -> None:
        self.tick(time.time())

    @property
    def deadline_misses(self) -> int:
        return self.loop.overruns

    def wait_for_resume(self, timeout_s: float = RESUME_TIMEOUT_S + 2.0) -> None:
        """Join a resume_offboard() in progress (before the vehicle is shut down)."""
        if self._resuming is not None:
            self._resuming.join(timeout_s)

    def _out_of_offboard(self) -> bool:
        """The agent's setpoints should fly the vehicle, but it is not in offboard."""
        return not self.vehicle_status.offboard and self.modes.wants_offboard()

    def _effective_mode(self, now: float) -> AgentMode:
        """The mode flown this step: the mode machine's, braking while out of offboard."""
        mode = self.modes.effective(now)
        if mode is not AgentMode.LANDING and self._out_of_offboard():
            return AgentMode.HOLD
        return mode

    def _hold_reason(self, now: float) -> HoldReason:
        """Why a tick does not fly the controller (see tick)."""
        if self._out_of_offboard():
            return HoldReason.NOT_OFFBOARD
        if self.modes.mode is not AgentMode.FLYING:
            return _COMMANDED_HOLDS[self.modes.mode]
        return HoldReason.GS_TIMEOUT if self.modes.gs_lost(now) else HoldReason.NO_FORMATION

    # ---- offboard supervision -----------------------------------------------------------
    def _note_tick(self, now_mono: float) -> None:
        """Tracks since when the loop has run on time (a gap > 3 periods restarts it)."""
        if self._last_tick_s is None or now_mono - self._last_tick_s > 3.0 / self.config.rate_hz:
            self._on_time_since_s = now_mono
        self._last_tick_s = now_mono

    def _supervise_offboard(self, now_mono: float) -> None:
        """Read the vehicle's status; resume offboard after a watchdog trip once the loop
        is on time again and PX4 is still holding (anything else: a pilot or a failsafe)."""
        self._note_tick(now_mono)
        status = self.vehicle.status()
        if status.offboard_exit is not self.vehicle_status.offboard_exit:
            LOG.warning("vehicle %s offboard (%s); vehicle mode %s",
                        "back in" if status.offboard else "left",
                        status.offboard_exit or "resumed", status.mode)
        self.vehicle_status = status
        if self._should_resume(status, now_mono):
            self._resuming = threading.Thread(target=self._resume, name="resume-offboard",
                                              daemon=True)
            self._resuming.start()

    def _should_resume(self, status: VehicleStatus, now_mono: float) -> bool:
        return (not status.offboard and status.offboard_exit is OffboardExit.WATCHDOG
                and status.mode == "hold" and status.link_ok and self.modes.wants_offboard()
                and now_mono - self._on_time_since_s >= RESUME_AFTER_S
                and (self._resuming is None or not self._resuming.is_alive()))

    def _resume(self) -> None:
        try:
            self.vehicle.resume_offboard(RESUME_TIMEOUT_S)
        except VehicleError as exc:
            LOG.error("cannot resume offboard: %s", exc)

    # ---- the control step ---------------------------------------------------------------
    def tick(self, now: float) -> ControlStep:
        self._supervise_offboard(time.monotonic())
        if self._neighbours != self.subscribed_neighbours:
            self._match_neighbour_subscriptions()
        self._drain_streams()
        state = self.vehicle.state()
        with self._lock:
            if state is not None:
                self.core.on_state(state)
            if now - self._motion_s > self.config.motion_timeout_s:
                self.core.set_motion(TrivialMotion())
            mode = self._effective_mode(now)
            if mode is AgentMode.FLYING and self.core.reference is not None:
                cpu_s = time.thread_time()
                step = self.core.step(now)
                self.control_cpu_s += time.thread_time() - cpu_s
                self.solve_s = getattr(self.core.nmpc, "solve_cpu_s",
                                       self.solve_s + step.solve_ms * 1e-3)
                self.fallbacks += step.is_fallback
            else:
                step = ControlStep(braking_hover_command(state, self.core.params), None,
                                   StepMode.HOLD, solver_status=None,
                                   hold_reason=self._hold_reason(now))
            published_bearings = self.core.fresh_own_bearings(now)
            reference = self.core.reference  # the one these bearings were chosen for
            source_stamp = self.core.newest_bearing_stamp()
        if mode is not AgentMode.LANDING:
            self._send(step.thrust_rates, now, source_stamp)
        self.last_step = step
        self.steps += 1
        self._publish_outputs(now, state, step, published_bearings, reference)
        return step

    def _drain_streams(self) -> None:
        """The neighbours' bearings and the motion that arrived since the last step, handled
        here on the control thread (polled subscriptions: transport.bus); the zenoh
        backend's state comes with the own bearings (one sensor frame, sim/<id>/bearings)."""
        self._motion_sub.drain()
        for subscription in [*self._neighbour_subs.values(), *self._plan_subs.values()]:
            subscription.drain()

    def _send(self, command: ThrustRates, built_s: float, source_bearing_s: float) -> None:
        """Every command passes the one clamp (agent.command.CommandGate: finite, within
        VehicleParams' bounds) right before the vehicle; backends do not clamp.

        Backends that do not carry commands over Zenoh (mavsdk) get a record published on
        sim/<id>/command (the monitor, the recorder and the latency report read it), with
        the stamp the setpoint went out with; its header seq is CommandStamp.sequence.
        """
        safe = self.gate(command)
        stamp = CommandStamp(self._commands_sent, built_s, source_bearing_s)
        self._commands_sent += 1
        setpoint_stamp_ms = self.vehicle.send(safe, stamp)
        if self._command_record is not None:
            self._command_record.put(
                agent_id=self.id, thrust_n=float(safe.thrust_n),
                rates_body=np.asarray(safe.rates_body_rad_s, float), built_stamp_s=stamp.built_s,
                source_bearing_stamp_s=stamp.source_bearing_s or stamp.built_s,
                setpoint_stamp_ms=setpoint_stamp_ms)

    # ---- outputs ------------------------------------------------------------------------
    def _publish_outputs(self, now: float, state: VehicleState | None, step: ControlStep,
                         bearings: dict[int, np.ndarray],
                         reference: FormationReference | None) -> None:
        # the state's yaw, as the core took it from this same state in tick's on_state
        yaw_rad = self.core.own_yaw()
        if state is not None:
            targets = tuple(sorted(bearings))
            with self._lock:
                stamps = self.core.bearing_stamps(list(targets))
                seen = self.core.detections.fresh(now)
            ranges_of = tuple(sorted(seen))
            self._publish["bearings"].put(
                agent_id=self.id, yaw_rad=yaw_rad,
                yaw_rate_rad_s=float(state.rates_body_rad_s[2]), targets=targets,
                bearings=np.array([bearings[j] for j in targets]).reshape(-1, 3),
                measured_stamp_s=np.array(stamps, float), ranges_of=ranges_of,
                ranges_m=np.array([seen[j][1] for j in ranges_of]),
                ranges_stamp_s=np.array([seen[j][2] for j in ranges_of]),
                ranges_directions=np.array([seen[j][0] for j in ranges_of]).reshape(-1, 3))
        every_status = max(int(self.config.rate_hz / self.config.status_hz), 1)
        if self.steps % every_status == 0:
            self.publish_status(now, step, bearings, reference)
        every_traj = max(int(self.config.rate_hz / self.config.trajectory_hz), 1)
        if step.predicted_positions_yaw is not None and self.steps % every_traj == 0 \
                and state is not None:
            self._publish["trajectory"].put(
                agent_id=self.id, positions_yaw=np.asarray(step.predicted_positions_yaw),
                yaw_rad=yaw_rad)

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

    def status_mode(self, now: float, step: ControlStep) -> str:
        """The status message's mode: never 'flying' unless the controller flies the vehicle.
        A disarmed vehicle is 'landed' (PX4 disarms after a landing, and a crashed vehicle)."""
        vehicle = self.vehicle_status
        if not vehicle.armed:
            return LANDED
        if not vehicle.offboard and self.modes.wants_offboard():
            return VEHICLE_STATUS_MODES.get(vehicle.mode, "manual")
        mode = self.modes.effective(now)
        if mode is AgentMode.FLYING and step.mode is StepMode.HOLD:
            return AgentMode.HOLD
        return mode

    def publish_status(self, now: float, step: ControlStep, bearings: dict[int, np.ndarray],
                       reference: FormationReference | None) -> None:
        vehicle = self.vehicle_status
        self._publish["status"].put(
            agent_id=self.id, mode=self.status_mode(now, step),
            controller=self.core.config.controller,
            solve_ms=float(step.solve_ms), iterations=int(step.iterations),
            solver_status=step.status_text[:64], deadline_misses=self.deadline_misses,
            rejected_messages=self.bus.rejects.total,
            dropped_messages=self.bus.callback_errors + self.bus.ignored,
            data_ages_s={k: float(min(max(v, -1.0), 1e6)) for k, v in
                         list(step.data_ages_s.items())[:m.MAX_STATUS_AGES]},
            bearing_error=float(self.own_bearing_error(bearings, reference)), battery_fraction=-1.0,
            link_ok=bool(vehicle.link_ok), vehicle_mode=vehicle.mode[:16],
            offboard=bool(vehicle.offboard), offboard_exit=str(vehicle.offboard_exit),
            vehicle_sends=vehicle.sends, replaced_nonfinite=self.gate.replaced_nonfinite,
            clamped=self.gate.clamped, watchdog_trips=vehicle.watchdog_trips,
            link_losses=vehicle.link_losses, offboard_resumes=vehicle.offboard_resumes,
            loop_slipped_s=float(self.loop.slipped_s), received_samples=self.bus.received,
            timer_ticks=self.loop.timer_ticks, control_cpu_s=float(self.control_cpu_s),
            solve_s=float(self.solve_s))


@functools.cache
def _agent_sender(agent_id: int) -> str:
    """The header sender of agent agent_id's messages (made once per id, not per sample)."""
    return f"agent/{agent_id}"


def _reconcile(subscriptions: dict[int, Subscription], wanted: frozenset[int],
               subscribe: Callable[[int], Subscription]) -> None:
    """Undeclare the subscriptions of ids no longer wanted, declare the new ones (by id)."""
    for gone in set(subscriptions) - wanted:
        subscriptions.pop(gone).undeclare()
    for new in sorted(wanted - set(subscriptions)):
        subscriptions[new] = subscribe(new)
