"""Bearing error metrics and Table I of the paper."""

from __future__ import annotations

import numpy as np


def edge_bearing_errors(bearings: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Per-edge error norm ||beta_d - beta||, in [0, 2]."""
    return np.linalg.norm(np.asarray(desired, float) - np.asarray(bearings, float), axis=-1)


def normalized_bearing_error(bearings: np.ndarray, desired: np.ndarray) -> float:
    """||e_beta|| / sqrt(|E|), with e_beta the stacked per-edge errors; in [0, 2]."""
    errors = edge_bearing_errors(bearings, desired)
    return float(np.sqrt(np.sum(errors**2) / max(len(errors), 1)))


def error_to_angle_deg(error: np.ndarray | float) -> np.ndarray | float:
    """Equivalent angle of a normalised error: 2 asin(e / 2), in degrees (Table I)."""
    return np.degrees(2.0 * np.arcsin(np.clip(np.asarray(error, float) / 2.0, 0.0, 1.0)))


def angle_deg_to_error(angle_deg: np.ndarray | float) -> np.ndarray | float:
    """Error norm of one bearing rotated by angle_deg: 2 sin(alpha / 2)."""
    return 2.0 * np.sin(np.radians(np.asarray(angle_deg, float)) / 2.0)


TABLE_I = (
    (180.0, 2.0), (90.0, 1.41), (45.0, 0.77), (30.0, 0.52),
    (15.0, 0.26), (10.0, 0.17), (5.0, 0.09), (1.0, 0.02),
)
"""(angle deg, ||e||) pairs as printed in Table I."""


def time_to_threshold(
    times: np.ndarray, errors: np.ndarray, threshold: float
) -> float | None:
    """First time after which the error stays at or below threshold; None if never."""
    errors = np.asarray(errors, float)
    above = np.nonzero(~(errors <= threshold))[0]
    if len(above) == 0:
        return float(times[0]) if len(times) else None
    last = above[-1]
    return float(times[last + 1]) if last + 1 < len(times) else None


def describe_error(error: float | None) -> str:
    """'0.123 (7.1 deg)', or '-' when unknown."""
    if error is None:
        return "-"
    return f"{error:.3f} ({float(error_to_angle_deg(error)):.1f} deg)"
