"""The bridge: a reader thread takes frames from a PoseSource; a loop publishes at the
agents' control rate (default 50 Hz: each bearing sample releases a control step)
sim/<id>/bearings (SimBearings, (7) or body frame) and
sim/mocap (MocapFrame), exactly as simulator/process.py does.

A body is `missing` when the newest frame does not hold it (never seen, occluded, unseen) and
`stale` when its newest pose is older than stale_s (the source stalled or the link dropped).
Either way it is listed in SimBearings.missing (as a target; an unseen observer reports all
its targets missing) and MocapFrame.missing, counted per body, and logged on each change.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation.bearings import bearing_body, bearing_yaw
from formation.quaternion import wrap_angle, yaw_from_quaternion
from formation.spec import FormationSpec
from mocap.poses import Frame, Pose, PoseSource
from protocol import keys
from protocol import messages as m
from transport.bus import Bus
from transport.realtime import RealTimeLoop

LOG = logging.getLogger("mocap")


@dataclass(frozen=True)
class BridgeOptions:
    rate_hz: float = 50.0
    """sim/<id>/bearings and sim/mocap rate: the agents' control rate (the simulator's
    bearing rate)."""
    stale_s: float = 0.2
    frame: str = "yaw"
    status_interval_s: float = 5.0
    """A status line (frames, rate, missing and stale counts) this often; 0: never."""


@dataclass
class BridgeStats:
    frames: int = 0
    ticks: int = 0
    missing: dict[str, int] = field(default_factory=dict)
    """Body name -> publish ticks in which it was missing."""
    stale: dict[str, int] = field(default_factory=dict)
    missing_bearings: int = 0
    """(observer, target) pairs flagged in SimBearings.missing, summed over ticks."""
    formation_updates: int = 0
    source_errors: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "ticks": self.ticks, "missing": dict(self.missing),
                "stale": dict(self.stale), "missing_bearings": self.missing_bearings,
                "formation_updates": self.formation_updates,
                "source_errors": self.source_errors}


class MocapBridge:
    def __init__(self, bus: Bus, spec: FormationSpec, names: dict[int, str],
                 options: BridgeOptions) -> None:
        if options.frame not in m.BEARING_FRAMES:
            raise ValueError(f"frame must be yaw or body, got {options.frame!r}")
        self.bus, self.names, self.options = bus, dict(names), options
        self.stats = BridgeStats()
        self._lock = threading.Lock()
        self._frame: Frame = {}
        self._ids: tuple[int, ...] = tuple(spec.ids)
        self._edges: tuple[tuple[int, int], ...] = tuple(spec.edge_ids())
        self._state: dict[str, str] = {}
        self._started = time.monotonic()
        self.loop = RealTimeLoop(1.0 / options.rate_hz)
        """Publishing ticks: overruns and slip are in the status line."""
        self._reader: threading.Thread | None = None
        self._bearing_pubs: dict[int, Any] = {}
        self._mocap_pub = bus.publisher(keys.sim_mocap(bus.swarm), m.MocapFrame)
        for agent_id in self._ids:
            self._bearings_publisher(agent_id)
        bus.subscribe(keys.gs_formation(bus.swarm), m.FormationRef, self._on_formation)
        bus.declare_token(keys.sim_alive(bus.swarm))

    def name_of(self, agent_id: int) -> str:
        return self.names.get(agent_id, f"cf{agent_id}")

    def _bearings_publisher(self, agent_id: int) -> Any:
        if agent_id not in self._bearing_pubs:
            self._bearing_pubs[agent_id] = self.bus.publisher(
                keys.sim_bearings(self.bus.swarm, agent_id), m.SimBearings)
        return self._bearing_pubs[agent_id]

    # -- inputs ----------------------------------------------------------------------------
    def _on_formation(self, msg: m.FormationRef, _key: str) -> None:
        with self._lock:
            if tuple(msg.ids) == self._ids and tuple(msg.edges) == self._edges:
                return
            self._ids, self._edges = tuple(msg.ids), tuple(msg.edges)
            self.stats.formation_updates += 1
        LOG.info("formation %r (v%d): agents %s, %d edges", msg.name, msg.version, msg.ids,
                 len(msg.edges))

    def on_frame(self, frame: Frame) -> None:
        with self._lock:
            self._frame = frame
            self.stats.frames += 1

    def read(self, source: PoseSource, stop: threading.Event) -> None:
        """The reader thread's loop: frames from `source` until stop."""
        while not stop.is_set():
            try:
                frame = source.next_frame()
            except Exception:  # noqa: BLE001 - a flaky source must not end the bridge
                self.stats.source_errors += 1
                LOG.exception("pose source failed")
                stop.wait(0.5)
                continue
            if frame is not None:
                self.on_frame(frame)

    # -- outputs ---------------------------------------------------------------------------
    def _classify(self, now: float, frame: Frame, ids: tuple[int, ...]) -> dict[int, Pose]:
        """The usable poses of `ids`; counts and logs missing and stale bodies."""
        usable: dict[int, Pose] = {}
        for agent_id in ids:
            name = self.name_of(agent_id)
            pose = frame.get(name)
            state = "missing" if pose is None else \
                "stale" if now - pose.stamp_s > self.options.stale_s else "ok"
            if state == "ok" and pose is not None:
                usable[agent_id] = pose
            else:
                counts = self.stats.missing if state == "missing" else self.stats.stale
                counts[name] = counts.get(name, 0) + 1
            if self._state.get(name, "ok") != state:
                log = LOG.info if state == "ok" else LOG.warning
                log("body %s (agent %d): %s", name, agent_id, state)
            self._state[name] = state
        return usable

    def tick(self, now: float | None = None) -> None:
        now = time.time() if now is None else now
        with self._lock:
            frame, ids, edges = self._frame, self._ids, self._edges
            self.stats.ticks += 1
            usable = self._classify(now, frame, ids)
        self._publish_mocap(ids, usable)
        for agent_id in ids:
            self._publish_bearings(agent_id, [j for i, j in edges if i == agent_id], usable, now)

    def _publish_mocap(self, ids: tuple[int, ...], usable: dict[int, Pose]) -> None:
        seen = tuple(i for i in ids if i in usable)
        positions = np.array([usable[i].position for i in seen]).reshape(-1, 3)
        quats = np.array([usable[i].quaternion for i in seen]).reshape(-1, 4)
        yaws = np.asarray(wrap_angle(yaw_from_quaternion(quats)), float).reshape(-1)
        self._mocap_pub.put(ids=seen, positions=positions, yaws=yaws,
                            missing=tuple(i for i in ids if i not in usable))

    def _publish_bearings(self, agent_id: int, wanted: list[int], usable: dict[int, Pose],
                          now: float) -> None:
        own = usable.get(agent_id)
        targets: list[int] = []
        rows: list[np.ndarray] = []
        stamps = [own.stamp_s] if own is not None else []
        for j in wanted:
            other = usable.get(j)
            if own is None or other is None:
                continue
            bearing = self._bearing(own, other.position)
            if bearing is None:
                continue
            targets.append(j)
            rows.append(bearing)
            stamps.append(other.stamp_s)
        missing = tuple(j for j in wanted if j not in targets)
        self.stats.missing_bearings += len(missing)
        self._bearings_publisher(agent_id).put(
            agent_id=agent_id, targets=tuple(targets),
            bearings=np.array(rows, float).reshape(-1, 3), frame=self.options.frame,
            measured_stamp_s=float(min(stamps)) if stamps else now, missing=missing)

    def _bearing(self, own: Pose, target: np.ndarray) -> np.ndarray | None:
        if np.linalg.norm(target - own.position) < 1e-6:
            return None  # coincident bodies: no direction
        if self.options.frame == "yaw":
            yaw = float(yaw_from_quaternion(own.quaternion))
            return bearing_yaw(own.position, yaw, target)
        return bearing_body(own.position, own.quaternion, target)

    # -- the process -----------------------------------------------------------------------
    def run(self, source: PoseSource, stop: threading.Event,
            duration_s: float | None = None) -> None:
        self._reader = reader = threading.Thread(target=self.read, args=(source, stop),
                                                 name="mocap-reader", daemon=True)
        reader.start()
        start = next_status = self._started = time.monotonic()

        def tick() -> bool:
            nonlocal next_status
            self.tick()
            mono = time.monotonic()
            if self.options.status_interval_s > 0 and mono >= next_status:
                if mono > start:
                    self.print_status()
                next_status = mono + self.options.status_interval_s
            return duration_s is None or mono - start < duration_s

        self.loop.run(stop, tick)
        stop.set()
        source.close()
        reader.join(timeout=2.0)

    @property
    def reader_alive(self) -> bool:
        """The reader is still blocked in the source (a system that sends no frames)."""
        return self._reader is not None and self._reader.is_alive()

    def print_status(self) -> None:
        s = self.stats
        elapsed_s = time.monotonic() - self._started
        print(f"mocap: frames={s.frames} ({s.frames / max(elapsed_s, 1e-9):.1f}/s) "
              f"ticks={s.ticks} missing={s.missing} stale={s.stale} "
              f"missing_bearings={s.missing_bearings} overruns={self.loop.overruns} "
              f"slipped={self.loop.slipped_s:.2f}s", flush=True)
