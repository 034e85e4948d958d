"""The paper's Monte Carlo comparison (Fig. 5): many lock-step flights, both controllers.

A run draws random initial poses and a random desired formation (simulator/starts.py) for a
seed and an agent count; every controller flies the same draw. A run has converged when the
average bearing error (the equivalent angle of the normalised error, Table I) is at most
45 deg at the end; otherwise it failed, with the reason: 'crash', 'non_finite',
'controller_error: ...' or 'local_minimum' (flew the whole time, did not converge).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from campaign.flight import FlightSetup, run_flight
from formation.metrics import angle_deg_to_error
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import random_desired, random_start

CONVERGED_ERROR = float(angle_deg_to_error(45.0))
FIG4_FORMATIONS = {3: "fig4-3", 4: "fig4-4", 5: "fig4-5"}
ERROR_TIMES_S = (1.0, 2.0, 3.0, 4.0, 5.0)


@dataclass(frozen=True)
class CampaignConfig:
    agents: tuple[int, ...] = (3, 4, 5)
    runs: int = 10
    """Seeds per agent count; every seed is flown by every controller."""
    controllers: tuple[str, ...] = ("mpc", "rigidity")
    duration_s: float = 5.0
    rate_hz: float = 30.0
    seed: int = 0
    inner_loop_hz: float = 200.0
    physics_dt_s: float = 1e-3
    noise: bool = True

    def tasks(self) -> list[RunTask]:
        return [RunTask(self.seed + k, n, controller)
                for n in self.agents for k in range(self.runs) for controller in self.controllers]


@dataclass(frozen=True)
class RunTask:
    seed: int
    agents: int
    controller: str


@dataclass
class RunRecord:
    seed: int
    agents: int
    controller: str
    converged: bool
    reason: str | None
    error_at: list[float]
    time_to_5deg: float | None
    series_t: list[float] = field(default_factory=list)
    series_e: list[float] = field(default_factory=list)


def campaign_draw(task: RunTask) -> tuple[FormationSpec, np.ndarray, np.ndarray]:
    """The random start and desired formation of a (seed, agents) pair, controller-independent."""
    graph = load_formation(resolve_formation(FIG4_FORMATIONS[task.agents]))
    rng = np.random.default_rng([task.seed, task.agents])
    start_positions, start_yaws = random_start(graph.n, rng)
    return random_desired(graph, rng), start_positions, start_yaws


_POOL = None


def _nmpc_pool(params: VehicleParams):
    """One NMPC pool per worker process, built on first use and reused by every run."""
    global _POOL
    if _POOL is None:
        from campaign.solvers import NmpcPool

        _POOL = NmpcPool(params)
    return _POOL


def run_one(task: RunTask, config: CampaignConfig) -> RunRecord:
    """Fly one task; never raises: failures are recorded with their reason."""
    params = VehicleParams()
    try:
        desired, start_positions, start_yaws = campaign_draw(task)
        setup = FlightSetup(controller=task.controller, duration_s=config.duration_s,
                            control_rate_hz=config.rate_hz, seed=task.seed,
                            noise=config.noise, physics_dt_s=config.physics_dt_s,
                            inner_loop_hz=config.inner_loop_hz, sample_rate_hz=10.0)
        factory = _nmpc_pool(params) if task.controller == "mpc" else None
        result = run_flight(desired, start_positions, start_yaws, setup, params, factory)
    except Exception as exc:  # noqa: BLE001 - the campaign goes on
        return RunRecord(task.seed, task.agents, task.controller, False,
                         f"controller_error: {type(exc).__name__}: {exc}", [], None)
    error_at = [result.error_at(t) if result.failure is None or t <= result.times_s[-1]
                else float("nan") for t in ERROR_TIMES_S]
    converged = result.failure is None and result.final_error <= CONVERGED_ERROR
    reason = result.failure or (None if converged else "local_minimum")
    return RunRecord(task.seed, task.agents, task.controller, converged, reason,
                     [float(e) for e in error_at], result.time_to_5deg,
                     [float(t) for t in result.times_s], [float(e) for e in result.errors])


def run_chunk(tasks: list[RunTask], config: CampaignConfig) -> list[RunRecord]:
    return [run_one(task, config) for task in tasks]


def summarise(records: list[RunRecord], config: CampaignConfig) -> dict:
    """summary[controller][agents as str | 'all'] = runs, failed, fail_rate, medians."""
    summary: dict = {}
    for controller in config.controllers:
        summary[controller] = {}
        groups = {str(n): [r for r in records if r.controller == controller and r.agents == n]
                  for n in config.agents}
        groups["all"] = [r for r in records if r.controller == controller]
        for key, group in groups.items():
            failed = sum(not r.converged for r in group)
            converged = [r for r in group if r.converged]
            medians = {f"median_error_{int(t)}s": (
                float(np.median([r.error_at[k] for r in converged])) if converged else None)
                for k, t in enumerate(ERROR_TIMES_S)}
            times = [r.time_to_5deg for r in group if r.time_to_5deg is not None]
            summary[controller][key] = {
                "runs": len(group), "failed": failed,
                "fail_rate": failed / len(group) if group else 0.0,
                **medians,
                "median_time_to_5deg": float(np.median(times)) if times else None,
            }
    return summary


def results_document(records: list[RunRecord], config: CampaignConfig, wall_s: float) -> dict:
    runs = []
    for r in records:
        entry = asdict(r)
        entry.pop("series_t")
        entry.pop("series_e")
        runs.append(entry)
    return {"config": {**asdict(config), "converged_error": CONVERGED_ERROR,
                       "wall_time_s": wall_s},
            "runs": runs, "summary": summarise(records, config)}
