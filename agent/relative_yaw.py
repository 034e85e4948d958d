"""Relative yaw from mutual bearings, robust to each agent's yaw-estimate bias.

If i measures beta_ij and j measures beta_ji (each in its own yaw frame, which a camera
re-projection fixes by gravity alone, without the magnetometer), then

    Rz(psi_i) beta_ij = -Rz(psi_j) beta_ji   =>   Rz(psi_j - psi_i) (-beta_ji) = beta_ij

so psi_j - psi_i is the angle from -beta_ji to beta_ij in the horizontal plane. It is
undefined when the two agents are nearly above each other.
"""

from __future__ import annotations

import math

import numpy as np

MIN_HORIZONTAL_NORM = 0.2


def relative_yaw_from_mutual_bearings(beta_ij: np.ndarray, beta_ji: np.ndarray) -> float | None:
    """psi_j - psi_i, or None when the line of sight is too close to vertical."""
    a = np.asarray(beta_ij, float)[:2]
    b = -np.asarray(beta_ji, float)[:2]
    if np.linalg.norm(a) < MIN_HORIZONTAL_NORM or np.linalg.norm(b) < MIN_HORIZONTAL_NORM:
        return None
    angle = math.atan2(b[0] * a[1] - b[1] * a[0], b[0] * a[0] + b[1] * a[1])
    return angle
