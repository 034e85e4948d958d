"""Cascaded velocity P -> attitude PD -> (rate loop), vectorised over vehicles.

For controllers that command a velocity and a yaw rate (VelocityYawRate, the rigidity
baseline) and for the failsafe hold. Each tick, for every vehicle:

    a_des   = velocity_p_gain (v_sp - v) + yaw_rate e3 x v_sp       world, m/s^2
              (the feed-forward is d/dt of a yaw-frame setpoint held while yawing)
    F_des   = m (a_des + g e3), vertical part clipped to the thrust bounds, horizontal
              part clipped so the tilt of F_des stays within tilt_max_rad
    z_des   = F_des / |F_des|                                       desired body z axis
    e_att   = angle * axis of the rotation from body z to z_des, in the body frame
    w_sp_xy = attitude_p_gain e_att - attitude_d_gain w_gyro_xy      (rad/s)
    w_sp_z  = commanded yaw rate (exact when level, the body z rate otherwise)
    f_sp    = F_des . z_body (the thrust along the current body z), clipped to bounds

The attitude loop controls the tilt only (reduced attitude); yaw follows the yaw-rate
feed-forward, as the rigidity controller commands yaw rate, not yaw. The body-rate
setpoints are bounded by rates_xy_max_rad_s / rate_z_max_rad_s (20). The D term acts on the
measured body rate (derivative on measurement: d(e_att)/dt = -w for a still z_des), not on
the differentiated, noisy attitude estimate.
"""

from __future__ import annotations

import numpy as np

from formation.types import ThrustRates, VehicleState, VelocityYawRate
from formation.vehicle import VehicleParams


def _rotation_coefficients() -> np.ndarray:
    """M (16, 9): R(q).flat = (q q^T).flat @ M for unit q (the homogeneous form of R)."""
    m = np.zeros((4, 4, 9))
    w, x, y, z = range(4)
    for entry, terms in enumerate([
        [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)], [(x, y, 2), (w, z, -2)],
        [(x, z, 2), (w, y, 2)], [(x, y, 2), (w, z, 2)],
        [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)], [(y, z, 2), (w, x, -2)],
        [(x, z, 2), (w, y, -2)], [(y, z, 2), (w, x, 2)],
        [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
    ]):
        for a, b, k in terms:
            m[a, b, entry] += k
    return m.reshape(16, 9)


_ROTATION = _rotation_coefficients()


def rotation_matrices(quaternions: np.ndarray) -> np.ndarray:
    """R(q) (n, 3, 3) for (n, 4) unit quaternions, in two numpy calls (body -> world)."""
    n = quaternions.shape[0]
    outer = (quaternions[:, :, None] * quaternions[:, None, :]).reshape(n, 16)
    return (outer @ _ROTATION).reshape(n, 3, 3)


class VelocityCascade:
    """Velocity and attitude loops (stateless; one call per inner-loop tick)."""

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self._tan_tilt = float(np.tan(params.tilt_max_rad))
        self._rate_limits = np.array([params.rates_xy_max_rad_s, params.rates_xy_max_rad_s,
                                      params.rate_z_max_rad_s])

    def __call__(self, velocity_sp_world: np.ndarray, yaw_rate_sp_rad_s: np.ndarray,
                 velocity_world: np.ndarray, quaternion: np.ndarray, gyro_rad_s: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Setpoints and (estimated) state -> ((n,) thrust N, (n, 3) body-rate setpoints)."""
        p = self.params
        accel = p.velocity_p_gain * (velocity_sp_world - velocity_world)
        accel[:, 0] -= yaw_rate_sp_rad_s * velocity_sp_world[:, 1]
        accel[:, 1] += yaw_rate_sp_rad_s * velocity_sp_world[:, 0]
        force = p.mass_kg * accel
        force[:, 2] = np.clip(force[:, 2] + p.weight_n, p.thrust_min_n, p.thrust_max_n)
        horizontal = np.hypot(force[:, 0], force[:, 1])
        limit = force[:, 2] * self._tan_tilt
        scale = np.where(horizontal > limit, limit / np.maximum(horizontal, 1e-12), 1.0)
        force[:, :2] *= scale[:, None]
        norm = np.sqrt(np.einsum("ij,ij->i", force, force))
        z_des = force / norm[:, None]

        rot = rotation_matrices(quaternion)
        z_body = rot[:, :, 2]
        z_des_body = np.einsum("nji,nj->ni", rot, z_des)  # R^T z_des
        # Rotation taking body z = e3 to z_des_body: axis e3 x z_des_body, angle acos(z).
        axis_xy = np.stack([-z_des_body[:, 1], z_des_body[:, 0]], axis=1)
        sin_angle = np.hypot(axis_xy[:, 0], axis_xy[:, 1])
        angle = np.arctan2(sin_angle, z_des_body[:, 2])
        error = axis_xy * (angle / np.maximum(sin_angle, 1e-12))[:, None]

        rates = np.empty((error.shape[0], 3))
        rates[:, :2] = p.attitude_p_gain * error - p.attitude_d_gain * gyro_rad_s[:, :2]
        rates[:, 2] = yaw_rate_sp_rad_s
        np.clip(rates, -self._rate_limits, self._rate_limits, out=rates)
        thrust = np.clip(np.einsum("ij,ij->i", force, z_body), p.thrust_min_n, p.thrust_max_n)
        return thrust, rates


def velocity_to_thrust_rates(command: VelocityYawRate, state: VehicleState | None,
                             params: VehicleParams) -> ThrustRates:
    """One vehicle's velocity and attitude loops, for agents that send thrust and body rates
    to PX4 (the rigidity baseline through MAVSDK): the same cascade the simulator runs."""
    if state is None:
        return ThrustRates(params.weight_n, np.zeros(3))
    from formation.quaternion import rot_z, yaw_from_quaternion

    velocity_world = rot_z(float(yaw_from_quaternion(state.quaternion))) @ np.asarray(
        command.velocity_yaw_m_s, float)
    thrust, rates = VelocityCascade(params)(
        velocity_world[None], np.array([command.yaw_rate_rad_s]),
        np.asarray(state.velocity_world_m_s, float)[None],
        np.asarray(state.quaternion, float)[None], np.asarray(state.rates_body_rad_s)[None])
    return ThrustRates(float(thrust[0]), rates[0])
