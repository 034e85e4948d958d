"""Unit Hamilton quaternions q = [qw, qx, qy, qz] rotating body vectors into the world.

Every function accepts a single quaternion (shape (4,)) or a batch (shape (N, 4)).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a (x) b."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R(q) (body to world), shape (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(r.shape[:-1] + (3, 3))


def yaw_from_quaternion(q: np.ndarray) -> np.ndarray | float:
    """Yaw (8): atan2(2(qw qz + qx qy), 1 - 2(qy^2 + qz^2))."""
    q = np.asarray(q, float)
    if q.shape == (4,):  # one quaternion: the same arithmetic on floats, without moveaxis
        w, x, y, z = q.tolist()
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def cos_tilt(q: np.ndarray) -> np.ndarray | float:
    """cos of the angle between body z and world z, R33 = 1 - 2(qx^2 + qy^2), unit q (..., 4)."""
    q = np.asarray(q, float)
    return 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)


def quat_from_euler(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (ZYX Euler angles, rad)."""
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def euler_from_quaternion(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles (roll, pitch, yaw) of q."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_derivative_body_rates(q: np.ndarray, rates_body: np.ndarray) -> np.ndarray:
    """q' = 1/2 q (x) [0, w] for body-frame rates w (the body-rate form of (3))."""
    rates_body = np.asarray(rates_body, float)
    pure = np.concatenate([np.zeros(rates_body.shape[:-1] + (1,)), rates_body], axis=-1)
    return 0.5 * quat_multiply(q, pure)


def rot_z(psi: np.ndarray | float) -> np.ndarray:
    """Rz(psi), shape (..., 3, 3)."""
    psi = np.asarray(psi, float)
    if psi.ndim == 0:  # one angle: the same values, without the stacking machinery
        c0, s0 = float(np.cos(psi)), float(np.sin(psi))
        return np.array([[c0, -s0, 0.0], [s0, c0, 0.0], [0.0, 0.0, 1.0]])
    c, s = np.cos(psi), np.sin(psi)
    zero, one = np.zeros_like(psi), np.ones_like(psi)
    r = np.stack([c, -s, zero, s, c, zero, zero, zero, one], axis=-1)
    return r.reshape(psi.shape + (3, 3))


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap to (-pi, pi]."""
    return np.arctan2(np.sin(a), np.cos(a))
