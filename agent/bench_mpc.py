"""`formation bench mpc`: the shipped RTI NMPC against ipopt to convergence, same process.

Instances: a fixed seeded set of closed loops. Each scenario draws a tilted (up to 30 deg),
moving agent, 1-4 neighbours 1-3 m away moving at v_F, and desired bearings from a displaced
and turned pose; the loop then runs the shipped NMPC at 50 Hz on the model itself (RK4), so
every measured step is warm-started as in flight. At every step after the first (cold) one,
ipopt solves the same problem to convergence from the same initial guess. Suboptimality is
(J(rti) - J*) / J*, J(rti) the cost of the trajectory the RTI inputs produce from x(0).
With collision avoidance on (`--collision-avoidance on`) every scenario is a crossing: the
goal pose lies beyond the first neighbour, 0.8-2 m away, so the unconstrained path runs
through it and the separation constraint is active on many steps; ipopt then solves the
same exact-penalty problem (explicit slacks, agent.nmpc.IpoptReference).
The native step's own clock splits its time into parts (agent.nmpc_native.PROFILE_PARTS);
the start-up time is a fresh interpreter's, from its spawn to the first command, with the
compiled library taken from the disk cache.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

import agent.collision_flags as soft
from agent.core import AgentCoreConfig
from agent.modes import SolverStatus
from agent.nmpc import BearingNmpc, IpoptReference, NmpcConfig, NmpcInputs
from agent.nmpc_model import merge_variables, rk4_step_function, split_variables
from formation.bearings import bearing_yaw
from formation.quaternion import quat_from_euler, rot_z, yaw_from_quaternion
from formation.vehicle import VehicleParams

MAX_TILT_RAD = math.radians(30.0)


@dataclass(frozen=True)
class BenchReport:
    mpc_step_ms_p50: float
    mpc_step_ms_p95: float
    mpc_step_ms_p99: float
    ipopt_ms_p50: float
    ipopt_ms_p95: float
    speedup: float
    suboptimality_p50: float
    suboptimality_p95: float
    build_s: float
    build_cached: bool
    compiled: bool
    samples: int
    scenarios: int
    steps_per_scenario: int
    mpc_not_ok: int
    ipopt_failures: int
    seed: int
    solver: str
    """riccati or hpipm (the native step), or casadi (the step through CasADi's conic)."""
    sqp_iterations: int
    startup_s: float
    """Fresh process: spawn, imports, BearingNmpc from the disk cache, first solve."""
    step_parts_ms: dict[str, float]
    """Mean per warm-started step of each part of the native step ({} for casadi)."""
    qp_iterations_mean: float
    """Per warm-started step, both QPs (native step only; NaN otherwise)."""
    collision_avoidance: bool = False
    min_distance_m: float = 0.0
    active_steps: int = 0
    """Timed steps whose RTI plan has the separation constraint active or violated (its
    margin below 1 mm at some node)."""
    min_margin_m: float = math.inf
    """Smallest separation margin (distance - d_min) of any timed RTI plan."""
    fov_deg: float | None = None
    """The field-of-view constraint's cone (None: off)."""
    unconstrained_step_ms_p50: float = math.nan
    """With collision avoidance: the same closed loops (crossing draws) flown by the NMPC
    without the constraint, timed in the same process (its loops differ where the
    constrained plans steer elsewhere)."""


@dataclass
class Scenario:
    state: np.ndarray
    """[q, v, p] in the world."""
    neighbours_world: np.ndarray
    desired_bearings_yaw: np.ndarray
    formation_velocity_world: np.ndarray
    yaw_rate_desired_rad_s: float


def draw_scenario(rng: np.random.Generator, crossing: bool = False) -> Scenario:
    """A random instance; `crossing`: the goal lies beyond the first neighbour (0.8-2 m)."""
    tilt, tilt_heading = rng.uniform(0, MAX_TILT_RAD), rng.uniform(-np.pi, np.pi)
    yaw = rng.uniform(-np.pi, np.pi)
    q = quat_from_euler(tilt * math.cos(tilt_heading), tilt * math.sin(tilt_heading), yaw)
    velocity = rng.uniform(-1.0, 1.0, 3) * [1.0, 1.0, 0.5]
    count = int(rng.integers(1, 5))
    directions = rng.normal(size=(count, 3)) * [1.0, 1.0, 0.4]
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    neighbours = directions * rng.uniform(1.0, 3.0, (count, 1))
    goal_position = rng.uniform(-0.8, 0.8, 3) * [1.0, 1.0, 0.5]
    if crossing:
        neighbours[0] = directions[0] * rng.uniform(0.8, 2.0)
        goal_position = neighbours[0] * rng.uniform(1.4, 1.9) + rng.normal(0.0, 0.1, 3)
    goal_yaw = yaw + rng.uniform(-0.5, 0.5)
    desired = np.array([bearing_yaw(goal_position, goal_yaw, n) for n in neighbours])
    formation_velocity = rng.uniform(-0.5, 0.5, 3) * [1.0, 1.0, 0.3]
    return Scenario(np.concatenate([q, velocity, np.zeros(3)]), neighbours, desired,
                    formation_velocity, float(rng.uniform(-0.3, 0.3)))


def scenario_inputs(scenario: Scenario, slots: int, d_hat_m: float) -> NmpcInputs:
    q, velocity, position = scenario.state[:4], scenario.state[4:7], scenario.state[7:10]
    psi = float(yaw_from_quaternion(q))
    count = len(scenario.neighbours_world)
    bearings, desired, weights = np.zeros((slots, 3)), np.zeros((slots, 3)), np.zeros(slots)
    bearings[:count] = [bearing_yaw(position, psi, n) for n in scenario.neighbours_world]
    desired[:count] = scenario.desired_bearings_yaw
    weights[:count] = 1.0
    v_f_yaw = rot_z(psi).T @ scenario.formation_velocity_world
    return NmpcInputs(q, velocity, bearings, desired, weights, np.full(slots, d_hat_m),
                      velocity_desired_yaw=v_f_yaw,
                      yaw_rate_desired_rad_s=scenario.yaw_rate_desired_rad_s,
                      formation_velocity_yaw=v_f_yaw)


@dataclass(frozen=True)
class RecordedStep:
    parameters: np.ndarray
    initial_guess: np.ndarray
    rti_inputs: np.ndarray
    rti_ms: float
    margin_m: float = math.inf
    """The RTI plan's separation margin (inf with collision avoidance off)."""


def record_closed_loops(nmpc: BearingNmpc, scenarios: int, steps: int, seed: int,
                        parts: dict[str, list[float]] | None = None,
                        crossing: bool | None = None) -> tuple[list[RecordedStep], int]:
    """Run the shipped NMPC in seeded closed loops; record every warm-started ok step (and,
    for the native step, each part's time of those steps into `parts`)."""
    config = nmpc.config
    simulate = rk4_step_function(nmpc.params.mass_kg, substeps=2)
    rng = np.random.default_rng(seed)
    records, not_ok = [], 0
    crossing = config.collision_avoidance if crossing is None else crossing
    for _ in range(scenarios):
        scenario = draw_scenario(rng, crossing=crossing)
        nmpc.reset()
        for step in range(steps):
            inputs = scenario_inputs(scenario, config.slots, AgentCoreConfig().d_hat_m)
            parameters, psi0 = nmpc.parameters_for(inputs)
            guess = nmpc.initial_guess(parameters, psi0)
            if nmpc.native is not None:
                nmpc.native.profile(reset=True)
            start = time.perf_counter()
            result = nmpc.solve(inputs)
            elapsed_ms = (time.perf_counter() - start) * 1e3
            plan = nmpc.plan  # step 0 is a cold start: not recorded
            if step > 0 and result.status is SolverStatus.OK and plan is not None:
                margin = (nmpc.separation_margin(merge_variables(plan.states, plan.inputs),
                                                 parameters)
                          if config.collision_avoidance else math.inf)
                records.append(RecordedStep(parameters, guess, plan.inputs.copy(), elapsed_ms,
                                            margin))
                if nmpc.native is not None and parts is not None:
                    profile = nmpc.native.profile()
                    profile["python"] = elapsed_ms - profile["total"]
                    for name, value in profile.items():
                        parts.setdefault(name, []).append(value)
            not_ok += step > 0 and result.status.is_fallback
            u = np.concatenate([[result.command.thrust_n], result.command.rates_body_rad_s])
            scenario.state = np.asarray(
                simulate(scenario.state, u, config.control_period_s)).ravel()
            scenario.neighbours_world = (scenario.neighbours_world
                                         + scenario.formation_velocity_world
                                         * config.control_period_s)
    return records, not_ok


def solver_name(nmpc: BearingNmpc) -> str:
    return nmpc.config.qp_solver if nmpc.native is not None else "casadi"


def startup_child(options_json: str) -> None:
    """Run in a fresh interpreter by measure_startup: build from the cache, solve once."""
    import numpy as np  # noqa: F401  (timed like the agent's own imports)

    from agent.nmpc import BearingNmpc, NmpcConfig, NmpcInputs
    nmpc = BearingNmpc(NmpcConfig(**json.loads(options_json)))
    k = nmpc.config.slots
    ahead = np.tile([1.0, 0.0, 0.0], (k, 1))
    result = nmpc.solve(NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), ahead, ahead,
                                   np.ones(k), np.full(k, 2.0)))
    print(f"first-command {result.status.value} {solver_name(nmpc)}", flush=True)


