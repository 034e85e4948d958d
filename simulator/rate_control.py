"""PX4-like body-rate loop (P or PD, no integrator), vectorised over vehicles.

Each tick (inner_loop_hz, default 200 Hz) takes a collective thrust setpoint (N) and a
body-rate setpoint (rad/s, FLU) and the gyro reading, and returns rotor speed commands:

    w_f       = low-pass(w_gyro, GYRO_LPF_HZ)                              (rad/s)
    alpha_cmd = Kp (w_sp - w_f) - Kd low-pass(d(w_f)/dt, D_LPF_HZ)         (rad/s^2)
    tau       = I alpha_cmd + w_f x I w_f                                  (N m)
    Omega_cmd = inverse mixer([f_sp, tau]) (yaw has the lowest priority, simulator/mixer.py)

Kp = (rate_p_gain, rate_p_gain, rate_yaw_p_gain) in 1/s: angular acceleration per rad/s of
rate error. Kd = (rate_d_gain, rate_d_gain, 0), unitless. As in PX4 the D term
differentiates the measurement, not the error (setpoint steps do not kick), and the yaw axis
has no D: its torque authority is small and a noisy yaw command saturates the rotors (whose
sqrt(Omega^2) response then rectifies noise into a loss of thrust).
"""

from __future__ import annotations

import math

import numpy as np

from formation.vehicle import VehicleParams
from simulator.mixer import InverseMixer

GYRO_LPF_HZ = 40.0
"""First-order low-pass on the gyro before the loop (PX4's IMU_GYRO_CUTOFF)."""
D_LPF_HZ = 30.0
"""First-order low-pass on the differentiated rate (PX4's IMU_DGYRO_CUTOFF)."""


class RateController:
    """Body-rate loop for n vehicles; call `reset` before the first tick."""

    def __init__(self, params: VehicleParams, n: int, tick_hz: float) -> None:
        self.params = params
        self._dt_s = 1.0 / tick_hz
        self._inertia = np.array(params.inertia_kg_m2, float)
        self._mix = InverseMixer(params)
        self._kp = np.array([params.rate_p_gain, params.rate_p_gain, params.rate_yaw_p_gain])
        self._kd = np.array([params.rate_d_gain, params.rate_d_gain, 0.0])
        self._gyro_alpha = 1.0 - math.exp(-2.0 * math.pi * GYRO_LPF_HZ * self._dt_s)
        self._d_alpha = 1.0 - math.exp(-2.0 * math.pi * D_LPF_HZ * self._dt_s)
        self._gyro = np.zeros((n, 3))
        self._prev_gyro = np.zeros((n, 3))
        self._rate_derivative = np.zeros((n, 3))
        self._wrench = np.zeros((n, 4))

    def reset(self, gyro_rad_s: np.ndarray) -> None:
        self._gyro[:] = gyro_rad_s
        self._prev_gyro[:] = gyro_rad_s
        self._rate_derivative[:] = 0.0

    def __call__(self, thrust_n: np.ndarray, rates_sp_rad_s: np.ndarray,
                 gyro_rad_s: np.ndarray) -> np.ndarray:
        """(n,) thrust, (n, 3) rate setpoints, (n, 3) gyro -> (n, 4) rotor speed commands."""
        w = self._gyro
        w += self._gyro_alpha * (gyro_rad_s - w)
        raw = (w - self._prev_gyro) / self._dt_s
        self._rate_derivative += self._d_alpha * (raw - self._rate_derivative)
        self._prev_gyro[:] = w
        alpha = self._kp * (rates_sp_rad_s - w) - self._kd * self._rate_derivative
        ix, iy, iz = self._inertia
        wrench = self._wrench
        wrench[:, 0] = thrust_n
        np.multiply(self._inertia, alpha, out=wrench[:, 1:])
        wrench[:, 1] += (iz - iy) * w[:, 1] * w[:, 2]
        wrench[:, 2] += (ix - iz) * w[:, 2] * w[:, 0]
        wrench[:, 3] += (iy - ix) * w[:, 0] * w[:, 1]
        return self._mix(wrench)
