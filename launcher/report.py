"""The swarm report: what an observer session saw, plus the simulator's command statistics."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from formation.metrics import (
    error_to_angle_deg,
    final_error,
    frame_error_by_ids,
    time_to_threshold,
)
from formation.spec import FormationSpec
from protocol import keys
from protocol import messages as m
from simulator.stats import SimStats, approach_from_json
from transport.bus import Bus

if TYPE_CHECKING:
    from launcher.swarm import SwarmPlan


@dataclass(frozen=True)
class FormationTarget:
    """A formation as the error needs it: ids, edges as (i, j) ids, desired bearings."""

    ids: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    desired: np.ndarray
    name: str

    @classmethod
    def of(cls, msg: m.FormationRef) -> FormationTarget:
        return cls(tuple(msg.ids), tuple(msg.edges), np.asarray(msg.desired_bearings, float),
                   msg.name)


class SwarmObserver:
    """Joins the swarm like any other process and records membership, statuses and error."""

    def __init__(self, bus: Bus, spec: FormationSpec) -> None:
        self.bus = bus
        self.spec = spec
        self.target = FormationTarget(tuple(spec.ids), tuple(spec.edge_ids()),
                                      spec.desired_bearings(), spec.name)
        """What the error is measured against: the spec until the ground station sends a
        formation, then the one it flies now (a sequence switches formations)."""
        self._formation_version: int | None = None
        self.alive: set[int] = set()
        self.leaves: dict[int, float] = {}
        self.statuses: dict[int, m.AgentStatus] = {}
        self.solve_ms: dict[int, list[float]] = defaultdict(list)
        self.modes: dict[int, str] = {}
        self.errors: list[tuple[float, float]] = []
        self.gs_commands: list[tuple[float, str, str]] = []
        """(wall time received, command, target) of every new ground-station command."""
        self._last_gs_command: dict[str, str] = {}
        """Target -> the last command to it (a repeat of it is not new)."""
        self.start_s: float | None = None
        self.end_s: float | None = None
        """When the flight ended (the launcher began stopping the swarm)."""
        self._lock = threading.Lock()
        swarm = bus.swarm
        bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE), self._join, self._leave)
        bus.subscribe(keys.expr(swarm, keys.Kind.AGENT_STATUS), m.AgentStatus, self._status)
        bus.subscribe(keys.sim_mocap(swarm), m.MocapFrame, self._mocap)
        bus.subscribe(keys.gs_formation(swarm), m.FormationRef, self._formation)
        bus.subscribe(keys.gs_command(swarm), m.Command, self._gs_command)

    def _formation(self, msg: m.FormationRef, _key: str) -> None:
        """The ground station republishes its formation at 1 Hz; rebuild on a new revision."""
        if msg.version == self._formation_version:
            return
        target = FormationTarget.of(msg)
        with self._lock:
            self.target, self._formation_version = target, msg.version

    def _gs_command(self, msg: m.Command, _key: str) -> None:
        """A ground-station command, unless it repeats the last one to the same target (the
        ground station repeats its latest mode command at 1 Hz for late joiners)."""
        entry = (msg.command, str(msg.target))
        with self._lock:
            if self._last_gs_command.get(entry[1]) != entry[0]:
                self._last_gs_command[entry[1]] = entry[0]
                self.gs_commands.append((time.time(), *entry))

    def flight_commands(self) -> list[tuple[float, str, str]]:
        """(t since start, command, target) of the ground station's commands from the start
        to the end of the flight, its own `start`s left out: a hold or a landing in flight."""
        with self._lock:
            if self.start_s is None:
                return []
            end = self.end_s or float("inf")
            return [(round(t - self.start_s, 3), command, target)
                    for t, command, target in self.gs_commands
                    if self.start_s <= t <= end and command != "start"]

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
        target = self.target
        error = frame_error_by_ids(msg.ids, msg.positions, msg.yaws, target.ids, target.edges,
                                   target.desired)
        if error is None:
            return
        with self._lock:
            self.errors.append((msg.stamp_s, error))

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


@dataclass(frozen=True)
class AgentReport:
    solve_ms_p50: float = 0.0
    solve_ms_p95: float = 0.0
    deadline_misses: int = -1
    """-1: no status was seen."""
    rejected_messages: int = -1
    mode: str = "unknown"


@dataclass(frozen=True)
class SwarmReport:
    """`formation swarm --report FILE.json` (keys in docs/runtime.md)."""

    agents: int
    formation: str
    controller: str
    vehicle: str
    duration_s: float
    final_error: float | None
    """formation.metrics.final_error of error_series: the mean over the last second."""
    final_error_deg: float | None
    time_to_5deg: float | None
    """formation.metrics.time_to_threshold: from when on the error stays at or below 5 deg."""
    per_agent: dict[str, AgentReport]
    latency_ms_p50: float | None = None
    latency_ms_p99: float | None = None
    mavsdk_latency_ms_p50: float | None = None
    mavsdk_latency_ms_p99: float | None = None
    commands_received: int | None = None
    failsafes: int | None = None
    crashed: tuple[int, ...] | None = None
    collisions: tuple[tuple[float, int, int], ...] | None = None
    """(simulated time s, id, id) of every vehicle-vehicle contact the simulator counted."""
    closest_approach: tuple[float, int, int, float] | None = None
    """(simulated time s, id, id, distance m): the closest two vehicles came."""
    sim_overruns: int | None = None
    """The simulator's real-time loop: ticks that ended late, and simulated time dropped."""
    sim_slipped_s: float | None = None
    error_series: tuple[tuple[float, float], ...] = ()
    """(t since every agent flew, error) at 10 Hz, from the mocap truth."""
    gs_commands: tuple[tuple[float, str, str], ...] = ()
    """(t since every agent flew, command, target) of every command the ground station sent
    in flight but `start`: an arena hold shows here, with its time."""
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    logs: str = ""

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["crashed"] = None if self.crashed is None else list(self.crashed)
        out["collisions"] = None if self.collisions is None else [list(c)
                                                                   for c in self.collisions]
        out["error_series"] = [list(sample) for sample in self.error_series]
        out["gs_commands"] = [list(command) for command in self.gs_commands]
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_json(cls, text: str) -> SwarmReport:
        raw = json.loads(text)
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in raw.items() if k in known}
        values["per_agent"] = {k: AgentReport(**v) for k, v in raw.get("per_agent", {}).items()}
        values["error_series"] = tuple((float(t), float(e))
                                       for t, e in raw.get("error_series", []))
        values["gs_commands"] = tuple((float(t), str(c), str(target))
                                      for t, c, target in raw.get("gs_commands", []))
        if values.get("crashed") is not None:
            values["crashed"] = tuple(values["crashed"])
        if values.get("collisions") is not None:
            values["collisions"] = tuple((float(t), int(a), int(b))
                                         for t, a, b in values["collisions"])
        values["closest_approach"] = approach_from_json(values.get("closest_approach"))
        return cls(**values)


