"""Symbolic model and Gauss-Newton objective of the bearing NMPC (paper section IV, (13)-(20)).

Everything is expressed in the agent's yaw frame at solve time t0 (Rz(-psi0) applied to the
world attitude and velocity, p(0) = 0).

- State x = [q (4), v (3), p (3)]; input u = [f (N), w (3, rad/s, body)].
- Dynamics (1)-(3): p' = v, v' = (f/m) R(q) e3 + g, q' = 1/2 q (x) [0, w].
- Discretisation: multiple shooting, `rk4_substeps` RK4 steps per interval (default 1:
  dt = 0.1 s is well inside RK4's accuracy for these attitude dynamics).
- Neighbour prediction (15): p_j(t) = beta_ij(t0) d_hat_j + v_j t, v_j the velocity the
  formation's trivial motion gives neighbour j (v_F under a pure translation, as (15); with a
  rotation or scaling rate each neighbour's own, docs/math.md item 14).
- Predicted bearing: beta_j(t) = Rz(psi(t))^T (p_j(t) - p(t)) / ||p_j(t) - p(t)||, with psi(t)
  the yaw (8) of the predicted quaternion relative to the t0 yaw frame. The camera measures
  in the *current* yaw frame, so the agent's own yaw change over the horizon rotates the
  predicted bearing; this is what lets the objective steer yaw.
- Objective (16)-(19) as a sum of squared residuals, for nodes n = 1..Np:
  sqrt(q_beta w_k) (beta_d_k - beta_k(n)) and sqrt(w Q_M) ([v_d; psi_rate_d t_n] - [v; psi]),
  plus sqrt(R) (u_n - u_hover) for n = 0..Np-1.
- Observed bearings (a departure from the paper, docs/math.md): up to `observed_slots`
  bearings beta_ki that in-neighbours k measure of this agent, as the rigidity baseline (10)
  uses them. Observer k is predicted like a neighbour (15): p_k(t) = -o_k d_hat + v_k t, with
  o_k = Rz(psi_k - psi_i) beta_ki the unit vector from k to i in i's yaw frame at t0. The
  residual sqrt(q_beta w_k) (Rz(psi_F' t) o_d_k - (p(t) - p_k(t)) / ||p(t) - p_k(t)||)
  compares it with the desired o_d_k = Rz(psi_k - psi_i) beta_d_ki, turned by the formation's
  yaw rate as k's own yaw frame turns. Agent i's own yaw does not enter (k measures in k's
  frame). With every agent's in- and out-edges in its cost, each agent descends the same
  total bearing cost, and the decentralised problem is a potential game.
- Yaw agreement (a departure, docs/math.md item 19): sqrt(w_a) (1 - cos(e + psi_F' t -
  psi(t))), e the yaw change that would give the agent its desired yaw relative to its
  parent in a spanning tree of the graph; zero at the desired formation.

- Separation (issue 19, off by default, docs/math.md): per node n = 1..Np and per used slot
  (own and observed), h = ||p_j(t_n) - p(t_n)|| - d_min with the same neighbour prediction
  (15), kept >= -s by a slack s >= 0 that costs separation_penalty * s (an exact L1
  penalty: always feasible, and exact where the penalty exceeds the constraint's
  multiplier).
  The separation's neighbour prediction takes its own velocities
  (separation_velocities_yaw, own then observed slots): by default (15)'s, or each
  neighbour's measured velocity where the agent has one.
- Field of view (issue 19, off by default): per node and used own slot whose
  fov_slot_flags entry is > 0, the predicted bearing in the body frame keeps the camera
  cone, x_b(q(t_n))^T (p_j - p) / ||p_j - p|| - cos(fov / 2) >= -s, s >= 0 at
  fov_penalty * s (x_b: body +x in the t0 yaw frame). A used slot with flag 0 carries the
  separation entry only (a guarded agent that is no neighbour, docs/math.md item 17).
- Tilt (off by default, docs/math.md): per node, the quaternion's (q_x, q_y) inside a
  regular 12-gon inscribed in the disc of radius sin(tilt_max / 2) (tilt: the angle between
  the body z axis and the vertical), each face h = sin(tilt_max / 2) cos(pi / 12) -
  n^T (q_x, q_y) >= -s, s >= 0 at tilt_penalty * s.
- `soft_constraints` gives every such h (separation entries first, then field of view,
  then tilt, each node-major), its gradient with respect to x_n, which entries are in use and their
  penalties; the QP solvers take them as soft linear constraints on each stage's state.

Decision variables are ordered [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N] and
constraints [gap_0, x_0 - x0, gap_1, ..., gap_{N-1}] with gap_k = F(x_k, u_k) - x_{k+1}: the
stage layout the CasADi HPIPM interface expects (ng = [10, 0, ...]).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeAlias

import casadi as ca
import numpy as np

from formation.vehicle import GRAVITY_M_S2

STATE_SIZE = 10
INPUT_SIZE = 4
MOTION_RESIDUALS = 4
"""[v_x, v_y, v_z, psi] of e_M (18)-(19)."""


@dataclass(frozen=True)
class OcpStructure:
    """What fixes the shape of the optimal control problem (and the compiled code)."""

    horizon_steps: int = 15
    horizon_s: float = 1.5
    slots: int = 4
    observed_slots: int = 4
    """Slots for bearings that in-neighbours measure of this agent (0: the paper's problem)."""
    mass_kg: float = 1.0
    rk4_substeps: int = 1
    bearing_softening_m: float = 1e-3
    """Added in quadrature to ||p_j - p|| so the bearing stays smooth at zero distance."""
    hessian_regularisation: float = 1e-8
    """Added to the Gauss-Newton Hessian's diagonal (keeps the QP strictly convex)."""

    @property
    def interval_s(self) -> float:
        return self.horizon_s / self.horizon_steps

    @property
    def variable_count(self) -> int:
        return (self.horizon_steps + 1) * STATE_SIZE + self.horizon_steps * INPUT_SIZE

    @property
    def constraint_count(self) -> int:
        return (self.horizon_steps + 1) * STATE_SIZE

    @property
    def hover_input(self) -> np.ndarray:
        return np.array([self.mass_kg * GRAVITY_M_S2, 0.0, 0.0, 0.0])

    @property
    def node_times_s(self) -> np.ndarray:
        return np.arange(self.horizon_steps + 1) * self.interval_s


def parameter_sizes(slots: int, observed_slots: int = 0) -> dict[str, int]:
    """Run-time parameters of the problem, in the order of the parameter vector."""
    return {
        "initial_state": STATE_SIZE,
        "bearings_yaw": 3 * slots,
        "desired_bearings_yaw": 3 * slots,
        "slot_sqrt_weights": slots,
        "d_hat_m": slots,
        "velocity_desired_yaw": 3,
        "yaw_rate_desired": 1,
        "neighbour_velocities_yaw": 3 * slots,
        "observed_directions_yaw": 3 * observed_slots,
        "observed_desired_yaw": 3 * observed_slots,
        "observed_sqrt_weights": observed_slots,
        "observed_d_hat_m": observed_slots,
        "observed_velocities_yaw": 3 * observed_slots,
        "yaw_agreement": 2,
        "bearing_sqrt_weight": 1,
        "motion_sqrt_weights": MOTION_RESIDUALS,
        "input_sqrt_weights": INPUT_SIZE,
        "yaw_agreement_sqrt_weight": 1,
        "separation_min_m": 1,
        "separation_penalty": 1,
        "fov_cos_half": 1,
        "fov_penalty": 1,
        "tilt_sin_half": 1,
        "tilt_penalty": 1,
        "separation_velocities_yaw": 3 * (slots + observed_slots),
        "fov_slot_flags": slots,
    }


def parameter_slices(slots: int, observed_slots: int = 0) -> dict[str, slice]:
    slices, offset = {}, 0
    for name, size in parameter_sizes(slots, observed_slots).items():
        slices[name] = slice(offset, offset + size)
        offset += size
    return slices


def pack_parameters(slots: int, observed_slots: int = 0, **values: np.ndarray | float
                    ) -> np.ndarray:
    """Stack named parameter values (see parameter_sizes) into the parameter vector."""
    sizes = parameter_sizes(slots, observed_slots)
    missing = set(sizes) - set(values)
    if missing:
        raise ValueError(f"missing parameters: {sorted(missing)}")
    parts = []
    for name, size in sizes.items():
        part = np.asarray(values[name], float).reshape(-1)
        if part.size != size:
            raise ValueError(f"parameter {name}: expected {size} values, got {part.size}")
        parts.append(part)
    return np.concatenate(parts)


def split_variables(w: np.ndarray, horizon_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Decision vector -> (states (N+1, 10), inputs (N, 4))."""
    w = np.asarray(w, float).reshape(-1)
    stage = STATE_SIZE + INPUT_SIZE
    body = w[: horizon_steps * stage].reshape(horizon_steps, stage)
    states = np.vstack([body[:, :STATE_SIZE], w[horizon_steps * stage:][None, :]])
    return states, body[:, STATE_SIZE:].copy()


def merge_variables(states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    body = np.hstack([np.asarray(states, float)[:-1], np.asarray(inputs, float)])
    return np.concatenate([body.reshape(-1), np.asarray(states, float)[-1]])


# ----------------------------------------------------------------------------- symbolic

Symbolic: TypeAlias = Any
"""A CasADi expression, SX (the agents' compiled functions) or MX (campaign/centralised.py's
Opti problem): the functions below build either, and CasADi's stubs type neither as the other
(nor their mixes with DM and floats)."""

def _quat_multiply(a: Symbolic, b: Symbolic) -> Symbolic:
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _yaw_terms(q: Symbolic) -> tuple[Symbolic, Symbolic]:
    """(cos-like, sin-like) arguments of (8): psi = atan2(sin_like, cos_like)."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return 1 - 2 * (qy**2 + qz**2), 2 * (qw * qz + qx * qy)


def yaw_symbolic(q: Symbolic) -> Symbolic:
    cos_like, sin_like = _yaw_terms(q)
    return ca.atan2(sin_like, cos_like)


def dynamics_symbolic(x: Symbolic, u: Symbolic, mass_kg: float) -> Symbolic:
    q, v = x[0:4], x[4:7]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    thrust_axis = ca.vertcat(2 * (qw * qy + qx * qz), 2 * (qy * qz - qw * qx),
                             1 - 2 * (qx**2 + qy**2))
    q_dot = 0.5 * _quat_multiply(q, ca.vertcat(0, u[1], u[2], u[3]))
    v_dot = u[0] / mass_kg * thrust_axis - ca.vertcat(0, 0, GRAVITY_M_S2)
    return ca.vertcat(q_dot, v_dot, v)


def rk4_symbolic(x: Symbolic, u: Symbolic, dt: Symbolic, mass_kg: float,
                 substeps: int) -> Symbolic:
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics_symbolic(x, u, mass_kg)
        k2 = dynamics_symbolic(x + h / 2 * k1, u, mass_kg)
        k3 = dynamics_symbolic(x + h / 2 * k2, u, mass_kg)
        k4 = dynamics_symbolic(x + h * k3, u, mass_kg)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def predicted_bearing_symbolic(x: Symbolic, bearing0: Symbolic, d_hat: Symbolic,
                               formation_velocity: Symbolic, t: Symbolic,
                               softening_m: float) -> Symbolic:
    """beta_j(t) in the agent's yaw frame at time t, from the t0-yaw-frame state x(t)."""
    neighbour_position = bearing0 * d_hat + formation_velocity * t
    delta = neighbour_position - x[7:10]
    distance = ca.sqrt(ca.sumsqr(delta) + softening_m**2)
    cos_like, sin_like = _yaw_terms(x[0:4])
    scale = ca.sqrt(cos_like**2 + sin_like**2 + 1e-12)
    c, s = cos_like / scale, sin_like / scale
    rotated = ca.vertcat(c * delta[0] + s * delta[1], -s * delta[0] + c * delta[1], delta[2])
    return rotated / distance


def observed_bearing_residual_symbolic(x: Symbolic, direction0: Symbolic, desired: Symbolic,
                                       d_hat: Symbolic, formation_velocity: Symbolic,
                                       yaw_rate: Symbolic, t: Symbolic,
                                       softening_m: float) -> Symbolic:
    """Desired minus predicted unit vector from an observer k to this agent, in i's t0 frame."""
    observer_position = -direction0 * d_hat + formation_velocity * t
    delta = x[7:10] - observer_position
    distance = ca.sqrt(ca.sumsqr(delta) + softening_m**2)
    c, s = ca.cos(yaw_rate * t), ca.sin(yaw_rate * t)
    turned = ca.vertcat(c * desired[0] - s * desired[1], s * desired[0] + c * desired[1],
                        desired[2])
    return turned - delta / distance


def yaw_agreement_residual_symbolic(x: Symbolic, agreement: Symbolic, sqrt_weight: Symbolic,
                                    yaw_rate: Symbolic, t: Symbolic) -> Symbolic:
    """sqrt(w) a (1 - cos(offset + psi_F' t - psi(t))), agreement = [offset, a].

    The yaw (t0 frame) the agent's parent in the formation's yaw tree asks for (docs/math.md
    item 19), turned by the formation's yaw rate; a = 0 switches it off. Its square,
    4 w sin^4(e / 2), is flat near e = 0 (measurement noise in the relative yaw barely
    moves a converged formation) and steep at a ring's twist (e = 2 pi / n per edge).
    Computed as l (1 - cos e), l = ||(cos-like, sin-like)|| of (8): 1 when level, 0 when
    the body x axis is vertical, where yaw is undefined; so the gradient stays bounded at
    any attitude (the normalised form's grows as 1 / l and flipped vehicles in tests).
    """
    target = agreement[0] + yaw_rate * t
    cos_like, sin_like = _yaw_terms(x[0:4])
    level = ca.sqrt(cos_like**2 + sin_like**2 + 1e-6)
    return sqrt_weight * agreement[1] * (level - ca.cos(target) * cos_like
                                         - ca.sin(target) * sin_like)


SOFT_UNUSED = 1e3
"""h of a soft-constraint entry not in use (its slot is empty, or the constraint is off)."""


def separation_symbolic(x: Symbolic, other_position: Symbolic, d_min: Symbolic,
                        softening_m: float) -> Symbolic:
    """||other - p|| - d_min (softened at zero distance)."""
    delta = x[7:10] - other_position
    return ca.sqrt(ca.sumsqr(delta) + softening_m**2) - d_min


def field_of_view_symbolic(x: Symbolic, other_position: Symbolic, cos_half: Symbolic,
                           softening_m: float) -> Symbolic:
    """x_b^T (other - p) / ||other - p|| - cos(fov / 2): >= 0 inside the camera cone."""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    body_x = ca.vertcat(1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qw * qz),
                        2 * (qx * qz - qw * qy))
    delta = other_position - x[7:10]
    return ca.dot(body_x, delta) / ca.sqrt(ca.sumsqr(delta) + softening_m**2) - cos_half


TILT_FACES = 12
"""Faces of the tilt bound's polygon in the quaternion's (q_x, q_y) plane."""


def tilt_faces_symbolic(x: Symbolic, sin_half: Symbolic) -> list[Symbolic]:
    """r cos(pi / F) - n_k^T (q_x, q_y), r = sin(tilt_max / 2), for the F = TILT_FACES
    outward normals n_k: all >= 0 inside the regular polygon inscribed in the disc
    q_x^2 + q_y^2 <= r^2, the unit quaternions tilted (body z from vertical) by at most
    tilt_max whatever their yaw (the corners are on the disc, the faces 3.4 % inside it).
    Linear in q, unlike 1 - 2 (q_x^2 + q_y^2) - cos(tilt_max), whose gradient vanishes at
    hover and whose curvature the Gauss-Newton Hessian lacks (the SQP drifted, docs/math.md)."""
    angles = 2 * np.pi * np.arange(TILT_FACES) / TILT_FACES
    face = sin_half * math.cos(math.pi / TILT_FACES)
    return [face - (math.cos(a) * x[1] + math.sin(a) * x[2]) for a in angles]


def _soft_entry(h: Symbolic, x: Symbolic, used: Symbolic, penalty: Symbolic
                ) -> tuple[Symbolic, Symbolic, Symbolic, Symbolic]:
    """(h, dh/dx, used, penalty) of one entry; an unused one is SOFT_UNUSED, flat, free."""
    gradient = ca.jacobian(h, x).T
    return (ca.if_else(used, h, SOFT_UNUSED), ca.if_else(used, gradient, ca.DM.zeros(x.numel())),
            used, ca.if_else(used, penalty, 0.0))


def predicted_bearing_function(softening_m: float = 1e-3) -> ca.Function:
    """CasADi function (x, bearing0, d_hat, v_F, t) -> beta (3,), for tests and tools."""
    x, b0, vf = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("bearing0", 3), ca.SX.sym("v_F", 3)
    d_hat, t = ca.SX.sym("d_hat"), ca.SX.sym("t")
    beta = predicted_bearing_symbolic(x, b0, d_hat, vf, t, softening_m)
    return ca.Function("predicted_bearing", [x, b0, d_hat, vf, t], [beta],
                       ["x", "bearing0", "d_hat", "v_F", "t"], ["beta"])


def rk4_step_function(mass_kg: float, substeps: int = 1) -> ca.Function:
    """CasADi function (x, u, dt) -> x(t + dt): the model as a simulator."""
    x, u, dt = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE), ca.SX.sym("dt")
    return ca.Function("rk4_step", [x, u, dt], [rk4_symbolic(x, u, dt, mass_kg, substeps)],
                       ["x", "u", "dt"], ["x_next"])


