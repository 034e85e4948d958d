"""Emulated magnetometer error: a vehicle's estimator works in a world frame rotated by a bias.

Everything the vehicle reports about itself (attitude, world velocity) is then rotated about
z by the bias; gravity-referenced body and yaw-frame quantities (camera bearings re-projected
with roll and pitch) are unaffected. Relative yaw from exchanged yaws is off by the bias
difference; relative yaw from mutual bearings is not.
"""

from __future__ import annotations

import numpy as np

from formation.quaternion import quat_multiply, rot_z
from formation.types import VehicleState


def apply_yaw_bias(state: VehicleState, bias_rad: float) -> VehicleState:
    if bias_rad == 0.0:
        return state
    q_bias = np.array([np.cos(bias_rad / 2), 0.0, 0.0, np.sin(bias_rad / 2)])
    return VehicleState(
        stamp_s=state.stamp_s,
        quaternion=quat_multiply(q_bias, state.quaternion),
        rates_body_rad_s=state.rates_body_rad_s,
        velocity_world_m_s=rot_z(bias_rad) @ np.asarray(state.velocity_world_m_s, float),
        accel_body_m_s2=state.accel_body_m_s2,
    )
