"""Rigid-body quadrotor dynamics (1)-(5) with first-order motors, RK4, N vehicles at once.

The state of all vehicles is one (n, 17) array, one row per vehicle:

    columns 0:3   p      position, world ENU (m)
            3:6   v      velocity, world ENU (m/s)
            6:10  q      attitude [qw, qx, qy, qz], body FLU -> world
            10:13 w      body rates, FLU (rad/s)
            13:17 Omega  rotor speeds 1..4 (rad/s), order and spins in simulator/mixer.py

Dynamics, for rotor speed commands Omega_cmd held over a step:

    p' = v
    v' = (f / m) R(q) e3 + g                         (2), f = kt sum Omega_p^2
    q' = 1/2 q (x) [0, w]                            (3), body-rate form
    w' = I^-1 (tau - w x I w)                        (4), tau from the mixer (5)
    Omega' = motor_gain (Omega_cmd - Omega)          first-order motors

Motors: the response is linear in Omega, so a clipped command keeps Omega inside
[rotor_speed_min, rotor_speed_max]; the step clips anyway. The quaternion is renormalised
after every step. The step is vectorised over vehicles: no Python loop per vehicle.
"""

from __future__ import annotations

import numpy as np

from formation.vehicle import GRAVITY_M_S2, VehicleParams
from simulator.mixer import mixer_matrix

STATE_SIZE = 17
P, V, Q, W, OMEGA = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)


# Augmented row per vehicle: [state (17), Omega_cmd (4), 1]. Every term of the dynamics is
# then a coefficient times a product of two entries of that row, except the thrust vector,
# which is (f / m) times the third column of R(q).
AUG = STATE_SIZE + 5
_CMD, _ONE = STATE_SIZE, STATE_SIZE + 4
_F_M, _R_E3 = STATE_SIZE, slice(STATE_SIZE + 1, STATE_SIZE + 4)


def _coefficients(params: VehicleParams) -> np.ndarray:
    """C (AUG*AUG, 21): [d(state)/dt, f/m, R(q) e3 - g e3 term excluded] = (x x^T).flat @ C."""
    c = np.zeros((AUG, AUG, STATE_SIZE + 4))
    gamma = mixer_matrix(params)
    inertia = np.array(params.inertia_kg_m2, float)
    ix, iy, iz = inertia
    qw, qx, qy, qz = range(6, 10)
    wx, wy, wz = range(10, 13)
    for i in range(3):
        c[3 + i, _ONE, i] = 1.0                                    # p' = v
    c[_ONE, _ONE, 5] = -GRAVITY_M_S2                               # gravity
    for p in range(4):
        c[13 + p, 13 + p, _F_M] = gamma[0, p] / params.mass_kg     # f / m
        for k in range(3):                                         # I^-1 tau
            c[13 + p, 13 + p, 10 + k] = gamma[1 + k, p] / inertia[k]
        c[_CMD + p, _ONE, 13 + p] = params.motor_gain_1_s           # motors
        c[13 + p, _ONE, 13 + p] = -params.motor_gain_1_s
    r = STATE_SIZE + 1                                             # R(q) e3
    c[qw, qy, r] = c[qx, qz, r] = 2.0
    c[qy, qz, r + 1], c[qw, qx, r + 1] = 2.0, -2.0
    c[_ONE, _ONE, r + 2], c[qx, qx, r + 2], c[qy, qy, r + 2] = 1.0, -2.0, -2.0
    for a, b, out, k in [                                          # q' = 1/2 q (x) [0, w]
        (qx, wx, qw, -1), (qy, wy, qw, -1), (qz, wz, qw, -1),
        (qw, wx, qx, 1), (qy, wz, qx, 1), (qz, wy, qx, -1),
        (qw, wy, qy, 1), (qx, wz, qy, -1), (qz, wx, qy, 1),
        (qw, wz, qz, 1), (qx, wy, qz, 1), (qy, wx, qz, -1),
    ]:
        c[a, b, out] = 0.5 * k
    c[wy, wz, 10] = (iy - iz) / ix                                 # -I^-1 (w x I w)
    c[wz, wx, 11] = (iz - ix) / iy
    c[wx, wy, 12] = (ix - iy) / iz
    return c.reshape(AUG * AUG, STATE_SIZE + 4)


class QuadrotorPhysics:
    """RK4 integrator of (1)-(5) for n vehicles; owns the (n, 17) `state` array.

    Each derivative costs an outer product of the augmented row and one matrix product with
    constant coefficients, so a step is about thirty numpy calls whatever n is.
    """

    def __init__(self, params: VehicleParams, n: int) -> None:
        self.params = params
        self.n = n
        self._coeff = _coefficients(params)
        self._aug = [np.zeros((n, AUG)) for _ in range(2)]
        for aug in self._aug:
            aug[:, _ONE] = 1.0
        self.state = self._aug[0][:, :STATE_SIZE]
        self._k = [np.zeros((n, STATE_SIZE + 4)) for _ in range(4)]
        self._outer = np.zeros((n, AUG, AUG))
        self._omega_lo = params.rotor_speed_min_rad_s
        self._omega_hi = params.rotor_speed_max_rad_s

    @property
    def rotor_commands_rad_s(self) -> np.ndarray:
        return self._aug[0][:, _CMD:_ONE]

    def set_rotor_commands(self, omega_cmd_rad_s: np.ndarray) -> None:
        """Hold (n, 4) rotor speed commands until the next call."""
        for aug in self._aug:
            aug[:, _CMD:_ONE] = omega_cmd_rad_s

    def _derivative(self, aug: np.ndarray, out: np.ndarray) -> np.ndarray:
        n = aug.shape[0]
        np.multiply(aug[:, :, None], aug[:, None, :], out=self._outer)
        np.matmul(self._outer.reshape(n, AUG * AUG), self._coeff, out=out)
        out[:, V] += out[:, _F_M : _F_M + 1] * out[:, _R_E3]
        return out[:, :STATE_SIZE]

    def derivative(self) -> np.ndarray:
        """d(state)/dt (n, 17) at the current state and commands (a new array)."""
        return self._derivative(self._aug[0], np.zeros((self.n, STATE_SIZE + 4))).copy()

    def step(self, dt_s: float) -> None:
        """Advance `state` in place by one RK4 step of dt_s with the held rotor commands."""
        x0, tmp = self._aug
        state, stage = x0[:, :STATE_SIZE], tmp[:, :STATE_SIZE]
        k1 = self._derivative(x0, self._k[0])
        np.multiply(k1, 0.5 * dt_s, out=stage)
        stage += state
        k2 = self._derivative(tmp, self._k[1])
        np.multiply(k2, 0.5 * dt_s, out=stage)
        stage += state
        k3 = self._derivative(tmp, self._k[2])
        np.multiply(k3, dt_s, out=stage)
        stage += state
        k4 = self._derivative(tmp, self._k[3])
        k2 += k3
        k2 *= 2.0
        k1 += k4
        k1 += k2
        k1 *= dt_s / 6.0
        state += k1
        q = state[:, Q]
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        np.clip(state[:, OMEGA], self._omega_lo, self._omega_hi, out=state[:, OMEGA])


def specific_force_body(params: VehicleParams, state: np.ndarray) -> np.ndarray:
    """(n, 3) accelerometer reading without noise in flight: (f / m) e3 in the body frame."""
    omega = state[:, OMEGA]
    f = (omega * omega) @ mixer_matrix(params)[0]
    out = np.zeros((state.shape[0], 3))
    out[:, 2] = f / params.mass_kg
    return out
