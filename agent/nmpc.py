"""Per-agent decentralised bearing NMPC (paper section IV): Gauss-Newton real-time iteration.

Each `BearingNmpc.solve` call:
1. expresses the vehicle's attitude and velocity in its yaw frame (psi0 from (8));
2. warm-starts from the previous plan shifted by `control_period_s` (and re-expressed in
   the new yaw frame), or on the first call from a hover roll-out;
3. runs a fixed number of Gauss-Newton SQP iterations: the QP data (residual Jacobians,
   dynamics linearisation) come from a CasADi function compiled with gcc (agent/nmpc_cache),
   the stage-wise QP is solved by an interior-point method; full steps, no line search;
4. checks the result (solver status, finiteness, time budget) and otherwise falls back to
   the shifted previous plan, then to hover. The inputs are bounded by (20) in the QP;
   the command is clamped once, before the vehicle (agent.command.CommandGate).

With `NmpcConfig.native` (the default) steps 1-4 are one call into C (agent/nmpc_native.py,
agent/nmpc_native_step.c: a Riccati interior-point QP solver, or HPIPM's OCP QP solver
called directly; memory allocated once). The Python code below is the same step through
CasADi's `hpipm` conic, used where the native step cannot be built (no compiler:
uncompiled CasADi, logged once) and as the reference the native step is tested against.

`IpoptReference` solves the same problem to convergence with ipopt (benchmark and tests).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import casadi as ca
import numpy as np

from agent.collision_flags import DEFAULT_COLLISION_PENALTY, DEFAULT_FOV_DEG, DEFAULT_MIN_DISTANCE_M
from agent.command import CommandBounds
from agent.modes import SolverStatus
from agent.nmpc_cache import CompileOptions, compile_cached
from agent.nmpc_model import (
    INPUT_SIZE,
    STATE_SIZE,
    OcpFunctions,
    OcpStructure,
    build_ocp,
    hpipm_structure,
    merge_variables,
    pack_parameters,
    parameter_slices,
    split_variables,
)
from agent.nmpc_native import STATUS_CODES, NativeStep, StepSettings, build_native_step, fill_raw
from formation.quaternion import quat_multiply, wrap_angle, yaw_from_quaternion
from formation.types import ThrustRates
from formation.vehicle import DEFAULT_TILT_MAX_DEG, VehicleParams


@dataclass(frozen=True)
class NmpcConfig:
    """Every weight, bound and solver option of the NMPC; defaults fly the 1 kg vehicle."""

    horizon_steps: int = 15
    """Np, shooting intervals."""
    horizon_s: float = 1.5
    """Tp."""
    slots: int = 4
    """K, observation slots; unused ones get weight 0."""
    observed_slots: int = 4
    """Slots for the bearings in-neighbours measure of this agent (docs/math.md); 0 builds
    the paper's problem exactly."""
    rk4_substeps: int = 1
    """RK4 steps per shooting interval (dt = Tp/Np = 0.1 s)."""
    sqp_iterations: int = 2
    """Gauss-Newton SQP iterations per step (real-time iteration)."""
    cold_start_iterations: int = 10
    """Iterations on the first step after construction or reset()."""
    control_period_s: float = 0.02
    """Time between solves: the warm start is shifted by this much (50 Hz loop)."""
    time_budget_ms: float = 20.0
    """A solve slower than this falls back to the shifted previous plan."""
    bearing_weight: float = 10.0
    """Q_beta = bearing_weight * I3, times each slot's weight."""
    motion_weight: float = 1.0
    """w of (16)."""
    motion_q: tuple[float, float, float, float] = (0.3, 0.3, 0.3, 0.1)
    """diag(Q_M) for [v_x, v_y, v_z (m/s, yaw frame), psi (rad)]."""
    input_weights: tuple[float, float, float, float] = (0.02, 0.2, 0.2, 0.2)
    """Regularisation of [f (N), w_x, w_y, w_z (rad/s)] around hover [m g, 0, 0, 0]."""
    yaw_agreement_weight: float = 30.0
    """Weight of the yaw-tree agreement residual (docs/math.md item 19) when the inputs carry
    a yaw_agreement_rad; 0 flies the paper's cost."""
    compile: bool = True
    """Compile the QP data with a C compiler (falls back to uncompiled if there is none)."""
    compiler: str = "gcc"
    compiler_flags: tuple[str, ...] = ("-O3", "-march=native")
    cache_dir: Path | None = None
    """None: $FORMATION_CACHE_DIR or ~/.cache/bearing-formations."""
    hpipm_mode: str = "speed_abs"
    """HPIPM preset: speed_abs, speed, balance or robust (the others over-iterate here)."""
    hpipm_max_iterations: int = 30
    hpipm_riccati: int = -1
    """Native step only: HPIPM's Riccati algorithm, 0 classical, 1 square-root, -1 the
    mode's default."""
    native: bool = True
    """The whole step in one C call (agent/nmpc_native.py); False: through CasADi's conic."""
    qp_solver: str = "riccati"
    """Native step only: "riccati" (the C source's Riccati IPM) or "hpipm" (HPIPM's OCP QP
    IPM, the casadi wheel's library)."""
    collision_avoidance: bool = False
    """Soft separation constraint (docs/math.md): at every node, at least min_distance_m
    from each neighbour's and observer's predicted position (15), an L1-penalised slack
    keeping the QP feasible. Off: the paper's problem. Needs the native step with the
    Riccati QP solver."""
    min_distance_m: float = DEFAULT_MIN_DISTANCE_M
    """d_min of the separation constraint (centre to centre)."""
    collision_penalty: float = DEFAULT_COLLISION_PENALTY
    """Cost per metre of separation violation per node: the L1 penalty is exact (the
    constrained optimum) wherever it exceeds the constraint's multiplier. Three times the
    tilt bound's, so that braking away from a neighbour may exceed the tilt bound a little
    rather than close in; 1e4 made the Riccati IPM fail on a cold start (docs/math.md item
    17, session 11)."""
    fov_constraint: bool = False
    """Soft field-of-view constraint (docs/math.md): at every node each measured neighbour's
    predicted bearing stays inside the camera cone of fov_deg about body +x. Off: the
    paper's problem. Needs the native step with the Riccati QP solver."""
    fov_deg: float = DEFAULT_FOV_DEG
    """The camera's full cone angle (as `formation sim --fov-deg`)."""
    fov_penalty: float = 10.0
    """Cost per unit of cos(angle) outside the cone per node (L1, like collision_penalty)."""
    tilt_limit_deg: float | None = DEFAULT_TILT_MAX_DEG
    """Soft tilt bound (docs/math.md): at every node the angle between the body z axis and
    the vertical stays below this (a 12-gon inscribed in the bound: 3.4 % less at its faces'
    centres), an L1-penalised slack keeping the QP feasible. The default is the vehicle's
    tilt limit (35 deg, as the velocity cascade's). None: the paper's problem (no attitude
    bound). Needs the native step with the Riccati QP solver."""
    tilt_penalty: float = 1000.0
    """Cost per unit of the quaternion's (q_x, q_y) beyond each face of the bound's polygon
    per node (L1, like collision_penalty; sin(tilt / 2) is about tilt / 2 in rad)."""

    def __post_init__(self) -> None:
        checks = {"collision_avoidance": ("min_distance_m", "collision_penalty"),
                  "fov_constraint": ("fov_deg", "fov_penalty")}
        for switch, names in checks.items():
            if not getattr(self, switch):
                continue
            for name in names:
                value = getattr(self, name)
                if not (math.isfinite(value) and value > 0):
                    raise ValueError(f"NmpcConfig.{name} must be finite and > 0, got {value!r}")
            if not self.native or self.qp_solver != "riccati":
                raise ValueError(f"{switch} needs the native step with qp_solver 'riccati'")
        if self.fov_constraint and self.fov_deg >= 360.0:
            raise ValueError(f"NmpcConfig.fov_deg must be below 360, got {self.fov_deg!r}")
        if self.tilt_limit_deg is not None:
            self._check_tilt_limit()

    def _check_tilt_limit(self) -> None:
        limit = self.tilt_limit_deg
        if limit is None or not (math.isfinite(limit) and 0 < limit < 90):
            raise ValueError(f"NmpcConfig.tilt_limit_deg must be in (0, 90), got {limit!r}")
        if not (math.isfinite(self.tilt_penalty) and self.tilt_penalty > 0):
            raise ValueError(f"NmpcConfig.tilt_penalty must be finite and > 0, "
                             f"got {self.tilt_penalty!r}")
        if not self.native or self.qp_solver != "riccati":
            raise ValueError("tilt_limit_deg needs the native step with qp_solver 'riccati' "
                             "(tilt_limit_deg=None: the paper's problem, without the bound)")

    @property
    def soft_constraints(self) -> bool:
        """Collision avoidance, the field-of-view constraint or the tilt bound is on."""
        return self.collision_avoidance or self.fov_constraint or self.tilt_limit_deg is not None

    @property
    def soft_parameters(self) -> dict[str, float]:
        """The soft constraints' tail of the parameter vector (zero penalties when off)."""
        return {"separation_min_m": self.min_distance_m if self.collision_avoidance else 0.0,
                "separation_penalty": self.collision_penalty if self.collision_avoidance
                else 0.0,
                "fov_cos_half": math.cos(math.radians(self.fov_deg) / 2.0),
                "fov_penalty": self.fov_penalty if self.fov_constraint else 0.0,
                "tilt_sin_half": math.sin(math.radians(self.tilt_limit_deg or 90.0) / 2.0),
                "tilt_penalty": 0.0 if self.tilt_limit_deg is None else self.tilt_penalty}

    def structure(self, params: VehicleParams) -> OcpStructure:
        return OcpStructure(horizon_steps=self.horizon_steps, horizon_s=self.horizon_s,
                            slots=self.slots, observed_slots=self.observed_slots,
                            mass_kg=params.mass_kg,
                            rk4_substeps=self.rk4_substeps)

    def compile_options(self) -> CompileOptions:
        return CompileOptions(compiler=self.compiler, flags=self.compiler_flags,
                              enabled=self.compile)

    def input_bounds(self, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of [f, w_x, w_y, w_z]: the vehicle command's bounds (20), the ones
        agent.command.CommandGate clamps to."""
        bounds = CommandBounds.of(params)
        rates = np.asarray(bounds.rates_max_rad_s, float)
        return (np.concatenate([[bounds.thrust_min_n], -rates]),
                np.concatenate([[bounds.thrust_max_n], rates]))


@dataclass(frozen=True)
class NmpcInputs:
    """One step's measurements and references; bearings are unit vectors in the yaw frame."""

    quaternion_world: np.ndarray
    """(4,) [qw, qx, qy, qz], body (FLU) to world (ENU)."""
    velocity_world: np.ndarray
    """(3,) m/s, world frame."""
    bearings_yaw: np.ndarray
    """(K, 3) measured beta_ij in the agent's yaw frame."""
    desired_bearings_yaw: np.ndarray
    """(K, 3) beta_d_ij."""
    slot_weights: np.ndarray
    """(K,) >= 0; 0 disables a slot (its contents are then ignored)."""
    d_hat_m: np.ndarray
    """(K,) neighbour distance used by the prediction (15), see agent.modes.DHatMode."""
    velocity_desired_yaw: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) v_d from (12), m/s, yaw frame."""
    yaw_rate_desired_rad_s: float = 0.0
    formation_velocity_yaw: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) v_F, m/s, in the agent's yaw frame: the neighbours' predicted velocity."""
    observed: ObservedSlots | None = None
    """Bearings in-neighbours measure of this agent; None: no observed slot is used."""
    neighbour_velocities_yaw: np.ndarray | None = None
    """(K, 3) each slot's neighbour velocity for (15), yaw frame; None: formation_velocity_yaw
    for every slot."""
    yaw_agreement_rad: float | None = None
    """The yaw change that gives this agent its desired yaw relative to its yaw-tree parent
    (agent.core); None: no agreement term (the root, or no relative yaw)."""
    yaw_agreement_gain: float = 1.0
    """In [0, 1], scales the agreement term (agent.core.yaw_agreement_gain: off when tilted)."""
    separation_velocities_yaw: np.ndarray | None = None
    """(K + M, 3) own then observed slots' velocities for the separation constraint's
    prediction only (e.g. measured ones), yaw frame; None: the (15) velocities above."""
    fov_slots: np.ndarray | None = None
    """(K,) 1 where the field-of-view constraint keeps the slot's neighbour in the camera
    cone, 0 where the slot carries the separation entry only (a guarded agent that is no
    neighbour, agent.core); finite and >= 0, > 0 counts as 1. None: every used slot."""