def agent_report(observer: SwarmObserver | None, agent_id: int) -> AgentReport:
    solve = observer.solve_ms.get(agent_id, []) if observer else []
    status = observer.statuses.get(agent_id) if observer else None
    return AgentReport(
        solve_ms_p50=float(np.percentile(solve, 50)) if solve else 0.0,
        solve_ms_p95=float(np.percentile(solve, 95)) if solve else 0.0,
        deadline_misses=int(status.deadline_misses) if status else -1,
        rejected_messages=int(status.rejected_messages) if status else -1,
        mode=status.mode if status else "unknown")


def build_report(observer: SwarmObserver | None, plan: SwarmPlan, sim: SimStats | None,
                 exit_codes: dict[str, int | None] | None = None, logs: str = "",
                 ) -> SwarmReport:
    """The report of a flight; sim is None when the simulator wrote no stats."""
    series = observer.error_series() if observer else []
    times = np.array([t for t, _ in series])
    errors = np.array([e for _, e in series])
    final = final_error(times, errors)
    return SwarmReport(
        agents=plan.spec.n, formation=plan.spec.name, controller=plan.controller,
        vehicle=plan.vehicle, duration_s=plan.duration_s, final_error=final,
        final_error_deg=None if final is None else float(error_to_angle_deg(final)),
        time_to_5deg=time_to_threshold(times, errors) if len(errors) else None,
        per_agent={str(i): agent_report(observer, i) for i in plan.spec.ids},
        latency_ms_p50=sim.latency_ms_p50 if sim else None,
        latency_ms_p99=sim.latency_ms_p99 if sim else None,
        mavsdk_latency_ms_p50=sim.mavsdk_latency_ms_p50 if sim else None,
        mavsdk_latency_ms_p99=sim.mavsdk_latency_ms_p99 if sim else None,
        commands_received=sim.commands_received if sim else None,
        failsafes=sim.failsafes if sim else None, crashed=sim.crashed if sim else None,
        collisions=sim.collisions if sim else None,
        closest_approach=sim.closest_approach if sim else None,
        sim_overruns=sim.overruns if sim else None, sim_slipped_s=sim.slipped_s if sim else None,
        error_series=tuple((t, e) for t, e in series),
        gs_commands=tuple(observer.flight_commands()) if observer else (),
        exit_codes=dict(exit_codes or {}), logs=logs)