@dataclass(frozen=True)
class OcpFunctions:
    """The problem as CasADi functions of (w, p); `qp_data` gives one Gauss-Newton QP."""

    structure: OcpStructure
    residuals: ca.Function
    """(w, p) -> r; the cost is r^T r."""
    constraints: ca.Function
    """(w, p) -> c; feasible when c = 0."""
    objective: ca.Function
    """(w, p) -> r^T r."""
    qp_data: ca.Function
    """(w, p) -> (H, g, A, c, cost): min 1/2 dw^T H dw + g^T dw, s.t. c + A dw = 0."""
    rollout: ca.Function
    """(x0, U (4, N)) -> X (10, N) after each interval."""
    soft_constraints: ca.Function
    """(w, p) -> (h, G (10, count), used, penalty), count = Np (K + M) separation entries
    (node-major, own then observed slots), then Np K field-of-view entries, then Np
    TILT_FACES tilt entries: h + G^T dx_n + s >= 0, s >= 0 at penalty * s linearises each
    at its node n."""
    separation_count: int
    """How many of the entries are separation entries (then field of view, then tilt)."""
    w: ca.SX
    p: ca.SX


def build_ocp(structure: OcpStructure) -> OcpFunctions:
    s = structure
    n_steps, slots = s.horizon_steps, s.slots
    w = ca.SX.sym("w", s.variable_count)
    observed = s.observed_slots
    p = ca.SX.sym("p", sum(parameter_sizes(slots, observed).values()))
    par = {name: p[sl] for name, sl in parameter_slices(slots, observed).items()}
    stage = STATE_SIZE + INPUT_SIZE
    states = [w[k * stage: k * stage + STATE_SIZE] for k in range(n_steps + 1)]
    inputs = [w[k * stage + STATE_SIZE: (k + 1) * stage] for k in range(n_steps)]
    hover = ca.DM(s.hover_input)

    x_sym, u_sym = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE)
    step = ca.Function("F", [x_sym, u_sym],
                       [rk4_symbolic(x_sym, u_sym, s.interval_s, s.mass_kg, s.rk4_substeps)])

    constraints = []
    for k in range(n_steps):
        constraints.append(step(states[k], inputs[k]) - states[k + 1])
        if k == 0:
            constraints.append(states[0] - par["initial_state"])

    soft = _soft_constraints(par, states, s)
    residuals = []
    for n in range(1, n_steps + 1):
        t = n * s.interval_s
        x = states[n]
        for j in range(slots):
            beta = predicted_bearing_symbolic(
                x, par["bearings_yaw"][3 * j: 3 * j + 3], par["d_hat_m"][j],
                par["neighbour_velocities_yaw"][3 * j: 3 * j + 3], t, s.bearing_softening_m)
            weight = par["bearing_sqrt_weight"] * par["slot_sqrt_weights"][j]
            residuals.append(weight * (par["desired_bearings_yaw"][3 * j: 3 * j + 3] - beta))
        for k in range(observed):
            weight = par["bearing_sqrt_weight"] * par["observed_sqrt_weights"][k]
            residuals.append(weight * observed_bearing_residual_symbolic(
                x, par["observed_directions_yaw"][3 * k: 3 * k + 3],
                par["observed_desired_yaw"][3 * k: 3 * k + 3], par["observed_d_hat_m"][k],
                par["observed_velocities_yaw"][3 * k: 3 * k + 3], par["yaw_rate_desired"], t,
                s.bearing_softening_m))
        residuals.append(yaw_agreement_residual_symbolic(
            x, par["yaw_agreement"], par["yaw_agreement_sqrt_weight"], par["yaw_rate_desired"], t))
        motion_desired = ca.vertcat(par["velocity_desired_yaw"], par["yaw_rate_desired"] * t)
        motion = ca.vertcat(x[4:7], yaw_symbolic(x[0:4]))
        residuals.append(par["motion_sqrt_weights"] * (motion_desired - motion))
        residuals.append(par["input_sqrt_weights"] * (inputs[n - 1] - hover))

    r, c = ca.vertcat(*residuals), ca.vertcat(*constraints)
    jac_r = ca.jacobian(r, w)
    hessian = 2 * ca.mtimes(jac_r.T, jac_r) + s.hessian_regularisation * ca.SX.eye(w.numel())
    gradient = 2 * ca.mtimes(jac_r.T, r)
    cost = ca.sumsqr(r)

    x0, u_all = ca.SX.sym("x0", STATE_SIZE), ca.SX.sym("U", INPUT_SIZE, n_steps)
    return OcpFunctions(
        structure=s,
        residuals=ca.Function("nmpc_residuals", [w, p], [r], ["w", "p"], ["r"]),
        constraints=ca.Function("nmpc_constraints", [w, p], [c], ["w", "p"], ["c"]),
        objective=ca.Function("nmpc_objective", [w, p], [cost], ["w", "p"], ["cost"]),
        qp_data=ca.Function("nmpc_qp_data", [w, p],
                            [hessian, gradient, ca.jacobian(c, w), c, cost],
                            ["w", "p"], ["H", "g", "A", "c", "cost"]),
        rollout=ca.Function("nmpc_rollout", [x0, u_all],
                            [step.mapaccum("F_acc", n_steps)(x0, u_all)], ["x0", "U"], ["X"]),
        soft_constraints=ca.Function(
            "nmpc_soft", [w, p], [ca.vertcat(*[e[0] for e in soft]),
                                  ca.horzcat(*[e[1] for e in soft]),
                                  ca.vertcat(*[e[2] for e in soft]),
                                  ca.vertcat(*[e[3] for e in soft])],
            ["w", "p"], ["h", "G", "used", "penalty"]),
        separation_count=n_steps * (slots + observed),
        w=w,
        p=p,
    )


