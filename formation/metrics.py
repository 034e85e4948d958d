"""Bearing error metrics and Table I of the paper: the one definition of every report's
numbers (the swarm report, `formation fly`, the Monte Carlo, `formation report`, the monitor
and the tests).

- the error: ||e_beta|| / sqrt(|E|) of the true (mocap) bearings, `normalized_bearing_error`;
  from a mocap frame and a formation, `frame_error`;
- within the threshold: at or below `THRESHOLD_DEG` (5 deg, `THRESHOLD_ERROR` = 2 sin(2.5 deg));
- final error: the mean over the last `FINAL_WINDOW_S` (1 s) of a series, `final_error`;
- time to threshold: the first time after which the error stays at or below the threshold
  (a crossing followed by an excursion above does not count), `time_to_threshold`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from formation.bearings import edge_bearings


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


THRESHOLD_DEG = 5.0
"""The convergence threshold of every report: 5 deg."""

THRESHOLD_ERROR = float(2.0 * np.sin(np.radians(THRESHOLD_DEG) / 2.0))
"""THRESHOLD_DEG as an error norm (0.0872)."""

FINAL_WINDOW_S = 1.0
"""The final error is the mean over the last second of a series."""


def final_error(times: np.ndarray, errors: np.ndarray,
                window_s: float = FINAL_WINDOW_S) -> float | None:
    """Mean error over the last window_s (default 1 s) of the series: the samples with
    t >= t_last - window_s; None for an empty series."""
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    if len(errors) == 0:
        return None
    return float(np.mean(errors[times >= times[-1] - window_s - 1e-9]))


def within_threshold(error: float | None) -> bool:
    """At or below the 5 deg threshold (an unknown or non-finite error is not)."""
    return error is not None and bool(np.isfinite(error)) and error <= THRESHOLD_ERROR


def frame_error(frame_ids: Sequence[int], positions: np.ndarray, yaws: np.ndarray,
                formation_ids: Sequence[int], edges: np.ndarray, desired: np.ndarray,
                ) -> float | None:
    """The error of one mocap frame (ids, world positions, yaws) against a formation (its
    agent ids, edges as index pairs into them, desired bearings); None when an agent of the
    formation is missing from the frame."""
    rows = {agent_id: k for k, agent_id in enumerate(frame_ids)}
    if not all(agent_id in rows for agent_id in formation_ids):
        return None
    index = [rows[agent_id] for agent_id in formation_ids]
    bearings = edge_bearings(np.asarray(positions, float)[index],
                             np.asarray(yaws, float)[index], np.asarray(edges, int))
    return normalized_bearing_error(bearings, desired)


def frame_error_by_ids(frame_ids: Sequence[int], positions: np.ndarray, yaws: np.ndarray,
                       formation_ids: Sequence[int], edges_by_id: Sequence[tuple[int, int]],
                       desired: np.ndarray) -> float | None:
    """frame_error with the formation's edges as (i, j) agent ids, as the wire carries them."""
    row = {agent_id: k for k, agent_id in enumerate(formation_ids)}
    edges = np.array([(row[i], row[j]) for i, j in edges_by_id], int).reshape(-1, 2)
    return frame_error(frame_ids, positions, yaws, formation_ids, edges, desired)


def time_to_threshold(times: np.ndarray, errors: np.ndarray,
                      threshold: float = THRESHOLD_ERROR) -> float | None:
    """First time after which the error stays at or below threshold (default 5 deg), in the
    series' own time; the first time if it never goes above; None if it ends above."""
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
