"""The ground station process: references out, membership and formation error in.

Publishes gs/formation (on change and at 1 Hz for late joiners, with a version number),
gs/motion (M_d, zero unless an input source says otherwise: checked at motion_hz and sent
when it or the measured scale changes, else at motion_keepalive_hz), gs/command
(events; the latest mode command is repeated at 1 Hz so late joiners follow, an emergency
stop at once and never rate-limited) and gs/heartbeat (5 Hz). Watches agent liveliness and
computes the formation's bearing error from the mocap truth.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation.metrics import frame_error
from formation.spec import FormationSpec
from formation.trivial import TrivialMotion, formation_scale
from protocol import keys
from protocol import messages as m
from transport.bus import Bus, TypedPublisher
from transport.realtime import RealTimeLoop

LOG = logging.getLogger("groundstation")


MOCAP_FRESH_S = 0.5
"""A mocap frame older than this gives no scale measurement (MotionRef) and makes the arena
autopilot command zero M_d (groundstation/pilot.py)."""
READY_MODES = frozenset({"hover", "hold", "flying"})
"""Agent status modes from which 'start' flies the formation (agent/mode_machine.py)."""


SCALE_CHANGE = 0.005
"""A measured formation scale within this fraction of the last one sent is not news (the
agents' d_hat moves with it: 0.5 % of a distance)."""


@dataclass(frozen=True)
class GsOptions:
    motion_hz: float = 50.0
    """How often the motion source is read (and a changed motion sent)."""
    motion_keepalive_hz: float = 10.0
    """An unchanged motion and scale are sent again at this rate (agents zero the motion
    after motion_timeout_s, 0.5 s, without one); every agent receives each MotionRef, so
    50 Hz of unchanged references were a fifth of what an agent receives."""
    heartbeat_hz: float = 5.0
    formation_repeat_s: float = 1.0
    command_repeat_s: float = 1.0


@dataclass
class SwarmView:
    """What the ground station knows of the swarm; read by the monitor and the report."""

    alive: set[int] = field(default_factory=set)
    left: dict[int, float] = field(default_factory=dict)
    """agent id -> wall time it left."""
    joined: dict[int, float] = field(default_factory=dict)
    statuses: dict[int, m.AgentStatus] = field(default_factory=dict)
    mocap: m.MocapFrame | None = None
    mocap_received_s: float = 0.0
    """Wall time the newest mocap frame arrived (this computer's clock)."""
    error: float | None = None
    error_series: list[tuple[float, float]] = field(default_factory=list)
    sim_alive: bool = False

    def ready_agents(self) -> set[int]:
        """Alive agents ready to fly the formation: their last status says the agent is in
        offboard, hovering or holding (not landing, stopped or in a failsafe), with its own
        bearings. The ground station's automatic 'start' waits for these, so that no agent
        flies the formation while a neighbour is still coming up."""
        return {i for i in self.alive if (s := self.statuses.get(i)) is not None
                and s.mode in READY_MODES and s.offboard and s.bearing_error >= 0.0}


class GroundStation:
    def __init__(self, bus: Bus, spec: FormationSpec, options: GsOptions | None = None) -> None:
        self.bus = bus
        self.options = options or GsOptions()
        self.view = SwarmView()
        self.spec = spec
        self.version = 0
        self.motion = TrivialMotion()
        self.motion_source: Callable[[float], TrivialMotion] | None = None
        self._last_motion: tuple[tuple[tuple[float, ...], float, float], float] | None = None
        """What publish_motion last sent: (velocity, yaw rate, scale rate), scale."""
        self.last_mode_command: str | None = None
        self.loop = RealTimeLoop(1.0 / self.options.motion_hz)
        """The motion-rate loop of run(): overruns and slip."""
        self._lock = threading.Lock()
        swarm = bus.swarm
        self._pub: dict[str, TypedPublisher[Any]] = {
            "formation": bus.publisher(keys.gs_formation(swarm), m.FormationRef),
            "motion": bus.publisher(keys.gs_motion(swarm), m.MotionRef),
            "command": bus.publisher(keys.gs_command(swarm), m.Command),
            "heartbeat": bus.publisher(keys.gs_heartbeat(swarm), m.GsHeartbeat),
        }
        bus.declare_token(keys.gs_alive(swarm))
        bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE), self._on_join,
                             self._on_leave)
        bus.watch_liveliness(keys.sim_alive(swarm), lambda _k: self._set_sim(True),
                             lambda _k: self._set_sim(False))
        bus.subscribe(keys.expr(swarm, keys.Kind.AGENT_STATUS), m.AgentStatus, self._on_status)
        bus.subscribe(keys.sim_mocap(swarm), m.MocapFrame, self._on_mocap)

    # ---- inputs -------------------------------------------------------------------------
    def _set_sim(self, alive: bool) -> None:
        self.view.sim_alive = alive

    def _on_join(self, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        self.view.alive.add(agent_id)
        self.view.joined[agent_id] = time.time()
        LOG.info("agent %d joined", agent_id)

    def _on_leave(self, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        self.view.alive.discard(agent_id)
        self.view.left[agent_id] = time.time()
        LOG.warning("agent %d left", agent_id)

    def _on_status(self, msg: m.AgentStatus, _key: str) -> None:
        self.view.statuses[msg.agent_id] = msg

    def _on_mocap(self, msg: m.MocapFrame, _key: str) -> None:
        self.view.mocap = msg
        self.view.mocap_received_s = time.time()
        with self._lock:
            spec = self.spec
        error = frame_error(msg.ids, msg.positions, msg.yaws, spec.ids, spec.edges,
                            spec.desired_bearings())
        if error is not None:
            self.view.error = error
            self.view.error_series.append((msg.stamp_s, error))

    # ---- outputs ------------------------------------------------------------------------
    def set_formation(self, spec: FormationSpec) -> None:
        with self._lock:
            self.spec = spec
            self.version += 1
        self.publish_formation()

    def publish_formation(self) -> None:
        with self._lock:
            spec, version = self.spec, self.version
        self._pub["formation"].put(
            version=version, name=spec.name[:64], ids=tuple(spec.ids),
            edges=tuple((int(i), int(j)) for i, j in spec.edge_ids()),
            desired_bearings=spec.desired_bearings(), desired_positions=spec.positions,
            scale=1.0)

    def command(self, name: str, target: str | int = "all") -> None:
        """Send a mode command now (an emergency stop is never delayed or dropped)."""
        self._pub["command"].put(command=name, target=target)
        if target == "all" and name in ("start", "hold", "land", "emergency_stop", "takeoff"):
            self.last_mode_command = name

    def publish_motion(self, now: float, force: bool = True) -> bool:
        """Send the motion reference (M_d and the measured scale); with force False only
        when it differs from the last one sent (the scale by more than SCALE_CHANGE).
        Returns whether it was sent."""
        motion = self.motion_source(now) if self.motion_source else self.motion
        self.motion = motion
        sent = (tuple(np.asarray(motion.velocity_world, float).tolist()),
                float(motion.yaw_rate_rad_s), float(motion.scale_rate_m_s))
        scale = self.measured_scale(now)
        last = self._last_motion
        if not force and last is not None and last[0] == sent and (
                scale == last[1] or (scale > 0 and last[1] > 0
                                     and abs(scale - last[1]) <= SCALE_CHANGE * last[1])):
            return False
        self._pub["motion"].put(velocity_world=np.asarray(sent[0]), yaw_rate_rad_s=sent[1],
                                scale_rate_m_s=sent[2], scale_m=scale)
        self._last_motion = (sent, scale)
        return True

    def measured_scale(self, now: float) -> float:
        """s_F of the newest mocap frame (formation.trivial.formation_scale), -1.0 when there
        is none fresher than MOCAP_FRESH_S."""
        frame = self.view.mocap
        if frame is None or now - self.view.mocap_received_s > MOCAP_FRESH_S \
                or len(frame.positions) < 2:
            return -1.0
        scale = float(formation_scale(np.asarray(frame.positions, float)))
        return scale if np.isfinite(scale) and 1e-3 <= scale <= 1e3 else -1.0

    def run(self, stop: threading.Event, on_tick: Callable[[float], None] | None = None
            ) -> None:
        """Publish at the configured rates until stop; on_tick(now) runs every motion tick
        (a transport.realtime loop at motion_hz: overruns and slip in self.loop)."""
        o = self.options
        self.publish_formation()
        last = {"formation": time.monotonic(), "heartbeat": 0.0, "command": time.monotonic(),
                "motion": 0.0}

        def tick() -> None:
            mono, now = time.monotonic(), time.time()
            if on_tick:
                on_tick(now)
            if self.publish_motion(now, force=mono - last["motion"] >= 1.0 / o.motion_keepalive_hz):
                last["motion"] = mono
            if mono - last["heartbeat"] >= 1.0 / o.heartbeat_hz:
                self._pub["heartbeat"].put()
                last["heartbeat"] = mono
            if mono - last["formation"] >= o.formation_repeat_s:
                self.publish_formation()
                last["formation"] = mono
            if self.last_mode_command and mono - last["command"] >= o.command_repeat_s:
                self._pub["command"].put(command=self.last_mode_command, target="all")
                last["command"] = mono

        self.loop.run(stop, tick)
