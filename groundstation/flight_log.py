"""A recorded flight (MCAP from the swarm recorder), decoded into series for plots and reports.

Times are the recorder's log times in seconds from t0: the ground station's first 'start'
command, or the first message when the flight never started. The bearing error is
recomputed from the mocap truth against the formation in force at each frame (the newest
gs/formation version), so a formation switch shows as a step; measured formation velocity
is the finite-difference velocity of the mocap centroid (sender stamps, smoothed over
`SMOOTH_S`).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation.metrics import error_to_angle_deg, final_error, frame_error_by_ids, time_to_threshold
from groundstation.recording import read_recording, recording_metadata
from protocol import messages as m
from protocol.codec import decode
from protocol.errors import ProtocolError

SMOOTH_S = 0.2


@dataclass
class FormationSegment:
    version: int
    name: str
    start_s: float
    end_s: float
    final_error: float | None = None
    """formation.metrics.final_error: the mean over the segment's last second."""
    time_to_5deg_s: float | None = None
    """formation.metrics.time_to_threshold, in s after the switch: from when on the error
    stays at or below 5 deg; None if it ends above."""

    @property
    def final_error_deg(self) -> float | None:
        return None if self.final_error is None else float(error_to_angle_deg(self.final_error))


@dataclass
class FlightLog:
    t0_ns: int = 0
    duration_s: float = 0.0
    messages: int = 0
    undecodable: int = 0
    formations: list[tuple[float, m.FormationRef]] = field(default_factory=list)
    """(t, ref) at every new version."""
    mocap: list[tuple[float, m.MocapFrame]] = field(default_factory=list)
    motion: list[tuple[float, m.MotionRef]] = field(default_factory=list)
    commands: list[tuple[float, m.Command]] = field(default_factory=list)
    statuses: dict[int, list[tuple[float, m.AgentStatus]]] = field(
        default_factory=lambda: defaultdict(list))
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    # ---- derived series -------------------------------------------------------------
    @property
    def agent_ids(self) -> list[int]:
        ids: set[int] = set(self.statuses)
        for _, ref in self.formations[:1]:
            ids |= set(ref.ids)
        return sorted(ids)

    def formation_changes(self) -> list[float]:
        """Times of every switch after the first formation."""
        return [t for t, _ in self.formations[1:]]

    def formation_at(self, t: float) -> m.FormationRef | None:
        current = None
        for start, ref in self.formations:
            if start > t:
                break
            current = ref
        return current

    def error_series(self) -> tuple[np.ndarray, np.ndarray]:
        times, errors = [], []
        for t, frame in self.mocap:
            ref = self.formation_at(t) or (self.formations[0][1] if self.formations else None)
            if ref is None:
                continue
            error = frame_error_by_ids(frame.ids, frame.positions, frame.yaws, ref.ids,
                                       ref.edges, np.asarray(ref.desired_bearings))
            if error is not None:
                times.append(t)
                errors.append(error)
        return np.array(times), np.array(errors)

    def positions_by_agent(self) -> dict[int, np.ndarray]:
        paths: dict[int, list[np.ndarray]] = defaultdict(list)
        for _, frame in self.mocap:
            for agent_id, p in zip(frame.ids, np.asarray(frame.positions)):
                paths[agent_id].append(p)
        return {k: np.array(v) for k, v in paths.items()}

    def velocity_series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, desired (T,3), measured (T,3)) at the mocap frames with every agent."""
        ids = self.agent_ids
        frames = [(t, f) for t, f in self.mocap if set(ids) <= set(f.ids)]
        if len(frames) < 3:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        times = np.array([t for t, _ in frames])
        stamps = np.array([f.stamp_s for _, f in frames])
        centroid = np.array([np.asarray(f.positions)[[list(f.ids).index(i) for i in ids]]
                             .mean(axis=0) for _, f in frames])
        measured = np.gradient(centroid, stamps, axis=0)
        rate = (len(stamps) - 1) / max(stamps[-1] - stamps[0], 1e-9)
        width = max(int(round(SMOOTH_S * rate)), 1)
        if width > 1:
            kernel = np.ones(width) / width
            measured = np.column_stack([np.convolve(np.pad(measured[:, k], width // 2,
                                                           mode="edge"), kernel, "valid")
                                        [:len(times)] for k in range(3)])
        desired = np.zeros((len(times), 3))
        motion_t = np.array([t for t, _ in self.motion])
        if len(motion_t):
            k = np.searchsorted(motion_t, times, side="right") - 1
            for row, idx in enumerate(k):
                if idx >= 0:
                    desired[row] = self.motion[idx][1].velocity_world
        return times, desired, measured

    def segments(self) -> list[FormationSegment]:
        times, errors = self.error_series()
        out = []
        for k, (start, ref) in enumerate(self.formations):
            end = self.formations[k + 1][0] if k + 1 < len(self.formations) else self.duration_s
            seg = FormationSegment(ref.version, ref.name, start, end)
            inside = (times >= max(start, 0.0)) & (times < end)
            if inside.any():
                t, e = times[inside], errors[inside]
                seg.final_error = final_error(t, e)
                settled = time_to_threshold(t, e)
                seg.time_to_5deg_s = None if settled is None else settled - max(start, 0.0)
            out.append(seg)
        return out

    def solve_ms(self, agent_id: int) -> np.ndarray:
        return np.array([s.solve_ms for _, s in self.statuses.get(agent_id, [])
                         if s.mode == "flying" and s.solve_ms > 0])

    def last_status(self, agent_id: int) -> m.AgentStatus | None:
        series = self.statuses.get(agent_id)
        return series[-1][1] if series else None


def load_flight(path: str | Path) -> FlightLog:
    """Decode a recording (raises OSError / ValueError for a missing or non-MCAP file)."""
    raw: list[tuple[int, m.Message]] = []
    log = FlightLog(metadata=recording_metadata(path))
    first_ns = None
    for key, stamp_ns, payload in read_recording(path):
        log.messages += 1
        first_ns = stamp_ns if first_ns is None else first_ns
        if key.endswith("/alive"):
            continue
        try:
            raw.append((stamp_ns, decode(payload)))
        except ProtocolError:
            log.undecodable += 1
    starts = [ns for ns, msg in raw if isinstance(msg, m.Command) and msg.command == "start"
              and msg.sender == "gs"]
    log.t0_ns = starts[0] if starts else (first_ns or 0)
    last_version = None
    for ns, msg in raw:
        t = (ns - log.t0_ns) * 1e-9
        log.duration_s = max(log.duration_s, t)
        if isinstance(msg, m.MocapFrame):
            log.mocap.append((t, msg))
        elif isinstance(msg, m.FormationRef) and msg.version != last_version:
            last_version = msg.version
            log.formations.append((t, msg))
        elif isinstance(msg, m.MotionRef):
            log.motion.append((t, msg))
        elif isinstance(msg, m.Command):
            log.commands.append((t, msg))
        elif isinstance(msg, m.AgentStatus):
            log.statuses[msg.agent_id].append((t, msg))
    return log
