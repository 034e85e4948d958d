"""The swarm report: what an observer session saw, plus the simulator's command statistics."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from typing import TYPE_CHECKING

import numpy as np

from formation.bearings import edge_bearings
from formation.metrics import error_to_angle_deg, normalized_bearing_error, time_to_threshold
from formation.spec import FormationSpec
from protocol import keys
from protocol import messages as m
from transport.bus import Bus

if TYPE_CHECKING:
    from launcher.swarm import SwarmPlan

FIVE_DEG = 2.0 * np.sin(np.radians(5.0) / 2.0)


class SwarmObserver:
    """Joins the swarm like any other process and records membership, statuses and error."""

    def __init__(self, bus: Bus, spec: FormationSpec) -> None:
        self.bus = bus
        self.spec = spec
        self.desired = spec.desired_bearings()
        self.alive: set[int] = set()
        self.leaves: dict[int, float] = {}
        self.statuses: dict[int, m.AgentStatus] = {}
        self.solve_ms: dict[int, list[float]] = defaultdict(list)
        self.modes: dict[int, str] = {}
        self.errors: list[tuple[float, float]] = []
        self.start_s: float | None = None
        self.end_s: float | None = None
        """When the flight ended (the launcher began stopping the swarm)."""
        self._lock = threading.Lock()
        swarm = bus.swarm
        bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE), self._join, self._leave)
        bus.subscribe(keys.expr(swarm, keys.Kind.AGENT_STATUS), m.AgentStatus, self._status)
        bus.subscribe(keys.sim_mocap(swarm), m.MocapFrame, self._mocap)

    def _join(self, key: str) -> None:
        self.alive.add(keys.agent_id_in_key(key, self.bus.swarm))

    def _leave(self, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        self.alive.discard(agent_id)
        self.leaves[agent_id] = time.time()

    def _status(self, msg: m.AgentStatus, _key: str) -> None:
        with self._lock:
            self.statuses[msg.agent_id] = msg
            self.modes[msg.agent_id] = msg.mode
            if msg.solve_ms > 0 and self.start_s is not None:
                self.solve_ms[msg.agent_id].append(msg.solve_ms)

    def _mocap(self, msg: m.MocapFrame, _key: str) -> None:
        ids = list(msg.ids)
        if not set(self.spec.ids) <= set(ids):
            return
        index = [ids.index(i) for i in self.spec.ids]
        bearings = edge_bearings(np.asarray(msg.positions)[index], np.asarray(msg.yaws)[index],
                                 self.spec.edges)
        with self._lock:
            self.errors.append((msg.stamp_s, normalized_bearing_error(bearings, self.desired)))

    def wait_for_start(self, stop: threading.Event, timeout_s: float, expected: int) -> None:
        """Until every agent is alive and flying (or the timeout); t = 0 of the report."""
        deadline = time.monotonic() + timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            flying = sum(mode == "flying" for mode in self.modes.values())
            if len(self.alive) >= expected and flying >= expected:
                break
            stop.wait(0.05)
        self.start_s = time.time()

    def latest_error(self) -> float | None:
        with self._lock:
            return self.errors[-1][1] if self.errors else None

    def error_series(self, rate_hz: float = 10.0) -> list[list[float]]:
        """(t since start, error) resampled at rate_hz from the mocap stream."""
        with self._lock:
            end = self.end_s or float("inf")
            samples = [(t - self.start_s, e) for t, e in self.errors
                       if self.start_s is not None and self.start_s <= t <= end]
        series, next_t = [], 0.0
        for t, e in samples:
            if t >= next_t:
                series.append([round(t, 3), float(e)])
                next_t += 1.0 / rate_hz
        return series


def build_report(observer: SwarmObserver | None, plan: SwarmPlan, sim_stats: dict) -> dict:
    series = observer.error_series() if observer else []
    times = np.array([t for t, _ in series])
    errors = np.array([e for _, e in series])
    final = float(np.mean(errors[-5:])) if len(errors) else float("nan")
    per_agent = {}
    for agent_id in plan.spec.ids:
        solve = observer.solve_ms.get(agent_id, []) if observer else []
        status = observer.statuses.get(agent_id) if observer else None
        per_agent[str(agent_id)] = {
            "solve_ms_p50": float(np.percentile(solve, 50)) if solve else 0.0,
            "solve_ms_p95": float(np.percentile(solve, 95)) if solve else 0.0,
            "deadline_misses": int(status.deadline_misses) if status else -1,
            "rejected_messages": int(status.rejected_messages) if status else -1,
            "mode": status.mode if status else "unknown",
        }
    return {
        "agents": plan.spec.n,
        "formation": plan.spec.name,
        "controller": plan.controller,
        "vehicle": plan.vehicle,
        "duration_s": plan.duration_s,
        "final_error": final,
        "final_error_deg": float(error_to_angle_deg(final)) if np.isfinite(final) else None,
        "time_to_5deg": time_to_threshold(times, errors, FIVE_DEG) if len(errors) else None,
        "per_agent": per_agent,
        "latency_ms_p50": sim_stats.get("latency_ms_p50"),
        "latency_ms_p99": sim_stats.get("latency_ms_p99"),
        "mavsdk_latency_ms_p50": sim_stats.get("mavsdk_latency_ms_p50"),
        "mavsdk_latency_ms_p99": sim_stats.get("mavsdk_latency_ms_p99"),
        "commands_received": sim_stats.get("commands_received"),
        "failsafes": sim_stats.get("failsafes"),
        "crashed": sim_stats.get("crashed"),
        "error_series": series,
    }