def measure_startup(config: NmpcConfig) -> float:
    """Seconds from spawning a fresh interpreter to its first command (cached library)."""
    options = {"sqp_iterations": config.sqp_iterations, "native": config.native,
               "qp_solver": config.qp_solver}
    env = dict(os.environ)
    if config.cache_dir is not None:
        env["FORMATION_CACHE_DIR"] = str(config.cache_dir)
    code = f"from agent.bench_mpc import startup_child; startup_child({json.dumps(options)!r})"
    start = time.perf_counter()
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                          env=env) as child:
        line = child.stdout.readline() if child.stdout is not None else ""
        elapsed = time.perf_counter() - start
        child.wait()
    if not line.startswith("first-command"):
        raise RuntimeError(f"start-up child failed (exit {child.returncode})")
    return elapsed


def run_benchmark(scenarios: int = 12, steps: int = 25, seed: int = 0,
                  config: NmpcConfig | None = None,
                  params: VehicleParams | None = None) -> BenchReport:
    """Phase 1: the RTI closed loops (timed alone). Phase 2: ipopt on every recorded step.
    Phase 3: the start-up of a fresh process from the disk cache."""
    nmpc = BearingNmpc(config or NmpcConfig(), params or VehicleParams())
    parts: dict[str, list[float]] = {}
    records, not_ok = record_closed_loops(nmpc, scenarios, steps, seed, parts)
    unconstrained_p50 = math.nan
    if nmpc.config.soft_constraints:
        free = BearingNmpc(replace(nmpc.config, collision_avoidance=False,
                                   fov_constraint=False, tilt_limit_deg=None), nmpc.params)
        free_records, _ = record_closed_loops(free, scenarios, steps, seed,
                                              crossing=nmpc.config.collision_avoidance)
        unconstrained_p50 = float(np.median([r.rti_ms for r in free_records]))
    reference = IpoptReference(nmpc)
    mpc_ms, ipopt_ms, suboptimality, ipopt_failures = [], [], [], 0
    margins = []
    for record in records:
        optimum = reference.solve(record.parameters, record.initial_guess)
        if not optimum.success:
            ipopt_failures += 1
            continue
        mpc_ms.append(record.rti_ms)
        ipopt_ms.append(optimum.solve_ms)
        margins.append(record.margin_m)
        rti_cost = nmpc.rollout_cost(record.rti_inputs, record.parameters)
        optimum_inputs = split_variables(optimum.w, nmpc.structure.horizon_steps)[1]
        optimum_cost = nmpc.rollout_cost(optimum_inputs, record.parameters)
        suboptimality.append(max(rti_cost - optimum_cost, 0.0) / max(optimum_cost, 1e-12))
    mpc_p50, ipopt_p50 = float(np.median(mpc_ms)), float(np.median(ipopt_ms))
    iterations = parts.pop("qp_iterations", [math.nan])
    parts.pop("calls", None)
    return BenchReport(
        mpc_step_ms_p50=mpc_p50, mpc_step_ms_p95=float(np.percentile(mpc_ms, 95)),
        mpc_step_ms_p99=float(np.percentile(mpc_ms, 99)),
        ipopt_ms_p50=ipopt_p50, ipopt_ms_p95=float(np.percentile(ipopt_ms, 95)),
        speedup=ipopt_p50 / mpc_p50,
        suboptimality_p50=float(np.median(suboptimality)),
        suboptimality_p95=float(np.percentile(suboptimality, 95)),
        build_s=nmpc.build.build_s, build_cached=nmpc.build.cache_hit,
        compiled=nmpc.build.compiled, samples=len(mpc_ms), scenarios=scenarios,
        steps_per_scenario=steps, mpc_not_ok=not_ok, ipopt_failures=ipopt_failures, seed=seed,
        solver=solver_name(nmpc), sqp_iterations=nmpc.config.sqp_iterations,
        startup_s=measure_startup(nmpc.config),
        step_parts_ms={name: float(np.mean(values)) for name, values in parts.items()},
        qp_iterations_mean=float(np.mean(iterations)),
        collision_avoidance=nmpc.config.collision_avoidance,
        min_distance_m=nmpc.config.min_distance_m if nmpc.config.collision_avoidance else 0.0,
        active_steps=sum(m < 1e-3 for m in margins),
        min_margin_m=float(min(margins, default=math.inf)),
        fov_deg=nmpc.config.fov_deg if nmpc.config.fov_constraint else None,
        unconstrained_step_ms_p50=unconstrained_p50)


