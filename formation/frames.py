"""The one place that converts between the project's ENU/FLU frames and PX4's NED/FRD."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from formation.quaternion import quat_multiply

_SWAP_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])
# Quaternion of the ENU<->NED rotation (x<->y swap, z flip): a rotation by pi about
# (1, 1, 0)/sqrt(2); and FLU<->FRD: rotation by pi about x.
_Q_NED_FROM_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
_Q_FRD_FROM_FLU = np.array([0.0, 1.0, 0.0, 0.0])


def enu_to_ned(v_enu: ArrayLike) -> np.ndarray:
    return np.asarray(v_enu, float) @ _SWAP_ENU_NED.T


def ned_to_enu(v_ned: ArrayLike) -> np.ndarray:
    return np.asarray(v_ned, float) @ _SWAP_ENU_NED.T


def flu_to_frd(v_flu: ArrayLike) -> np.ndarray:
    return np.asarray(v_flu, float) @ _FLU_FRD.T


def frd_to_flu(v_frd: ArrayLike) -> np.ndarray:
    return np.asarray(v_frd, float) @ _FLU_FRD.T


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude of an FLU body in ENU -> attitude of the FRD body in NED (PX4's)."""
    return quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q_enu_flu), _Q_FRD_FROM_FLU)


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    q = quat_multiply(quat_multiply(_Q_NED_FROM_ENU, q_ned_frd), _Q_FRD_FROM_FLU)
    return q if q[..., 0] >= 0 else -q


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """ENU yaw (from x=east, counter-clockwise) to NED heading (from north, clockwise)."""
    return float(np.arctan2(np.cos(yaw_enu_rad), np.sin(yaw_enu_rad)))


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    return float(np.arctan2(np.cos(yaw_ned_rad), np.sin(yaw_ned_rad)))
