"""A centralised NMPC of the whole formation: the reference that separates formulation from solver.

One problem over every agent at once, solved to convergence by ipopt at every step: each
agent's model, weights and bounds are the decentralised NMPC's (agent/nmpc_model.py,
NmpcConfig), but the positions and yaws of all agents are known in one world frame and the
cost is the sum of every edge's bearing error (each edge counted once), so no agent has to
predict another (no (15), no d_hat). Flown in closed loop on the NMPC's own model (RK4, no
noise, no inner loop), re-planned every `replan_s`: an idealised reference, not a controller
to fly. docs/math.md ("Why the paper's NMPC gets stuck") uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from agent.nmpc import NmpcConfig
from agent.nmpc_model import INPUT_SIZE, STATE_SIZE, predicted_bearing_symbolic, rk4_symbolic
from formation.bearings import edge_bearings
from formation.metrics import normalized_bearing_error
from formation.quaternion import quat_from_euler, yaw_from_quaternion
from formation.spec import FormationSpec
from formation.vehicle import VehicleParams


@dataclass(frozen=True)
class CentralisedResult:
    times_s: np.ndarray
    errors: np.ndarray
    """Normalised bearing error of the formation at each re-plan."""
    positions: np.ndarray
    """(n, 3) at the end."""


class CentralisedNmpc:
    """min over all agents' (x, u) of sum_edges q_beta ||beta_d - beta||^2 + motion + input."""

    def __init__(self, spec: FormationSpec, config: NmpcConfig | None = None,
                 params: VehicleParams | None = None) -> None:
        self.spec, self.config = spec, config or NmpcConfig()
        self.params = params or VehicleParams()
        c, n = self.config, spec.n
        steps, dt = c.horizon_steps, c.horizon_s / c.horizon_steps
        self.steps, self.dt = steps, dt
        opti = ca.Opti()
        x = [opti.variable(STATE_SIZE, steps + 1) for _ in range(n)]
        u = [opti.variable(INPUT_SIZE, steps) for _ in range(n)]
        x0 = opti.parameter(STATE_SIZE, n)
        lower, upper = c.input_bounds(self.params)
        hover = np.array([self.params.mass_kg * 9.81, 0.0, 0.0, 0.0])
        desired = spec.desired_bearings()
        cost = 0
        for i in range(n):
            opti.subject_to(x[i][:, 0] == x0[:, i])
            for k in range(steps):
                opti.subject_to(x[i][:, k + 1] == rk4_symbolic(
                    x[i][:, k], u[i][:, k], dt, self.params.mass_kg, c.rk4_substeps))
                opti.subject_to(opti.bounded(lower, u[i][:, k], upper))
                cost += ca.sumsqr(np.sqrt(c.input_weights) * (u[i][:, k] - hover))
            yaw0 = ca.atan2(2 * (x0[0, i] * x0[3, i] + x0[1, i] * x0[2, i]),
                            1 - 2 * (x0[2, i] ** 2 + x0[3, i] ** 2))
            for k in range(1, steps + 1):
                q = x[i][0:4, k]
                yaw = ca.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
                motion = ca.vertcat(x[i][4:7, k], yaw - yaw0)
                cost += c.motion_weight * ca.sumsqr(np.sqrt(c.motion_q) * motion)
        for e, (i, j) in enumerate(spec.edges):
            for k in range(1, steps + 1):
                beta = predicted_bearing_symbolic(x[i][:, k], x[j][7:10, k], 1.0, ca.DM.zeros(3),
                                                  0.0, 1e-3)
                cost += c.bearing_weight * ca.sumsqr(desired[e] - beta)
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 0, "sb": "yes", "tol": 1e-6, "max_iter": 200})
        self._opti, self._x, self._u, self._x0 = opti, x, u, x0

    def fly(self, positions: np.ndarray, yaws_rad: np.ndarray, duration_s: float = 10.0,
            replan_s: float = 0.1) -> CentralisedResult:
        """Closed loop on the model from hover at the given poses."""
        n, opti = self.spec.n, self._opti
        states = np.zeros((STATE_SIZE, n))
        for i in range(n):
            states[0:4, i] = quat_from_euler(0.0, 0.0, float(yaws_rad[i]))
            states[7:10, i] = positions[i]
        simulate = _model_step(self.params.mass_kg, replan_s, self.config.rk4_substeps)
        times, errors = [0.0], [self._error(states)]
        hover = np.array([self.params.mass_kg * 9.81, 0.0, 0.0, 0.0])
        for i in range(n):
            opti.set_initial(self._u[i], np.tile(hover[:, None], (1, self.steps)))
            opti.set_initial(self._x[i], np.tile(states[:, i:i + 1], (1, self.steps + 1)))
        for k in range(1, int(round(duration_s / replan_s)) + 1):
            opti.set_value(self._x0, states)
            solution = opti.solve_limited()  # the best iterate, also past max_iter
            first = [np.asarray(solution.value(self._u[i]))[:, 0] for i in range(n)]
            for i in range(n):
                opti.set_initial(self._x[i], solution.value(self._x[i]))
                opti.set_initial(self._u[i], solution.value(self._u[i]))
                states[:, i] = np.asarray(simulate(states[:, i], first[i])).ravel()
                states[0:4, i] /= np.linalg.norm(states[0:4, i])
            times.append(k * replan_s)
            errors.append(self._error(states))
        return CentralisedResult(np.array(times), np.array(errors), states[7:10].T.copy())

    def _error(self, states: np.ndarray) -> float:
        yaws = np.array([float(yaw_from_quaternion(states[0:4, i])) for i in range(self.spec.n)])
        bearings = edge_bearings(states[7:10].T, yaws, self.spec.edges)
        return normalized_bearing_error(bearings, self.spec.desired_bearings())


def _model_step(mass_kg: float, dt: float, substeps: int) -> ca.Function:
    x, u = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("u", INPUT_SIZE)
    return ca.Function("model_step", [x, u], [rk4_symbolic(x, u, dt, mass_kg, 10 * substeps)])
