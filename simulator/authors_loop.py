"""The authors' velocity-mode inner loop, ported from their public model, vectorised over vehicles.

Source: `JulianErskine/QuadrotorSwarmsSimulink` (the model the paper's simulations grew from),
`Control/SingleDrone/droneControl.m`, mode 2 ("Velocity/Yawrate - F_B"), with the helpers it
calls: `Tools/FrameTransformations/build_flat_rotation.m`, `Rzmat.m`, `Rymat.m`,
`eul2quat.m`, `quat2rotm.m`, `Tools/multiplyQuaternions.m`, and the gains of
`SimSetup/setDefaultDroneParams.m`. Each tick, for every vehicle (z up, body FLU):

    R_flat, psi = build_flat_rotation(q)          the "flat" frame: body x (or y) projected on
                                                   the horizontal plane, psi its heading
    a_des  = k_v (v_sp_flat - R_flat^T v)          flat frame, k_v = 2 (velocity.kp)
    f_flat = saturateThrust(a_des)                 m (a_des + g e3); above f_max a_des is
                                                   scaled down along its own direction
    f_des  = R_flat f_flat                         world
    thrust = |f_des|                               (not projected on the body z axis)
    z_d    = f_des / |f_des|
    k      = Rzmat(psi) z_d;   theta = atan(k_x / k_z)
    l      = Rymat(theta) k;   phi = atan2(-l_y, l_z)
    q_d    = eul2quat(phi, theta, psi, 'zyx')      = Qz(psi) (x) Qy(theta) (x) Qx(phi)
    q_err  = q_d (x) q*                            doAttitudeControl
    tau    = k_a sign(q_err_w) q_err_xyz - k_o w   k_a = 2, k_o = 0.1 (attitude.kp, .kd)
    tau_z  = 0.1 (tau_z + k_a (r_sp - w_z))        the yaw-rate term of mode 2

then, as the issue reads their Simulink model (`ErskineMultiDroneFormation.slx`, binary, not
readable here): thrust clipped to [thrust_min_n, thrust_max_n] = [2.5, 16.2] N and every
moment to +-MOMENT_LIMIT_NM. No tilt limit, no rate loop: the moments go to the mixer
(simulator/mixer.py) and the rotors, as the moments of their mode 6 do.

A thrust and body-rate command (the MPC's) goes through their mode 5 under the same loop
(`authors_rate_mode`): moments = 0.5 (omega_d - omega) (control.attitude_rate.kp), saturated
the same way, straight to the mixer: no filter, no D term, no feed-forward.

Ported as written, with three consequences a reader should know (docs/results.md, "Third
pass"):
- `saturateThrust` solves m^2 a^2 + b a + c = 0 with b = -2 m^2 g cos(theta + pi/2) =
  2 m^2 g sin(theta), theta the angle of a_des from vertical; the law of cosines needs
  cos(theta). Above f_max the scaled thrust is therefore not f_max (straight up: 22.7 N,
  clipped to 16.2 N after; horizontal: 11.7 N, a 33 deg tilt), and the step at f_max is a
  jump: an unsaturated horizontal a_des tilts to 52.7 deg, a slightly larger one to 33 deg.
  The lower bound there is an empty branch; only the Simulink clip bounds it.
- `doAttitudeControl`'s error q_d (x) q* is the rotation from q to q_d written in the world
  frame; it is used as a body-frame moment (with the body rates). Level at heading psi, the
  moment is the body-frame one rotated by psi about z.
- `fullAttitudeControl` was written (commit 784aa3c) against helpers that were passive
  rotations (Rzmat(a) = Rz(a)^T, Rymat(a) = Ry(a)^T): then k is z_d in the heading frame and
  q_d's body z is z_d. At their last commit (4f4d891) Rzmat and Rymat are active rotations
  (changed with 4efcf23, as `calculate_bearings.m` at 4f4d891 needs them: `b = Ri' pij` with
  `Ri = Rzmat(yaw)`), and droneControl.m was not changed: q_d's body z is then z_d rotated by
  2 psi about the vertical (for small tilts), and its roll is taken from cos(2 theta) l_z.
  HELPERS selects which helpers the loop uses: "4f4d891" (the repository as its last commit
  has it, `--inner-loop authors`) or "784aa3c" (the ones the function was written against,
  `--inner-loop authors-784aa3c`).
"""