@dataclass(frozen=True)
class ObservedSlots:
    """In-neighbours' measurements of this agent, brought into its yaw frame (M slots)."""

    directions_yaw: np.ndarray
    """(M, 3) Rz(psi_k - psi_i) beta_ki: unit vector from observer k to this agent."""
    desired_yaw: np.ndarray
    """(M, 3) Rz(psi_k - psi_i) beta_d_ki."""
    weights: np.ndarray
    """(M,) >= 0; 0 disables a slot."""
    d_hat_m: np.ndarray
    """(M,) observer distance used by the prediction (15)."""
    velocities_yaw: np.ndarray | None = None
    """(M, 3) each observer's velocity for (15), yaw frame; None: formation_velocity_yaw."""


@dataclass(frozen=True)
class NmpcResult:
    command: ThrustRates
    status: SolverStatus
    iterations: int
    solve_ms: float
    cost: float
    """Objective at the returned plan; inf when no new plan was computed."""
    predicted_positions_yaw: np.ndarray = field(repr=False)
    """(Np+1, 3) predicted positions in the yaw frame at solve time, p(0) = 0."""


@dataclass(frozen=True)
class Plan:
    """A state and input trajectory in the yaw frame of the solve that produced it."""

    states: np.ndarray
    inputs: np.ndarray
    yaw_world_rad: float
    age_s: float = 0.0