PART_LABELS = {
    "pack": "parameter packing and input checks (C)",
    "guess": "warm-start shift / cold roll-out (C)",
    "qp_data": "QP data, CasADi-generated C (both iterations)",
    "qp_set": "scatter into stage matrices (C)",
    "qp_solve": "QP solves (both iterations)",
    "finish": "objective, plan, result (C)",
    "total": "the native call",
    "python": "Python around it (reading NmpcInputs, the result)",
}


def print_report(report: BenchReport, config: NmpcConfig, console: Console) -> None:
    table = Table(title=(f"bearing NMPC step: shipped RTI ({config.sqp_iterations} GN-SQP "
                         f"iterations, {report.solver}) vs ipopt to convergence"))
    table.add_column("solver")
    table.add_column("p50 ms", justify="right")
    table.add_column("p95 ms", justify="right")
    table.add_column("p99 ms", justify="right")
    table.add_row("shipped RTI", f"{report.mpc_step_ms_p50:.3f}", f"{report.mpc_step_ms_p95:.3f}",
                  f"{report.mpc_step_ms_p99:.3f}")
    table.add_row("ipopt", f"{report.ipopt_ms_p50:.3f}", f"{report.ipopt_ms_p95:.3f}", "")
    console.print(table)
    if report.step_parts_ms:
        parts = Table(title="where a warm-started step goes (mean per step)")
        parts.add_column("part")
        parts.add_column("ms", justify="right")
        for name, value in report.step_parts_ms.items():
            parts.add_row(PART_LABELS.get(name, name), f"{value:.4f}")
        console.print(parts)
        console.print(f"QP iterations per step (both QPs) {report.qp_iterations_mean:.2f}")
    console.print(
        f"{report.samples} warm-started steps ({report.scenarios} closed loops x "
        f"{report.steps_per_scenario - 1}, seed {report.seed}); speedup "
        f"[bold]{report.speedup:.1f}x[/] (ipopt p50 / RTI p50); relative suboptimality p50 "
        f"{report.suboptimality_p50:.2e}, p95 {report.suboptimality_p95:.2e}; "
        f"RTI steps not ok {report.mpc_not_ok}, ipopt failures {report.ipopt_failures}")
    if config.fov_constraint:
        console.print(f"field-of-view constraint on ({config.fov_deg:.0f} deg cone); "
                      f"ipopt solves that problem too")
    if config.tilt_limit_deg is not None:
        console.print(f"tilt bound on ({config.tilt_limit_deg:.0f} deg); ipopt solves that "
                      f"problem too; the same loops without the soft constraints: step p50 "
                      f"{report.unconstrained_step_ms_p50:.3f} ms")
    if report.collision_avoidance:
        console.print(f"collision avoidance on (d_min {report.min_distance_m:.2f} m, crossing "
                      f"scenarios): constraint active or violated on {report.active_steps} of "
                      f"{report.samples} timed steps; smallest RTI plan margin "
                      f"{report.min_margin_m:+.3f} m; ipopt solves the same L1-penalty problem; "
                      f"the same loops without the constraint: step p50 "
                      f"{report.unconstrained_step_ms_p50:.3f} ms (constrained / unconstrained "
                      f"{report.mpc_step_ms_p50 / report.unconstrained_step_ms_p50:.2f}x)")
    console.print(f"build {report.build_s:.2f} s ("
                  + ("cached library" if report.build_cached else
                     "compiled" if report.compiled else "uncompiled fallback") + "); "
                  f"start-up of a fresh process to its first command {report.startup_s:.2f} s")


