"""Bring a bearing measured `age` seconds ago up to now, from the agent's own motion since.

Bearings reach the agent over the radio (mocap, or a neighbour's camera relayed) tens of
milliseconds late, while its own state comes from its autopilot at once. The NMPC starts its
prediction from the bearings as if they were measured now, so every millisecond of latency is
dead time in the formation loop (docs/reliability.md: at ~150 ms the loop oscillates). The
correction uses the NMPC's own neighbour model (15): the neighbour sits at beta * d_hat in the
observer's yaw frame at the measurement and moves with the formation velocity v_F since then,
while the observer moved by the integral of its own velocity and turned by its own yaw change.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import deque

import numpy as np

from formation.quaternion import rot_z, wrap_angle


class OwnMotionHistory:
    """The agent's recent (stamp, yaw, world velocity) samples, oldest first."""

    def __init__(self, span_s: float = 1.0) -> None:
        self.span_s = span_s
        self._samples: deque[tuple[float, float, np.ndarray]] = deque()
        self._stamps: list[float] = []
        """The samples' stamps, for bisection (kept in step with _samples)."""

    def add(self, stamp_s: float, yaw_rad: float, velocity_world: np.ndarray) -> None:
        if self._samples and stamp_s <= self._samples[-1][0]:
            return
        self._samples.append((stamp_s, float(yaw_rad), np.asarray(velocity_world, float)))
        self._stamps.append(stamp_s)
        dropped = 0
        while self._samples and self._samples[0][0] < stamp_s - self.span_s:
            self._samples.popleft()
            dropped += 1
        if dropped:
            del self._stamps[:dropped]

    def __len__(self) -> int:
        return len(self._samples)

    def yaw_at(self, t_s: float) -> float:
        """Yaw at t (linear between samples, wrapped; held outside the recorded span)."""
        before, after, fraction = self._bracket(t_s)
        return float(before[1] + wrap_angle(after[1] - before[1]) * fraction)

    def displacement_world(self, t_from_s: float, t_to_s: float) -> np.ndarray:
        """Integral of the world velocity from t_from to t_to (trapezoid; the newest velocity is
        held past the last sample, the oldest before the first)."""
        if t_to_s <= t_from_s:
            return np.zeros(3)
        inside = self._stamps[bisect_left(self._stamps, t_from_s):]
        times = [t_from_s] + [t for t in inside if t_from_s < t < t_to_s] + [t_to_s]
        velocities = [self._velocity_at(t) for t in times]
        return sum((0.5 * (velocities[k] + velocities[k + 1]) * (times[k + 1] - times[k])
                    for k in range(len(times) - 1)), np.zeros(3))

    def _velocity_at(self, t_s: float) -> np.ndarray:
        before, after, fraction = self._bracket(t_s)
        return before[2] + (after[2] - before[2]) * fraction

    def _bracket(self, t_s: float) -> tuple[tuple, tuple, float]:
        """The samples either side of t and t's fraction between them (the first or the last
        sample twice, fraction 0, outside the recorded span)."""
        k = bisect_left(self._stamps, t_s)  # np.searchsorted's default side, 'left'
        if k == 0 or k == len(self._samples):
            edge = self._samples[0] if k == 0 else self._samples[-1]
            return edge, edge, 0.0
        before, after = self._samples[k - 1], self._samples[k]
        return before, after, (t_s - before[0]) / (after[0] - before[0])


def _clamped_age(age_s: float, max_age_s: float) -> float:
    """The age clamped to [0, max_age_s] (np.clip's value, on floats)."""
    return min(max(float(age_s), 0.0), float(max_age_s))


def bearing_brought_to_now(bearing_yaw: np.ndarray, measured_s: float, now_s: float,
                           d_hat_m: float, neighbour_velocity_world: np.ndarray,
                           history: OwnMotionHistory, max_age_s: float) -> np.ndarray:
    """The yaw-frame bearing now, from one measured at `measured_s` (ages clamped to
    [0, max_age_s]: a clock offset between the mocap and this computer must not extrapolate)."""
    age = _clamped_age(now_s - measured_s, max_age_s)
    if age == 0.0 or len(history) == 0:
        return np.asarray(bearing_yaw, float)
    then_s = now_s - age
    relative_then = rot_z(history.yaw_at(then_s)) @ (np.asarray(bearing_yaw, float) * d_hat_m)
    relative_now = (relative_then - history.displacement_world(then_s, now_s)
                    + np.asarray(neighbour_velocity_world, float) * age)
    norm = float(np.linalg.norm(relative_now))
    if not np.isfinite(norm) or norm < 1e-6:
        return np.asarray(bearing_yaw, float)
    return rot_z(history.yaw_at(now_s)).T @ relative_now / norm


def observed_bearing_brought_to_now(bearing_k_yaw: np.ndarray, relative_yaw_rad: float,
                                    measured_s: float, now_s: float, d_hat_m: float,
                                    observer_velocity_world: np.ndarray,
                                    history: OwnMotionHistory, max_age_s: float) -> np.ndarray:
    """Observer k's bearing of this agent (k's yaw frame, measured at `measured_s`; relative
    yaw psi_k - psi_i now) as the direction k -> this agent in this agent's yaw frame now.

    The same correction as bearing_brought_to_now, seen from this agent: k is the neighbour, at
    -beta_ki * d_hat, moving with `observer_velocity_world` since the measurement; k's yaw is
    taken as constant over the age (its yaw-rate times the age turns the bearing, not the
    positions, and is left out)."""
    direction_now = rot_z(relative_yaw_rad) @ np.asarray(bearing_k_yaw, float)
    age = _clamped_age(now_s - measured_s, max_age_s)
    if age == 0.0 or len(history) == 0:
        return direction_now
    then_s = now_s - age
    toward_k_then = rot_z(history.yaw_at(now_s) - history.yaw_at(then_s)) @ -direction_now
    return -bearing_brought_to_now(toward_k_then, then_s, now_s, d_hat_m,
                                   observer_velocity_world, history, max_age_s)