def yaw_frame_state(quaternion_world: np.ndarray, velocity_world: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """x(0) = [q, v, 0] in the yaw frame at t0, and psi0."""
    q = np.asarray(quaternion_world, float)
    q = q / np.linalg.norm(q)
    psi0 = float(yaw_from_quaternion(q))
    q_yaw = quat_multiply(np.array([math.cos(-psi0 / 2), 0.0, 0.0, math.sin(-psi0 / 2)]), q)
    v_yaw = _turn_about_z(np.asarray(velocity_world, float).reshape(1, 3), psi0)[0]
    return np.concatenate([q_yaw, v_yaw, np.zeros(3)]), psi0


def _turn_about_z(vectors: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rz(angle)^T applied to rows (..., 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    out = vectors.copy()
    out[:, 0] = c * vectors[:, 0] + s * vectors[:, 1]
    out[:, 1] = -s * vectors[:, 0] + c * vectors[:, 1]
    return out


def shift_plan(plan: Plan, delta_t_s: float, delta_yaw_rad: float, interval_s: float) -> Plan:
    """The plan seen delta_t later from a yaw frame turned by delta_yaw (positions re-zeroed).

    States are interpolated linearly between nodes (past the end: the last node, moving at
    its velocity); inputs are piecewise constant, the last one repeated.
    """
    n_steps = len(plan.inputs)
    steps_ahead = delta_t_s / interval_s
    query = np.arange(n_steps + 1) + steps_ahead
    lower = np.minimum(np.floor(query + 1e-9).astype(int), n_steps)
    upper = np.minimum(lower + 1, n_steps)
    fraction = np.clip(query - lower, 0.0, 1.0)[:, None]
    states = (1 - fraction) * plan.states[lower] + fraction * plan.states[upper]
    beyond = np.maximum(query - n_steps, 0.0) * interval_s
    states[:, 7:10] += beyond[:, None] * plan.states[-1, 4:7]
    inputs = plan.inputs[np.minimum(lower[:-1], n_steps - 1)].copy()
    half = -delta_yaw_rad / 2
    q = quat_multiply(np.array([math.cos(half), 0.0, 0.0, math.sin(half)]), states[:, 0:4])
    states[:, 0:4] = q / np.linalg.norm(q, axis=1, keepdims=True)
    states[:, 4:7] = _turn_about_z(states[:, 4:7], delta_yaw_rad)
    states[:, 7:10] = _turn_about_z(states[:, 7:10] - states[0, 7:10], delta_yaw_rad)
    return Plan(states, inputs, plan.yaw_world_rad + delta_yaw_rad, plan.age_s + delta_t_s)


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level writes to stdout (file descriptor 1) for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def yaw_agreement_parameters(offset_rad: float | None, gain: float = 1.0) -> np.ndarray:
    """[offset, gain] of the yaw-agreement residual; raises InvalidInputs if not finite."""
    if offset_rad is None:
        return np.zeros(2)
    offset, gain = float(offset_rad), float(gain)
    if not (math.isfinite(offset) and math.isfinite(gain)):
        raise InvalidInputs("non-finite yaw agreement")
    gain = min(max(gain, 0.0), 1.0)
    return np.array([float(wrap_angle(offset)), gain]) if gain > 0 else np.zeros(2)


LOG = logging.getLogger(__name__)
_warned: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        LOG.warning(message)


class InvalidInputs(ValueError):
    pass


def fov_slot_flags(given: np.ndarray | None, slots: int) -> np.ndarray:
    """NmpcInputs.fov_slots as the parameter vector's 0/1 flags; raises InvalidInputs."""
    if given is None:
        return np.ones(slots)
    try:
        flags = np.asarray(given, float).reshape(slots)
    except (ValueError, TypeError) as exc:
        raise InvalidInputs(str(exc)) from None
    if not (np.all(np.isfinite(flags)) and np.all(flags >= 0)):
        raise InvalidInputs("field-of-view slot flags must be finite and >= 0")
    return (flags > 0).astype(float)


class BearingNmpc:
    """The shipped NMPC: one solver for any neighbourhood of up to K slots."""

    def __init__(self, config: NmpcConfig | None = None,
                 params: VehicleParams | None = None) -> None:
        self.config = config or NmpcConfig()
        self.params = params or VehicleParams()
        self.structure = self.config.structure(self.params)
        self.ocp: OcpFunctions = build_ocp(self.structure)
        self.input_lower, self.input_upper = self.config.input_bounds(self.params)
        self.variable_lower, self.variable_upper = self._variable_bounds()
        self._weight_parameters = self._cost_weight_parameters()
        self.native: NativeStep | None = None
        native = build_native_step(self.ocp, self._step_settings(),
                                   self.config.compile_options(), self.config.cache_dir) \
            if self.config.native else None
        if native is None and (self.config.collision_avoidance or self.config.fov_constraint):
            raise RuntimeError("collision avoidance and the field-of-view constraint need "
                               "the native NMPC step, which could not be built here (a C "
                               "compiler and the casadi wheel's HPIPM headers)")
        if native is None and self.config.tilt_limit_deg is not None:
            _warn_once("the native NMPC step could not be built here: the uncompiled NMPC "
                       "flies without its tilt bound (the paper's problem)")
            self.config = replace(self.config, tilt_limit_deg=None)
        if native is not None:
            self.native, self.build = native
        else:
            self.build = compile_cached(
                [self.ocp.qp_data, self.ocp.objective], "nmpc", self.config.compile_options(),
                self.config.cache_dir)
        self._qp_data = self.build.functions["nmpc_qp_data"]
        self._objective = self.build.functions["nmpc_objective"]
        self._qp: ca.Function | None = None
        if self.native is None:
            with _quiet_stdout():  # the hpipm interface prints its stage structure on creation
                self._qp = self._create_qp()
        self._variable_lower_dm = ca.DM(self.variable_lower)
        self._variable_upper_dm = ca.DM(self.variable_upper)
        self._plan: Plan | None = None
        self.last_inputs: NmpcInputs | None = None
        """The inputs of the latest solve (not copied): what a study reads back of the
        problem just solved (parameters_for(last_inputs)); None before the first."""

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget the previous plan: the next step is a cold start."""
        self._plan = None
        if self.native is not None:
            self.native.reset()

    @property
    def plan(self) -> Plan | None:
        if self.native is None:
            return self._plan
        stored = self.native.plan()
        return None if stored is None else Plan(*stored)

    def solve(self, inputs: NmpcInputs) -> NmpcResult:
        self.last_inputs = inputs
        if self.native is not None:
            return self._solve_native(self.native, inputs)
        start = time.perf_counter()
        try:
            parameters, psi0 = self.parameters_for(inputs)
        except InvalidInputs:
            return self._fallback(SolverStatus.INVALID_INPUT, None, start)
        cold = self._plan is None
        guess = self.initial_guess(parameters, psi0)
        iterations = self.config.cold_start_iterations if cold else self.config.sqp_iterations
        w, ok, done = self._iterate(guess, parameters, iterations)
        solve_ms = (time.perf_counter() - start) * 1e3
        if not ok:
            return self._fallback(SolverStatus.FALLBACK_SHIFTED, psi0, start, done)
        states, plan_inputs = split_variables(w, self.structure.horizon_steps)
        previous = self._plan
        self._plan = Plan(states, plan_inputs, psi0)
        if solve_ms > self.config.time_budget_ms and not cold:
            self._plan, fresh = previous, self._plan
            result = self._fallback(SolverStatus.FALLBACK_SHIFTED, psi0, start, done)
            self._plan = fresh  # the late plan is still the best warm start
            return result
        cost = float(self._objective(w, parameters))
        return NmpcResult(self._command(plan_inputs[0]), SolverStatus.OK, done, solve_ms, cost,
                          states[:, 7:10].copy())

    def parameters_for(self, inputs: NmpcInputs) -> tuple[np.ndarray, float]:
        """Parameter vector of the problem (and psi0); raises InvalidInputs."""
        k = self.config.slots
        try:
            q = np.asarray(inputs.quaternion_world, float).reshape(4)
            v = np.asarray(inputs.velocity_world, float).reshape(3)
            bearings = np.asarray(inputs.bearings_yaw, float).reshape(k, 3)
            desired = np.asarray(inputs.desired_bearings_yaw, float).reshape(k, 3)
            weights = np.asarray(inputs.slot_weights, float).reshape(k)
            d_hat = np.asarray(inputs.d_hat_m, float).reshape(k)
            v_d = np.asarray(inputs.velocity_desired_yaw, float).reshape(3)
            v_f = np.asarray(inputs.formation_velocity_yaw, float).reshape(3)
            v_n = (np.tile(v_f, (k, 1)) if inputs.neighbour_velocities_yaw is None
                   else np.asarray(inputs.neighbour_velocities_yaw, float).reshape(k, 3))
            yaw_rate = float(inputs.yaw_rate_desired_rad_s)
        except (ValueError, TypeError) as exc:
            raise InvalidInputs(str(exc)) from None
        if not (np.all(np.isfinite(weights)) and np.all(weights >= 0)):
            raise InvalidInputs("slot weights must be finite and >= 0")
        used = weights > 0
        bearings, desired = bearings.copy(), desired.copy()
        bearings[~used], desired[~used] = (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)
        d_hat = np.where(used, d_hat, 1.0)
        checked = np.concatenate([q, v, bearings.ravel(), desired.ravel(), d_hat, v_d,
                                  v_n.ravel(), [yaw_rate]])
        if not np.all(np.isfinite(checked)) or np.linalg.norm(q) < 1e-6 \
                or np.any(d_hat <= 0):
            raise InvalidInputs("non-finite or degenerate measurement")
        x0, psi0 = yaw_frame_state(q, v)
        observed = self._observed_parameters(inputs.observed, v_f)
        m = self.config.observed_slots
        default = np.concatenate([v_n.ravel(), observed[observed.size - 3 * m:]])
        try:
            separation = (default if inputs.separation_velocities_yaw is None else np.asarray(
                inputs.separation_velocities_yaw, float).reshape(default.size))
        except (ValueError, TypeError) as exc:
            raise InvalidInputs(str(exc)) from None
        if not np.all(np.isfinite(separation)):
            raise InvalidInputs("non-finite separation velocity")
        fov_slots = fov_slot_flags(inputs.fov_slots, k)
        parameters = np.concatenate([x0, bearings.ravel(), desired.ravel(), np.sqrt(weights),
                                     d_hat, v_d, [yaw_rate], v_n.ravel(), observed,
                                     yaw_agreement_parameters(inputs.yaw_agreement_rad,
                                                              inputs.yaw_agreement_gain),
                                     self._weight_parameters, separation, fov_slots])
        return parameters, psi0

    def _observed_parameters(self, observed: ObservedSlots | None,
                             formation_velocity: np.ndarray) -> np.ndarray:
        """[directions, desired, sqrt(weights), d_hat, velocities] of the observed slots;
        raises InvalidInputs."""
        m = self.config.observed_slots
        directions, desired = np.tile([1.0, 0.0, 0.0], (m, 1)), np.tile([1.0, 0.0, 0.0], (m, 1))
        weights, d_hat = np.zeros(m), np.ones(m)
        velocities = np.tile(formation_velocity, (m, 1))
        if observed is not None and m > 0:
            try:
                given_w = np.asarray(observed.weights, float).reshape(-1)
                count = min(given_w.size, m)
                given_d = np.asarray(observed.directions_yaw, float).reshape(-1, 3)[:count]
                given_b = np.asarray(observed.desired_yaw, float).reshape(-1, 3)[:count]
                given_h = np.asarray(observed.d_hat_m, float).reshape(-1)[:count]
                used = given_w[:count] > 0
                directions[:count][used], desired[:count][used] = given_d[used], given_b[used]
                weights[:count], d_hat[:count][used] = given_w[:count], given_h[used]
                if observed.velocities_yaw is not None:
                    given_v = np.asarray(observed.velocities_yaw, float).reshape(-1, 3)[:count]
                    velocities[:count][used] = given_v[used]
            except (ValueError, TypeError, IndexError) as exc:
                raise InvalidInputs(str(exc)) from None
        values = np.concatenate([directions.ravel(), desired.ravel(), weights, d_hat,
                                 velocities.ravel()])
        if not np.all(np.isfinite(values)) or np.any(weights < 0) or np.any(d_hat <= 0):
            raise InvalidInputs("non-finite or degenerate observed bearing")
        return np.concatenate([directions.ravel(), desired.ravel(), np.sqrt(weights), d_hat,
                               velocities.ravel()])

    def initial_guess(self, parameters: np.ndarray, psi0: float) -> np.ndarray:
        """Shifted previous plan, or a hover roll-out from x(0) on a cold start."""
        x0 = parameters[:STATE_SIZE]
        plan = self.plan
        if plan is None:
            hover = np.tile(self.structure.hover_input[:, None], (1, self.structure.horizon_steps))
            states = np.hstack([x0[:, None], np.asarray(self.ocp.rollout(x0, hover))]).T
            inputs = hover.T
        else:
            shifted = shift_plan(plan, self.config.control_period_s,
                                 float(wrap_angle(psi0 - plan.yaw_world_rad)),
                                 self.structure.interval_s)
            states, inputs = shifted.states, shifted.inputs
        states = states.copy()
        states[0] = x0
        return merge_variables(states, np.clip(inputs, self.input_lower, self.input_upper))

    def trajectory_cost(self, w: np.ndarray, parameters: np.ndarray) -> float:
        """The objective plus the soft constraints' L1 penalties (none when they are off)."""
        cost = float(self._objective(w, parameters))
        if self.config.soft_constraints:
            h, _, _, penalty = (np.asarray(v) for v in self.ocp.soft_constraints(w, parameters))
            cost += float(penalty.ravel() @ np.maximum(-h.ravel(), 0.0))
        return cost

    def separation_margin(self, w: np.ndarray, parameters: np.ndarray) -> float:
        """Smallest predicted distance minus d_min over the plan's nodes and used slots
        (inf when the constraint is off or no slot is used)."""
        return self._soft_margin(w, parameters, slice(0, self.ocp.separation_count))

    def fov_margin(self, w: np.ndarray, parameters: np.ndarray) -> float:
        """Smallest cos(angle from body +x) - cos(fov / 2) over the nodes and used own slots
        (inf when the constraint is off or no slot is used)."""
        return self._soft_margin(w, parameters,
                                 slice(self.ocp.separation_count, self._fov_end))

    def tilt_margin(self, w: np.ndarray, parameters: np.ndarray) -> float:
        """Smallest distance of (q_x, q_y) inside the bound's polygon faces over the nodes
        (inf when the bound is off)."""
        return self._soft_margin(w, parameters, slice(self._fov_end, None))

    @property
    def _fov_end(self) -> int:
        """Where the field-of-view entries of nmpc_soft end and the tilt entries start."""
        return self.ocp.separation_count + self.structure.horizon_steps * self.structure.slots

    def _soft_margin(self, w: np.ndarray, parameters: np.ndarray, part: slice) -> float:
        h, _, used, _ = (np.asarray(v).ravel()[part]
                         for v in self.ocp.soft_constraints(w, parameters))
        return float(np.min(h[used > 0])) if np.any(used > 0) else math.inf

    def rollout_cost(self, plan_inputs: np.ndarray, parameters: np.ndarray) -> float:
        """Objective of the dynamically feasible trajectory the inputs produce from x(0)."""
        x0 = parameters[:STATE_SIZE]
        states = np.hstack([x0[:, None], np.asarray(self.ocp.rollout(x0, plan_inputs.T))]).T
        return self.trajectory_cost(merge_variables(states, plan_inputs), parameters)

    # ------------------------------------------------------------------ internals
    def _solve_native(self, native: NativeStep, inputs: NmpcInputs) -> NmpcResult:
        """The whole step in C; only reading the inputs into its buffer is Python."""
        try:
            self._fill_native(native, inputs)
            invalid = False
        except (ValueError, TypeError, IndexError):
            invalid = True
        native.step(invalid)
        out = native.out
        return NmpcResult(ThrustRates(float(out[0]), out[1:4].copy()),
                          SolverStatus(STATUS_CODES[int(out[4])]), int(out[5]), float(out[6]),
                          float(out[7]), out[8:].reshape(-1, 3).copy())

    def _fill_native(self, native: NativeStep, inputs: NmpcInputs) -> None:
        """NmpcInputs into the C step's raw buffer (the checks and masking are in C)."""
        raw = native.raw
        sl = fill_raw(raw, native.layout, inputs.quaternion_world, inputs.velocity_world,
                      inputs.bearings_yaw, inputs.desired_bearings_yaw, inputs.slot_weights,
                      inputs.d_hat_m, inputs.velocity_desired_yaw, inputs.formation_velocity_yaw,
                      inputs.neighbour_velocities_yaw, inputs.yaw_rate_desired_rad_s)
        raw[sl["yaw_agreement"]] = yaw_agreement_parameters(inputs.yaw_agreement_rad,
                                                            inputs.yaw_agreement_gain)
        m, observed = self.config.observed_slots, inputs.observed
        raw[sl["obs_weights"]] = 0.0
        raw[sl["obs_velocities"]] = np.tile(raw[sl["v_f"]], m)
        if observed is not None and m > 0:
            self._fill_native_observed(raw, sl, m, observed)
        given = inputs.separation_velocities_yaw
        if given is None:  # the (15) velocities, as the C step packs them
            observers = raw[sl["obs_velocities"]].reshape(m, 3).copy()
            observers[raw[sl["obs_weights"]] <= 0] = raw[sl["v_f"]]
            given = np.concatenate([raw[sl["v_n"]], observers.reshape(-1)])
        raw[sl["sep_velocities"]] = np.asarray(given, float).reshape(-1)
        raw[sl["fov_flags"]] = (1.0 if inputs.fov_slots is None
                                else np.asarray(inputs.fov_slots, float).reshape(-1))

    @staticmethod
    def _fill_native_observed(raw: np.ndarray, sl: Mapping[str, slice], m: int,
                              observed: ObservedSlots) -> None:
        weights = np.asarray(observed.weights, float).reshape(-1)
        count = min(weights.size, m)
        directions = np.asarray(observed.directions_yaw, float).reshape(-1, 3)[:count]
        desired = np.asarray(observed.desired_yaw, float).reshape(-1, 3)[:count]
        d_hat = np.asarray(observed.d_hat_m, float).reshape(-1)[:count]
        if len(directions) < count or len(desired) < count or len(d_hat) < count:
            raise IndexError("fewer observed bearings than observed weights")
        start = sl["obs_weights"].start
        raw[start:start + count] = weights[:count]
        for name, values in (("obs_directions", directions), ("obs_desired", desired)):
            begin = sl[name].start
            raw[begin:begin + 3 * count] = values.reshape(-1)
        begin = sl["obs_d_hat"].start
        raw[begin:begin + count] = d_hat
        if observed.velocities_yaw is not None:
            velocities = np.asarray(observed.velocities_yaw, float).reshape(-1, 3)[:count]
            if len(velocities) < count:
                raise IndexError("fewer observed velocities than observed weights")
            begin = sl["obs_velocities"].start
            raw[begin:begin + 3 * count] = velocities.reshape(-1)

    def _step_settings(self) -> StepSettings:
        c, s = self.config, self.structure
        return StepSettings(
            input_lower=self.input_lower, input_upper=self.input_upper,
            hover_input=s.hover_input, control_period_s=c.control_period_s,
            interval_s=s.interval_s, horizon_s=s.horizon_s, time_budget_ms=c.time_budget_ms,
            sqp_iterations=c.sqp_iterations, cold_start_iterations=c.cold_start_iterations,
            hpipm_mode=c.hpipm_mode, hpipm_max_iterations=c.hpipm_max_iterations,
            hpipm_riccati=c.hpipm_riccati, qp_solver=c.qp_solver,
            weight_tail=self._weight_parameters)

    def _create_qp(self) -> ca.Function:
        sparsity = {"h": self.ocp.qp_data.sparsity_out("H"),
                    "a": self.ocp.qp_data.sparsity_out("A")}
        return ca.conic("nmpc_qp", "hpipm", sparsity, {
            **hpipm_structure(self.structure), "error_on_fail": False,
            "hpipm": {"mode": self.config.hpipm_mode,
                      "iter_max": self.config.hpipm_max_iterations}})

    def _cost_weight_parameters(self) -> np.ndarray:
        """The configured weights' tail of the parameter vector (checked against the layout)."""
        c, k, m = self.config, self.config.slots, self.config.observed_slots
        full = pack_parameters(
            k, m, initial_state=np.zeros(STATE_SIZE), bearings_yaw=np.zeros(3 * k),
            desired_bearings_yaw=np.zeros(3 * k), slot_sqrt_weights=np.zeros(k),
            d_hat_m=np.zeros(k), velocity_desired_yaw=np.zeros(3), yaw_rate_desired=0.0,
            neighbour_velocities_yaw=np.zeros(3 * k), observed_directions_yaw=np.zeros(3 * m),
            observed_desired_yaw=np.zeros(3 * m), observed_sqrt_weights=np.zeros(m),
            observed_d_hat_m=np.zeros(m), observed_velocities_yaw=np.zeros(3 * m),
            yaw_agreement=np.zeros(2),
            bearing_sqrt_weight=math.sqrt(c.bearing_weight),
            motion_sqrt_weights=np.sqrt(c.motion_weight * np.asarray(c.motion_q)),
            input_sqrt_weights=np.sqrt(np.asarray(c.input_weights)),
            yaw_agreement_sqrt_weight=math.sqrt(c.yaw_agreement_weight),
            **c.soft_parameters, separation_velocities_yaw=np.zeros(3 * (k + m)),
            fov_slot_flags=np.ones(k))
        sl = parameter_slices(k, m)
        return full[sl["bearing_sqrt_weight"].start: sl["separation_velocities_yaw"].start]

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.structure.horizon_steps
        inf_states = np.full((n + 1, STATE_SIZE), np.inf)
        lower = merge_variables(-inf_states, np.tile(self.input_lower, (n, 1)))
        upper = merge_variables(inf_states, np.tile(self.input_upper, (n, 1)))
        return lower, upper

    def _iterate(self, w: np.ndarray, parameters: np.ndarray, iterations: int
                 ) -> tuple[np.ndarray, bool, int]:
        """Gauss-Newton SQP with full steps; returns (w, success, iterations done)."""
        w_dm, p_dm = ca.DM(w), ca.DM(parameters)
        lower, upper = self._variable_lower_dm, self._variable_upper_dm
        if self._qp is None:
            with _quiet_stdout():
                self._qp = self._create_qp()
        for done in range(iterations):
            hessian, gradient, jac_c, c, _ = self._qp_data(w_dm, p_dm)
            step = self._qp(h=hessian, g=gradient, a=jac_c, lba=-c, uba=-c,
                            lbx=lower - w_dm, ubx=upper - w_dm)["x"]
            if not self._qp.stats()["success"]:
                return np.asarray(w_dm).ravel(), False, done
            w_dm = w_dm + step
        w_out = np.asarray(w_dm).ravel()
        return w_out, bool(np.all(np.isfinite(w_out))), iterations

    def _command(self, u: np.ndarray) -> ThrustRates:
        """The first input of a plan (within the bounds up to the QP's tolerance; clamped,
        like every command, by agent.command.CommandGate)."""
        return ThrustRates(float(u[0]), np.asarray(u[1:4], float).copy())

    def _hover_command(self) -> ThrustRates:
        return self._command(self.structure.hover_input)

    def _fallback(self, status: SolverStatus, psi0: float | None, start: float,
                  iterations: int = 0) -> NmpcResult:
        plan, period = self._plan, self.config.control_period_s
        horizon_left = self.structure.horizon_s - self.structure.interval_s
        if plan is not None and plan.age_s + period < horizon_left:
            delta_yaw = 0.0 if psi0 is None else float(wrap_angle(psi0 - plan.yaw_world_rad))
            self._plan = shift_plan(plan, period, delta_yaw, self.structure.interval_s)
            command = self._command(self._plan.inputs[0])
            positions = self._plan.states[:, 7:10].copy()
        else:
            self._plan = None
            status = SolverStatus.INVALID_INPUT if status is SolverStatus.INVALID_INPUT \
                else SolverStatus.FALLBACK_HOVER
            command = self._hover_command()
            positions = np.zeros((self.structure.horizon_steps + 1, 3))
        solve_ms = (time.perf_counter() - start) * 1e3
        return NmpcResult(command, status, iterations, solve_ms, math.inf, positions)


@dataclass(frozen=True)
class ReferenceResult:
    w: np.ndarray = field(repr=False)
    cost: float
    solve_ms: float
    success: bool
    iterations: int


class IpoptReference:
    """The same problem solved to convergence by ipopt (nlpsol), warm-started. With collision
    avoidance or the field-of-view constraint the slacks are explicit: variables [w; s],
    s >= 0, cost + penalty^T s, constraints h(w) + s >= 0 (the exact-penalty problem the
    native step linearises)."""

    def __init__(self, nmpc: BearingNmpc, tolerance: float = 1e-8, max_iter: int = 300) -> None:
        ocp = nmpc.ocp
        self.nmpc = nmpc
        count = nmpc.structure.constraint_count
        x, f, g = ocp.w, ocp.objective(ocp.w, ocp.p), ocp.constraints(ocp.w, ocp.p)
        self._slacks = 0
        lbg, ubg = np.zeros(count), np.zeros(count)
        if nmpc.config.soft_constraints:
            h, _, _, penalty = ocp.soft_constraints(ocp.w, ocp.p)
            self._slacks = h.numel()
            s = ca.SX.sym("s", self._slacks)
            x = ca.vertcat(ocp.w, s)
            f = f + ca.dot(penalty, s)
            g = ca.vertcat(g, h + s)
            lbg = np.concatenate([lbg, np.zeros(self._slacks)])
            ubg = np.concatenate([ubg, np.full(self._slacks, np.inf)])
        self._lbg, self._ubg = lbg, ubg
        self._lbx = np.concatenate([nmpc.variable_lower, np.zeros(self._slacks)])
        self._ubx = np.concatenate([nmpc.variable_upper, np.full(self._slacks, np.inf)])
        nlp = {"x": x, "p": ocp.p, "f": f, "g": g}
        self._solver = ca.nlpsol("nmpc_reference", "ipopt", nlp, {
            "print_time": False,
            "ipopt": {"print_level": 0, "tol": tolerance, "max_iter": max_iter,
                      "sb": "yes", "mu_strategy": "adaptive"}})

    def solve(self, parameters: np.ndarray, initial_guess: np.ndarray) -> ReferenceResult:
        """w* from the initial guess (slacks started at the guess's violation)."""
        start = time.perf_counter()
        x0 = initial_guess
        if self._slacks:
            h = np.asarray(self.nmpc.ocp.soft_constraints(initial_guess, parameters)[0]).ravel()
            x0 = np.concatenate([initial_guess, np.maximum(-h, 0.0)])
        solution = self._solver(x0=x0, p=parameters, lbg=self._lbg, ubg=self._ubg,
                                lbx=self._lbx, ubx=self._ubx)
        solve_ms = (time.perf_counter() - start) * 1e3
        stats = self._solver.stats()
        w = np.asarray(solution["x"]).ravel()[: self.nmpc.structure.variable_count]
        return ReferenceResult(w, float(solution["f"]), solve_ms, bool(stats["success"]),
                               int(stats["iter_count"]))


__all__ = [
    "BearingNmpc", "IpoptReference", "NmpcConfig", "NmpcInputs", "NmpcResult", "ObservedSlots",
    "Plan", "ReferenceResult", "INPUT_SIZE", "STATE_SIZE", "shift_plan", "yaw_frame_state",
]
