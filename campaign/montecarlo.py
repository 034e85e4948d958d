"""The paper's Monte Carlo comparison (Fig. 5): many lock-step flights, both controllers.

A run draws random initial poses and a random desired formation (simulator/starts.py) for a
seed and an agent count; every controller flies the same draw. With `desired = "shipped"`
the desired formation is instead a shipped formation's own (deploy/formations/), flown from
the same random-start distribution: what users fly. A run has converged when the
average bearing error (the equivalent angle of the normalised error, Table I) is at most
45 deg at the end; otherwise it failed, with the reason: 'crash', 'non_finite',
'controller_error: ...' or 'local_minimum' (flew the whole time, did not converge).

Two campaign settings differ from `formation fly` (docs/results.md explains them):
- every draw is lifted by `lift_m` (20 m): bearings are translation invariant, so this only
  takes the ground out of the problem, as in the authors' model (its starts reach z = 0);
  `lowest_z_m` records, in the unlifted frame, how low each run went;
- the NMPC shifts its warm start by the campaign's control period and has no wall-clock time
  budget (lock-step: a loaded machine must not change a result).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from agent.collision_flags import (
    D_HAT_SOURCES_LOCKSTEP,
    DEFAULT_COLLISION_PENALTY,
    DEFAULT_FOV_DEG,
    DEFAULT_MIN_DISTANCE_M,
    FOV_SEARCHES,
)
from agent.core import AgentCoreConfig
from agent.modes import FovSearch
from agent.nmpc import NmpcConfig
from agent.rigidity_controller import YAW_ROTATIONS, RigidityConfig
from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.metrics import angle_deg_to_error
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.vehicle import DEFAULT_TILT_MAX_DEG, VehicleParams
from simulator.starts import (
    DRAWS,
    authors_desired,
    authors_start,
    initial_poses,
    random_desired,
    random_start,
)

NOISE_MODELS = ("gaussian", "authors-std", "uniform")
INNER_LOOPS = ("project", "authors-approx", "authors", "authors-784aa3c")
DIVERGED_TILT_DEG = 60.0
DIVERGED_SPEED_M_S = 8.0
PREPHASE_S = 1.0
"""The authors' draws' pre-phase (MultiQuadInit.m: T = [0, 1, ...], 'step')."""

CONVERGED_ERROR = float(angle_deg_to_error(45.0))
"""The paper's Monte Carlo criterion (docs/results.md): the error at the end of the run, not
the reports' 5 deg final error (formation/metrics.py), is at most 45 deg."""
DESIRED_KINDS = ("random", "shipped")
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
    physics_dt_s: float = 5e-3
    """The authors' model's 200 Hz physics step (the simulator is stable there)."""
    noise: bool = True
    lift_m: float = 20.0
    """Added to every drawn altitude (start and desired): keeps the ground out of reach."""
    desired: str = "random"
    """'random' (the paper's Fig. 5: random desired poses on the Fig. 4 graphs) or 'shipped'
    (each of `formations` with its own desired poses)."""
    formations: tuple[str, ...] = ()
    """Shipped formation names flown when desired is 'shipped'."""
    # Study factors (docs/results.md section 3); the defaults are the shipped set-up.
    rigidity_yaw_rotation: str = "correct"
    """'correct' or 'authors' (RigidityConfig.yaw_rotation)."""
    rigidity_limits: bool = True
    """The baseline's 2 m/s and 1 rad/s saturation (the authors' model has none)."""
    rigidity_gain: float = 2.0
    """k_c = k_psi of the baseline (the authors' model: 1, or 2.5 'PoorlyTunedGradient')."""
    draws: str = "project"
    """'project' (simulator/starts.py) or 'authors' (yaw 0 at the start, no minimum
    separation, a 1 s pre-phase towards the start positions; scored over duration_s after)."""
    noise_model: str = "gaussian"
    """'gaussian' (VehicleParams' sigmas) or 'authors-std' (Gaussian with the standard
    deviation of the authors' uniform noise of full width = the same values: sigma/sqrt(12))
    or 'uniform' (the authors' shape: uniform noise of those full widths,
    FlightSetup.noise_shape)."""
    inner_loop: str = "project"
    """'project' (formation/cascade.py with VehicleParams' gains), 'authors-approx'
    (authors_inner_loop: their gains and no tilt or rate limit, on our loop structure),
    'authors' (their droneControl.m mode 2 itself, simulator/authors_loop.py, in the
    simulated vehicle at the inner-loop rate, with the helpers of their last commit 4f4d891)
    or 'authors-784aa3c' (the same with the helpers it was written against). Under the last
    two only the baseline's velocity commands change loop: the NMPC's thrust and rates go to
    the shipped rate loop, so its runs are those of 'project'."""
    collision_avoidance: bool = False
    """The NMPC's soft separation constraint (NmpcConfig.collision_avoidance)."""
    min_distance_m: float = DEFAULT_MIN_DISTANCE_M
    """Its d_min."""
    collision_penalty: float = DEFAULT_COLLISION_PENALTY
    """Its slack's L1 penalty (NmpcConfig.collision_penalty)."""
    d_hat: str = "desired"
    """The NMPC's d_hat: 'desired' (the shipped DHatMode.DESIRED) or 'measured' (each
    agent gets its true ranges, FlightSetup.ranging, DHatMode.MEASURED) or 'shape' (the
    formation's shape from every bearing, at the measured scale: DHatMode.SHAPE)."""
    fov_deg: float | None = None
    """The camera cone (body-frame bearings; a neighbour outside gives none); None: 360."""
    fov_constraint: bool = False
    """The NMPC's soft field-of-view constraint (NmpcConfig.fov_constraint), for fov_deg."""
    tilt_limit_deg: float | None = DEFAULT_TILT_MAX_DEG
    """The NMPC's soft tilt bound (NmpcConfig.tilt_limit_deg, default the vehicle's 35 deg);
    None: the paper's problem."""
    # Disturbances (issue 17 item 3, docs/results.md "Beyond the paper"); defaults: none.
    noise_scale: float = 1.0
    """The camera bearing noise's sigma times this (0: noiseless bearings; the other sensor
    noise stays as noise_model gives it)."""
    yaw_bias_deg: float = 0.0
    """Per-agent yaw-estimate bias (simulator/yaw_bias.py), alternating in sign: agent k
    gets (-1)^k times this (yaw_biases)."""
    radio_delay_s: float = 0.0
    """FlightSetup.radio_delay_s: own bearings and neighbours' yaws this late, neighbours'
    bearings (relayed) twice as late."""
    neighbour_loss: float = 0.0
    """FlightSetup.neighbour_loss: the share of neighbours' messages (yaw and bearings, one
    packet per publisher, receiver and step) lost, seeded by the run's seed."""
    neighbour_plans: bool = False
    """Agents share their NMPC plans (FlightSetup.share_plans): the separation constraint's
    neighbour velocities where none is measured."""
    fov_search: str = "off"
    """AgentCoreConfig.fov_search (agent.modes.FovSearch): what the NMPC does about a
    neighbour the camera does not see."""
    camera_detections: bool = False
    """FlightSetup.camera_detections: each camera reports every vehicle in its cone with a
    range (needs fov_deg)."""

    def __post_init__(self) -> None:
        for name, value, allowed in (("rigidity_yaw_rotation", self.rigidity_yaw_rotation,
                                      YAW_ROTATIONS), ("draws", self.draws, DRAWS),
                                     ("noise_model", self.noise_model, NOISE_MODELS),
                                     ("inner_loop", self.inner_loop, INNER_LOOPS)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        if not (math.isfinite(self.rigidity_gain) and self.rigidity_gain > 0.0):
            raise ValueError(f"rigidity_gain must be positive, got {self.rigidity_gain!r}")
        self._check_disturbances()
        if self.draws == "authors" and self.desired != "random":
            raise ValueError("draws 'authors' needs desired 'random'")
        if self.d_hat not in D_HAT_SOURCES_LOCKSTEP:
            raise ValueError(f"d_hat must be one of {D_HAT_SOURCES_LOCKSTEP}, "
                             f"got {self.d_hat!r}")
        if self.fov_search not in FOV_SEARCHES:
            raise ValueError(f"fov_search must be one of {FOV_SEARCHES}, "
                             f"got {self.fov_search!r}")
        if self.camera_detections and self.fov_deg is None:
            raise ValueError("camera_detections needs fov_deg (a camera)")
        if self.desired not in DESIRED_KINDS:
            raise ValueError(f"desired must be one of {DESIRED_KINDS}, got {self.desired!r}")
        if self.desired == "shipped" and not self.formations:
            raise ValueError("desired 'shipped' needs at least one formation")

    def _check_disturbances(self) -> None:
        for name, value in (("noise_scale", self.noise_scale),
                            ("radio_delay_s", self.radio_delay_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(self.yaw_bias_deg) and abs(self.yaw_bias_deg) <= 180.0):
            raise ValueError(f"yaw_bias_deg must be within +-180, got {self.yaw_bias_deg!r}")
        if not (math.isfinite(self.neighbour_loss) and 0.0 <= self.neighbour_loss < 1.0):
            raise ValueError(f"neighbour_loss must be in [0, 1), got {self.neighbour_loss!r}")

    def yaw_biases(self, n: int) -> tuple[float, ...]:
        """The per-agent yaw biases (deg): +D, -D, +D, ... (empty for none). Alternating signs
        put 2 D between consecutive agents, the exchanged-yaw relative yaw's worst pattern."""
        if self.yaw_bias_deg == 0.0:
            return ()
        return tuple(self.yaw_bias_deg * (-1.0) ** k for k in range(n))

    def tasks(self) -> list[RunTask]:
        """Seed-major, so that a partial campaign covers every agent count and controller."""
        if self.desired == "shipped":
            sizes = {name: load_formation(resolve_formation(name)).n for name in self.formations}
            return [RunTask(self.seed + k, sizes[name], controller, name)
                    for k in range(self.runs) for name in self.formations
                    for controller in self.controllers]
        return [RunTask(self.seed + k, n, controller)
                for k in range(self.runs) for n in self.agents for controller in self.controllers]

    def factors(self) -> dict:
        """The study factors of this campaign, recorded in every run record."""
        return {"rigidity_yaw_rotation": self.rigidity_yaw_rotation,
                "rigidity_limits": self.rigidity_limits, "rigidity_gain": self.rigidity_gain,
                "draws": self.draws, "noise_model": self.noise_model,
                "inner_loop": self.inner_loop, "rate_hz": self.rate_hz,
                "collision_avoidance": self.collision_avoidance,
                "min_distance_m": self.min_distance_m,
                "collision_penalty": self.collision_penalty, "fov_deg": self.fov_deg,
                "fov_constraint": self.fov_constraint, "d_hat": self.d_hat,
                "tilt_limit_deg": self.tilt_limit_deg,
                "noise_scale": self.noise_scale, "yaw_bias_deg": self.yaw_bias_deg,
                "radio_delay_s": self.radio_delay_s, "neighbour_loss": self.neighbour_loss,
                "neighbour_plans": self.neighbour_plans, "fov_search": self.fov_search,
                "camera_detections": self.camera_detections}

    def rigidity(self) -> RigidityConfig:
        return RigidityConfig(gain=self.rigidity_gain, yaw_gain=self.rigidity_gain,
                              yaw_rotation=self.rigidity_yaw_rotation,
                              limits=self.rigidity_limits)

    def vehicle(self) -> VehicleParams:
        params = VehicleParams()
        if self.inner_loop == "authors-approx":
            params = authors_inner_loop(params)
        if self.noise_model == "authors-std":
            params = params.authors_noise_std()
        if self.noise_scale != 1.0:
            params = replace(params, noise_bearing=params.noise_bearing * self.noise_scale)
        return params

    def velocity_loop(self) -> str:
        """The simulated vehicle's velocity loop (simulator.modes.VelocityLoop)."""
        return self.inner_loop if self.inner_loop in ("authors", "authors-784aa3c") \
            else "project"

    def group_keys(self) -> list[str]:
        """How the summary groups runs: by formation (shipped) or by agent count."""
        if self.desired == "shipped":
            return list(self.formations)
        return [str(n) for n in self.agents]


@dataclass(frozen=True)
class RunTask:
    seed: int
    agents: int
    controller: str
    formation: str = ""
    """The shipped formation flown ('' for a random desired formation)."""

    @property
    def group(self) -> str:
        return self.formation or str(self.agents)


@dataclass
class RunRecord:
    seed: int
    agents: int
    controller: str
    converged: bool
    reason: str | None
    error_at: list[float | None]
    """Normalised error at 1..5 s; None past a failure."""
    time_to_5deg: float | None
    lowest_z_m: float | None = None
    """Lowest altitude of any vehicle, in the unlifted frame (< 0: below the draw's ground)."""
    fallbacks: int = 0
    """Agent steps flown on a fallback (ControlStep.is_fallback: a solver fallback, or a hold
    for want of data or state)."""
    series_t: list[float] = field(default_factory=list)
    series_e: list[float] = field(default_factory=list)
    formation: str = ""
    """The shipped formation flown ('' for a random desired formation)."""
    final_error: float | None = None
    """formation.metrics.final_error: the mean normalised error over the run's last second."""
    peak_speed_m_s: float | None = None
    peak_tilt_deg: float | None = None
    min_pair_distance_m: float | None = None
    failure_class: str | None = None
    """None (converged), 'diverged' (crash, non-finite, tilt > 60 deg or speed > 8 m/s at
    some step), 'stuck' (flew the run, stayed tame, ended above 45 deg) or 'error'."""
    factors: dict = field(default_factory=dict)
    """CampaignConfig.factors() of the campaign that flew it."""
    collisions: list[list] | None = None
    """[time s, id, id] of every vehicle-vehicle contact (simulator/world.py); None in
    records written before the simulator counted them."""
    out_of_view_share: float | None = None
    """Share of the edges' bearings outside the camera's view (FlightResult)."""

    @property
    def group(self) -> str:
        return self.formation or str(self.agents)

    def collided(self, contact_distance_m: float) -> bool:
        """The run had a vehicle-vehicle contact (older records: from the minimum distance)."""
        if self.collisions is not None:
            return bool(self.collisions)
        return self.min_pair_distance_m is not None \
            and self.min_pair_distance_m < contact_distance_m


def campaign_draw(task: RunTask, lift_m: float = 0.0, draws: str = "project"
                  ) -> tuple[FormationSpec, np.ndarray, np.ndarray]:
    """The random start and desired formation of a task, controller-independent. A shipped
    formation's start is `formation fly --random-start --seed S`'s (lifted alike)."""
    if draws == "authors":
        desired, start_positions, start_yaws, _ = authors_draw(task, lift_m)
        return desired, start_positions, start_yaws
    if task.formation:
        desired = load_formation(resolve_formation(task.formation))
        start_positions, start_yaws = initial_poses(desired, task.seed, random=True,
                                                    lift_m=lift_m)
        return desired, start_positions, start_yaws
    graph = load_formation(resolve_formation(FIG4_FORMATIONS[task.agents]))
    rng = np.random.default_rng([task.seed, task.agents])
    start_positions, start_yaws = random_start(graph.n, rng)
    desired = random_desired(graph, rng)
    lift = np.array([0.0, 0.0, lift_m])
    desired = desired.with_poses(desired.positions + lift, desired.yaws_rad)
    return desired, start_positions + lift, start_yaws


def authors_inner_loop(params: VehicleParams) -> VehicleParams:
    """An approximation of the authors' velocity-mode loop (droneControl.m, mode 2) on our
    loop structure: velocity P 2; their attitude PD (k_a = 2, k_o = 0.1 on I = 3e-3 kg m^2,
    moments = k_a q_err - k_o omega, q_err ~ angle / 2) written as a tilt P 10 feeding a
    rate P 33 (k_o / I) without D; no tilt limit (89 deg) and no rate bound (20 rad/s); the
    thrust bounds as theirs. Not theirs: the tilt loop runs in the agent at the controller
    rate, thrust saturation clips the vertical part first, and their +-0.1 N m moment limit is
    not modelled (only the rotors bound the moments)."""
    inertia = params.inertia_kg_m2[0]
    return replace(params, velocity_p_gain=2.0, attitude_p_gain=2.0 / 0.1 / 2.0,
                   attitude_d_gain=0.0, rate_p_gain=0.1 / inertia, rate_d_gain=0.0,
                   tilt_max_rad=math.radians(89.0), rates_xy_max_rad_s=20.0)


def authors_draw(task: RunTask, lift_m: float = 0.0
                 ) -> tuple[FormationSpec, np.ndarray, np.ndarray, FormationSpec]:
    """The authors' MultiQuadInit.m draw: desired, start positions, start yaws (all 0) and
    the pre-phase formation (the start positions with random yaws)."""
    graph = load_formation(resolve_formation(FIG4_FORMATIONS[task.agents]))
    rng = np.random.default_rng([task.seed, task.agents, 1])
    start_positions, start_yaws, pre_yaws = authors_start(graph.n, rng)
    desired = authors_desired(graph, rng)
    lift = np.array([0.0, 0.0, lift_m])
    prephase = graph.with_poses(start_positions + lift, pre_yaws)
    desired = desired.with_poses(desired.positions + lift, desired.yaws_rad)
    return desired, start_positions + lift, start_yaws, prephase


def classify_failure(converged: bool, reason: str | None, peak_speed: float,
                     peak_tilt_deg: float) -> str | None:
    """diverged / stuck / error (None when converged); fixed before the study was flown."""
    if converged:
        return None
    if reason in ("crash", "non_finite") or peak_tilt_deg > DIVERGED_TILT_DEG \
            or peak_speed > DIVERGED_SPEED_M_S:
        return "diverged"
    return "stuck" if reason == "local_minimum" else "error"


def campaign_nmpc_config(config: CampaignConfig) -> NmpcConfig:
    """The NMPC as shipped, shifted by the campaign's period, without a wall-clock budget
    (with the campaign's collision-avoidance switch)."""
    return replace(lockstep_nmpc_config(config.rate_hz),
                   collision_avoidance=config.collision_avoidance,
                   min_distance_m=config.min_distance_m,
                   collision_penalty=config.collision_penalty,
                   fov_constraint=config.fov_constraint,
                   fov_deg=DEFAULT_FOV_DEG if config.fov_deg is None else config.fov_deg,
                   tilt_limit_deg=config.tilt_limit_deg)


_POOLS: dict[tuple[VehicleParams, NmpcConfig], NmpcPool] = {}


def _nmpc_pool(params: VehicleParams, nmpc_config: NmpcConfig) -> NmpcPool:
    """One NMPC pool per worker process and config, built on first use, reused by every run."""
    key = (params, nmpc_config)
    if key not in _POOLS:
        _POOLS[key] = NmpcPool(params, nmpc_config)
    return _POOLS[key]


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def task_flight(task: RunTask, config: CampaignConfig
                ) -> tuple[FormationSpec, np.ndarray, np.ndarray, FormationSpec | None,
                           FlightSetup]:
    """(desired, start positions, start yaws, pre-phase formation, FlightSetup) of a task."""
    prephase = None
    if config.draws == "authors":
        desired, start_positions, start_yaws, prephase = authors_draw(task, config.lift_m)
    else:
        desired, start_positions, start_yaws = campaign_draw(task, config.lift_m)
    setup = FlightSetup(controller=task.controller, duration_s=config.duration_s,
                        control_rate_hz=config.rate_hz, seed=task.seed,
                        noise=config.noise, physics_dt_s=config.physics_dt_s,
                        noise_shape="uniform" if config.noise_model == "uniform"
                        else "gaussian",
                        inner_loop_hz=config.inner_loop_hz, sample_rate_hz=10.0,
                        velocity_loop=config.velocity_loop(),
                        core=AgentCoreConfig(rigidity=config.rigidity(),
                                             fov_search=FovSearch(config.fov_search)),
                        prephase_s=PREPHASE_S if prephase else 0.0,
                        fov_deg=config.fov_deg, camera_detections=config.camera_detections,
                        bearing_frame="yaw" if config.fov_deg is None else "body",
                        yaw_bias_deg=config.yaw_biases(desired.n),
                        radio_delay_s=config.radio_delay_s,
                        neighbour_loss=config.neighbour_loss
                        ).with_prediction(config.d_hat, config.neighbour_plans)
    return desired, start_positions, start_yaws, prephase, setup


def run_one(task: RunTask, config: CampaignConfig) -> RunRecord:
    """Fly one task; never raises: failures are recorded with their reason."""
    params = config.vehicle()
    try:
        desired, start_positions, start_yaws, prephase, setup = task_flight(task, config)
        factory = (_nmpc_pool(params, campaign_nmpc_config(config))
                   if task.controller == "mpc" else None)
        result = run_flight(desired, start_positions, start_yaws, setup, params, factory,
                            prephase)
    except Exception as exc:  # noqa: BLE001 - the campaign goes on
        return RunRecord(task.seed, task.agents, task.controller, False,
                         f"controller_error: {type(exc).__name__}: {exc}",
                         [None] * len(ERROR_TIMES_S), None, formation=task.formation,
                         failure_class="error", factors=config.factors())
    reach = result.times_s[-1] + 1.0 / config.rate_hz + 1e-9  # 25 Hz samples end at 4.96 s
    error_at = [_finite_or_none(result.error_at(t))
                if t <= reach else None for t in ERROR_TIMES_S]
    converged = result.failure is None \
        and result.error_at(config.duration_s) <= CONVERGED_ERROR  # the error at the end
    reason = result.failure or (None if converged else "local_minimum")
    return RunRecord(task.seed, task.agents, task.controller, converged, reason, error_at,
                     result.time_to_5deg if result.failure is None else None,
                     _finite_or_none(result.lowest_z_m - config.lift_m),
                     result.fallbacks, [float(t) for t in result.times_s],
                     [float(e) for e in result.errors], task.formation,
                     _finite_or_none(result.final_error) if result.failure is None else None,
                     _finite_or_none(result.peak_speed_m_s), _finite_or_none(result.peak_tilt_deg),
                     _finite_or_none(result.min_pair_distance_m),
                     classify_failure(converged, reason, result.peak_speed_m_s,
                                      result.peak_tilt_deg), config.factors(),
                     [list(c) for c in result.collisions], result.out_of_view_share)


def _median(values: Iterable[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.median(known)) if known else None


def _reason_counts(group: list[RunRecord]) -> dict[str, int]:
    """Failures by kind ('controller_error: ...' counted as 'controller_error')."""
    kinds = [r.reason.split(":")[0] for r in group if r.reason]
    return {kind: kinds.count(kind) for kind in sorted(set(kinds))}


def summarise(records: list[RunRecord], config: CampaignConfig) -> dict:
    """summary[controller][group | 'all'] = runs, failed, fail_rate, reasons, below_ground,
    the median error at each second (converged runs), the median time to 5 deg (converged
    runs that reached it), and the 5 deg columns: below_5deg (runs whose error ends below
    5 deg and stays there from its time to 5 deg on), below_5deg_rate and
    median_final_error (every run that flew to the end). Groups are agent counts, or
    formations for a shipped campaign."""
    summary: dict = {}
    for controller in config.controllers:
        summary[controller] = {}
        groups = {key: [r for r in records if r.controller == controller and r.group == key]
                  for key in config.group_keys()}
        groups["all"] = [r for r in records if r.controller == controller]
        for key, group in groups.items():
            failed = sum(not r.converged for r in group)
            converged = [r for r in group if r.converged]
            medians = {f"median_error_{int(t)}s": _median(r.error_at[k] for r in converged)
                       for k, t in enumerate(ERROR_TIMES_S)}
            times = [r.time_to_5deg for r in converged if r.time_to_5deg is not None]
            summary[controller][key] = {
                "runs": len(group), "failed": failed,
                "fail_rate": failed / len(group) if group else 0.0,
                "reasons": _reason_counts(group),
                "below_ground": sum(r.lowest_z_m is not None and r.lowest_z_m < 0.0
                                    for r in group),
                **medians,
                "median_time_to_5deg": float(np.median(times)) if times else None,
                **_five_degree_columns(group),
                **_study_columns(group, failed, config.vehicle().contact_distance_m),
            }
    return summary


def wilson_interval(failed: int, runs: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a failure rate (95 % for z = 1.96)."""
    if runs == 0:
        return 0.0, 1.0
    p = failed / runs
    centre = (p + z * z / (2 * runs)) / (1 + z * z / runs)
    half = z * math.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs)) / (1 + z * z / runs)
    return max(0.0, centre - half), min(1.0, centre + half)


def _study_columns(group: list[RunRecord], failed: int, contact_distance_m: float) -> dict:
    """Wilson 95 % interval, failure classes, vehicle contacts and the pair-distance spread."""
    classes = [r.failure_class for r in group if r.failure_class]
    gaps = [r.min_pair_distance_m for r in group if r.min_pair_distance_m is not None]
    peaks = {name: _median(getattr(r, name) for r in group)
             for name in ("peak_speed_m_s", "peak_tilt_deg")}
    return {"fail_rate_wilson95": list(wilson_interval(failed, len(group))),
            "failure_classes": {c: classes.count(c) for c in sorted(set(classes))},
            "contact_runs": sum(r.collided(contact_distance_m) for r in group),
            "collisions_per_run": (sum(len(r.collisions or ()) for r in group) / len(group)
                                   if group else 0.0),
            "median_out_of_view_share": _median(r.out_of_view_share for r in group),
            "min_pair_distance_m_quantiles": (
                [float(q) for q in np.quantile(gaps, [0.0, 0.05, 0.25, 0.5])] if gaps else []),
            **{f"median_{name}": value for name, value in peaks.items()}}


def _five_degree_columns(group: list[RunRecord]) -> dict:
    """Runs that settle below 5 deg (the time to 5 deg is 'stays below from then on')."""
    settled = sum(r.time_to_5deg is not None for r in group)
    times = [math.inf if r.time_to_5deg is None else r.time_to_5deg for r in group]
    median_time = float(np.median(times)) if times else math.inf
    finals = [math.inf if r.final_error is None else r.final_error for r in group]
    median_final = float(np.median(finals)) if finals else math.inf
    return {"below_5deg": settled,
            "below_5deg_rate": settled / len(group) if group else 0.0,
            "median_time_to_5deg_all": _finite_or_none(median_time),
            "median_final_error": _finite_or_none(median_final)}


def results_document(records: list[RunRecord], config: CampaignConfig, wall_s: float) -> dict:
    runs = []
    for r in records:
        entry = asdict(r)
        entry.pop("series_t")
        entry.pop("series_e")
        runs.append(entry)
    nmpc = campaign_nmpc_config(config)
    return {"config": {**asdict(config), "converged_error": CONVERGED_ERROR,
                       "nmpc_control_period_s": nmpc.control_period_s,
                       "nmpc_time_budget_ms": None, "wall_time_s": wall_s},
            "runs": runs, "summary": summarise(records, config)}