def _soft_constraints(par: dict[str, Symbolic], states: list[Symbolic], s: OcpStructure
                      ) -> list[tuple[Symbolic, Symbolic, Symbolic, Symbolic]]:
    """Separation entries (every node, own and observed slots), then field-of-view ones (own
    slots; in use where the slot is and its fov_slot_flags entry is > 0), then TILT_FACES
    tilt entries per node."""
    separation_on = ca.logic_and(par["separation_penalty"] > 0, par["separation_min_m"] > 0)
    fov_on = par["fov_penalty"] > 0
    tilt_on = par["tilt_penalty"] > 0
    entries, fov_entries, tilt_entries = [], [], []
    for n in range(1, s.horizon_steps + 1):
        x = states[n]
        t = n * s.interval_s
        positions = _neighbour_positions(par, s.slots, s.observed_slots, t)
        moving = _neighbour_positions(par, s.slots, s.observed_slots, t,
                                      par["separation_velocities_yaw"])
        for position, weight in moving:
            h = separation_symbolic(x, position, par["separation_min_m"], s.bearing_softening_m)
            entries.append(_soft_entry(h, x, ca.logic_and(separation_on, weight > 0),
                                       par["separation_penalty"]))
        for j, (position, weight) in enumerate(positions[: s.slots]):
            h = field_of_view_symbolic(x, position, par["fov_cos_half"], s.bearing_softening_m)
            kept = ca.logic_and(weight > 0, par["fov_slot_flags"][j] > 0)
            fov_entries.append(_soft_entry(h, x, ca.logic_and(fov_on, kept),
                                           par["fov_penalty"]))
        tilt_entries += [_soft_entry(h, x, tilt_on, par["tilt_penalty"])
                         for h in tilt_faces_symbolic(x, par["tilt_sin_half"])]
    return entries + fov_entries + tilt_entries