from __future__ import annotations

import numpy as np

from formation.cascade import rotation_matrices
from formation.quaternion import quat_conjugate, quat_multiply
from formation.vehicle import GRAVITY_M_S2, VehicleParams

HELPERS = ("4f4d891", "784aa3c")
MOMENT_LIMIT_NM = 0.1
"""Their moment saturation (N m, each axis), per the issue's reading of the Simulink model."""
VELOCITY_P_GAIN = 2.0
"""setDefaultDroneParams.m: control.velocity.kp (1/s)."""
ATTITUDE_P_GAIN = 2.0
"""control.attitude.kp (N m per unit quaternion error; k_a)."""
ATTITUDE_D_GAIN = 0.1
"""control.attitude.kd (N m per rad/s; k_o)."""
YAW_MOMENT_SCALE = 0.1
"""droneControl.m mode 2: moments(3) = 0.1 (moments(3) + k_a (yawrate_d - omega(3)))."""
RATE_P_GAIN = 0.5
"""control.attitude_rate.kp (N m per rad/s): their mode 5, moments = kp (omega_d - omega)."""


def rz_helper(angle: np.ndarray, helpers: str) -> np.ndarray:
    """Their Rzmat(a), (n, 3, 3): active Rz(a) at 4f4d891, its transpose at 784aa3c."""
    c, s = np.cos(angle), np.sin(angle)
    if helpers == "784aa3c":
        s = -s
    out = np.zeros(np.shape(angle) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def ry_helper(angle: np.ndarray, helpers: str) -> np.ndarray:
    """Their Rymat(a), (n, 3, 3): active Ry(a) at 4f4d891, its transpose at 784aa3c."""
    c, s = np.cos(angle), np.sin(angle)
    if helpers == "784aa3c":
        s = -s
    out = np.zeros(np.shape(angle) + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2] = c, s, -s, c
    out[..., 1, 1] = 1.0
    return out


def flat_rotation(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """build_flat_rotation.m for (n, 3, 3) body-to-world R: (R_flat (n, 3, 3), heading (n,)).

    The body x axis projected on the horizontal plane, unless body x is the steeper of x and
    y (|R31| >= |R32|): then body y projected, x = y_proj x e3."""
    use_x = np.abs(rotation[:, 2, 0]) < np.abs(rotation[:, 2, 1])
    bx, by = rotation[:, 0:2, 0], rotation[:, 0:2, 1]
    x_xy = np.where(use_x[:, None], bx, np.stack([by[:, 1], -by[:, 0]], axis=1))
    x_xy = x_xy / np.linalg.norm(x_xy, axis=1, keepdims=True)
    flat = np.zeros_like(rotation)
    flat[:, 0:2, 0] = x_xy
    flat[:, 0, 1], flat[:, 1, 1] = -x_xy[:, 1], x_xy[:, 0]  # e3 x x_proj
    flat[:, 2, 2] = 1.0
    return flat, np.arctan2(x_xy[:, 1], x_xy[:, 0])


def saturate_thrust(accel: np.ndarray, thrust_max_n: float, mass_kg: float,
                    gravity: float = GRAVITY_M_S2) -> np.ndarray:
    """saturateThrust (droneControl.m) for (n, 3) desired accelerations: (n, 3) force (N)."""
    force = mass_kg * (accel + np.array([0.0, 0.0, gravity]))
    over = np.linalg.norm(force, axis=1) > thrust_max_n
    if not over.any():
        return force
    a = accel[over]
    theta = np.arctan2(np.hypot(a[:, 0], a[:, 1]), a[:, 2])
    m2 = mass_kg * mass_kg
    b = -2.0 * m2 * gravity * np.cos(theta + np.pi / 2.0)
    c = (mass_kg * gravity) ** 2 - thrust_max_n**2
    a_max = (-b + np.sqrt(b * b - 4.0 * c * m2)) / (2.0 * m2)
    factor = a_max / np.linalg.norm(a, axis=1)
    force[over] = mass_kg * (factor[:, None] * a + np.array([0.0, 0.0, gravity]))
    return force


def euler_zyx_quaternion(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """eul2quat(roll, pitch, yaw, 'zyx'): Qz(yaw) (x) Qy(pitch) (x) Qx(roll), (n, 4)."""
    zeros = np.zeros_like(roll)
    qx = np.column_stack([np.cos(roll / 2), np.sin(roll / 2), zeros, zeros])
    qy = np.column_stack([np.cos(pitch / 2), zeros, np.sin(pitch / 2), zeros])
    qz = np.column_stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)])
    return quat_multiply(qz, quat_multiply(qy, qx))  # multiplyQuaternions.m: Hamilton