def _tilt_limit(solver: str, flag: str | None) -> float | None:
    """The tilt bound benched: the flag's, else the default on the Riccati solver (the only
    one that takes it) and none on the others."""
    return soft.parse_tilt_limit(flag) if solver == "riccati" or flag is not None else None


def bench_mpc(
    json_file: Path | None = typer.Option(None, "--json", help="Also write the report here."),
    scenarios: int = typer.Option(12, help="Closed loops (seeded random instances)."),
    steps: int = typer.Option(25, help="50 Hz steps per closed loop (the first is cold)."),
    seed: int = typer.Option(0, help="Seed of the instance set."),
    iterations: int = typer.Option(2, help="Gauss-Newton SQP iterations per RTI step."),
    solver: str = typer.Option(
        "riccati", help="riccati or hpipm: the native step with that QP solver; casadi: the "
        "step through CasADi's hpipm conic (the pre-native baseline)."),
    fresh_build: bool = typer.Option(False, help="Compile into an empty cache (time a build)."),
    collision_avoidance: str = typer.Option("off", help=(
        "on: the constrained problem on crossing scenarios (riccati only); "
        + soft.COLLISION_AVOIDANCE_HELP)),
    min_distance: float = typer.Option(soft.DEFAULT_MIN_DISTANCE_M,
                                       help=soft.MIN_DISTANCE_HELP),
    fov_deg: float | None = typer.Option(None, help=(
        "With it, the field-of-view constraint on for a camera of this cone (riccati only; "
        "ipopt then solves that problem too).")),
    tilt_limit_deg: str | None = typer.Option(None, help=(
        "The tilt bound (riccati only, the others bench the paper's problem unless it is "
        "given; ipopt solves that problem too). "
        + soft.TILT_LIMIT_HELP)),
) -> None:
    """Time the shipped NMPC step against ipopt and measure its suboptimality."""
    if solver not in ("riccati", "hpipm", "casadi"):
        raise typer.BadParameter(f"--solver {solver!r}: riccati, hpipm or casadi")
    try:
        flags = soft.SoftConstraintFlags.parse(collision_avoidance, min_distance,
                                               "off" if fov_deg is None else "on", fov_deg,
                                               _tilt_limit(solver, tilt_limit_deg))
        config = NmpcConfig(sqp_iterations=iterations, native=solver != "casadi",
                            qp_solver="riccati" if solver == "casadi" else solver,
                            **flags.nmpc_changes())
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    with tempfile.TemporaryDirectory() as tmp:
        if fresh_build:
            config = replace(config, cache_dir=Path(tmp))
        report = run_benchmark(scenarios, steps, seed, config)
    print_report(report, config, Console())
    if json_file is not None:
        json_file.write_text(json.dumps(asdict(report), indent=2) + "\n")