def _neighbour_positions(par: dict[str, Symbolic], slots: int, observed: int, t: float,
                         velocities: Symbolic | None = None
                         ) -> list[tuple[Symbolic, Symbolic]]:
    """(predicted position (15), slot weight) of every own and observed slot at time t;
    `velocities` (3 (K + M), own then observed): instead of (15)'s."""
    out = []
    for j in range(slots):
        velocity = (par["neighbour_velocities_yaw"][3 * j: 3 * j + 3] if velocities is None
                    else velocities[3 * j: 3 * j + 3])
        out.append((par["bearings_yaw"][3 * j: 3 * j + 3] * par["d_hat_m"][j] + velocity * t,
                    par["slot_sqrt_weights"][j]))
    for k in range(observed):
        velocity = (par["observed_velocities_yaw"][3 * k: 3 * k + 3] if velocities is None
                    else velocities[3 * (slots + k): 3 * (slots + k) + 3])
        out.append((-par["observed_directions_yaw"][3 * k: 3 * k + 3]
                    * par["observed_d_hat_m"][k] + velocity * t,
                    par["observed_sqrt_weights"][k]))
    return out


def hpipm_structure(structure: OcpStructure) -> dict:
    """The `N`, `nx`, `nu`, `ng` options of CasADi's hpipm conic for this layout."""
    n = structure.horizon_steps
    return {
        "N": n,
        "nx": [STATE_SIZE] * (n + 1),
        "nu": [INPUT_SIZE] * n + [0],
        "ng": [STATE_SIZE] + [0] * n,
    }