def attitude_command(z_des_world: np.ndarray, heading: np.ndarray, helpers: str) -> np.ndarray:
    """fullAttitudeControl's desired attitude q_d (n, 4) for desired thrust axes (n, 3)."""
    z_d = z_des_world / np.linalg.norm(z_des_world, axis=1, keepdims=True)
    k = np.einsum("nij,nj->ni", rz_helper(heading, helpers), z_d)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.arctan(k[:, 0] / k[:, 2])
    lvec = np.einsum("nij,nj->ni", ry_helper(theta, helpers), k)
    phi = np.arctan2(-lvec[:, 1], lvec[:, 2])
    return euler_zyx_quaternion(phi, theta, heading)


def attitude_moments(q_des: np.ndarray, quaternion: np.ndarray, rates_body: np.ndarray,
                     k_a: float = ATTITUDE_P_GAIN, k_o: float = ATTITUDE_D_GAIN) -> np.ndarray:
    """doAttitudeControl: k_a sign(q_err_w) q_err_xyz - k_o w, q_err = q_d (x) q* (N m)."""
    q_err = quat_multiply(q_des, quat_conjugate(quaternion))
    return k_a * np.sign(q_err[:, 0:1]) * q_err[:, 1:4] - k_o * rates_body


def authors_rate_mode(params: VehicleParams, thrust_n: np.ndarray, rates_sp_rad_s: np.ndarray,
                      gyro_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Their mode 5 ("Thrust/BodyRate - F_B"): thrust as commanded, moments
    RATE_P_GAIN (omega_d - omega), no feed-forward, no filter, no D term; saturated as their
    mode 2's ((n,) thrust N, (n, 3) moments N m)."""
    moments = RATE_P_GAIN * (np.asarray(rates_sp_rad_s, float) - gyro_rad_s)
    return (np.clip(thrust_n, params.thrust_min_n, params.thrust_max_n),
            np.clip(moments, -MOMENT_LIMIT_NM, MOMENT_LIMIT_NM))


class AuthorsVelocityLoop:
    """Their mode 2: (yaw-frame velocity, yaw rate, sensed state) -> (thrust N, moments N m)."""

    def __init__(self, params: VehicleParams, helpers: str = "4f4d891") -> None:
        if helpers not in HELPERS:
            raise ValueError(f"helpers must be one of {HELPERS}, got {helpers!r}")
        self.params, self.helpers = params, helpers

    def __call__(self, velocity_sp_flat: np.ndarray, yaw_rate_sp_rad_s: np.ndarray,
                 velocity_world: np.ndarray, quaternion: np.ndarray, gyro_rad_s: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) velocity setpoint in the flat frame (m/s), (n,) yaw rate (rad/s), (n, 3)
        sensed world velocity, (n, 4) attitude, (n, 3) body rates -> ((n,) thrust,
        (n, 3) body moments), both saturated."""
        p = self.params
        flat, heading = flat_rotation(rotation_matrices(quaternion))
        v_flat = np.einsum("nji,nj->ni", flat, velocity_world)  # R_flat^T v
        accel = VELOCITY_P_GAIN * (velocity_sp_flat - v_flat)
        force_world = np.einsum("nij,nj->ni", flat,
                                saturate_thrust(accel, p.thrust_max_n, p.mass_kg))
        thrust = np.linalg.norm(force_world, axis=1)
        q_des = attitude_command(force_world, heading, self.helpers)
        moments = attitude_moments(q_des, quaternion, gyro_rad_s)
        moments[:, 2] = YAW_MOMENT_SCALE * (
            moments[:, 2] + ATTITUDE_P_GAIN * (yaw_rate_sp_rad_s - gyro_rad_s[:, 2]))
        return (np.clip(thrust, p.thrust_min_n, p.thrust_max_n),
                np.clip(moments, -MOMENT_LIMIT_NM, MOMENT_LIMIT_NM))
