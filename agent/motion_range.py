"""Bearing-only ranges from known relative motion (DHatMode.MOTION, docs/math.md item 21).

Over a short window the agent holds unit directions u_k (world frame, from it to the other
agent, its own bearings and the other's bearings of it) at times t_k, and the relative
velocity v_k = v_other - v_self (its own velocity, the other's published plan). With D_k the
relative displacement since the window's first sample (trapezoidal sum of v), the relative
position r_0 at that sample satisfies P_k (r_0 + D_k) = 0, P_k = I - u_k u_k^T, for every
k: linear least squares in r_0 gives a start, biased short by the noise in the P_k (the
pseudo-linear estimator's bias: 10-30 % at the simulator's bearing noise), so a few
Gauss-Newton steps then minimise the directions' own residuals, sum |u_k - r_k / |r_k||^2
with r_k = r_0 + D_k (maximum likelihood for a Gaussian direction noise sigma). The
distance now is |r_0 + D_last + v_last (now - t_last)|.

The motion fixes the distance only when the direction turns: a pair closing straight at
each other (a constant bearing) does not. So a fix is refused (None) unless the direction
turns across the window by MIN_SWING_SIGMAS of its noise, the range's
standard deviation from the Gauss-Newton information, sqrt(u^T (J^T J / sigma^2)^-1 u), is at most
`max_relative_std` of the range, every r_k lies ahead along its u_k, and the weighted
residual is consistent with the noise (chi^2 at most CHI2_FACTOR times its degrees of
freedom: a wrong plan velocity is refused rather than believed).
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

MIN_SAMPLES = 6
GAUSS_NEWTON_STEPS = 5
MIN_SWING_SIGMAS = 6.0
"""How many of its noise standard deviations the direction must turn across the window
(the mean of its first third against that of its last) before a fix is tried."""
CHI2_FACTOR = 4.0
"""Largest weighted residual accepted, per degree of freedom (2 per sample, minus 3)."""


@dataclass(frozen=True)
class RangeSample:
    stamp_s: float
    direction_world: np.ndarray
    """Unit vector from this agent to the other, world frame."""
    relative_velocity_world: np.ndarray
    """v_other - v_self (m/s, world frame) at stamp_s."""


@dataclass(frozen=True)
class RangeFix:
    distance_m: float
    std_m: float
    samples: int


class MotionRanging:
    """Per other agent, the samples of the last `window_s`; `fix` triangulates them."""

    def __init__(self, window_s: float = 0.6, bearing_noise_rad: float = 0.05,
                 max_relative_std: float = 0.25, max_samples: int = 128) -> None:
        if not (window_s > 0 and bearing_noise_rad > 0 and max_relative_std > 0):
            raise ValueError("MotionRanging needs a positive window, noise and std bound")
        self.window_s = window_s
        self.bearing_noise_rad = bearing_noise_rad
        self.max_relative_std = max_relative_std
        self._samples: dict[int, deque[RangeSample]] = defaultdict(
            lambda: deque(maxlen=max_samples))

    def add(self, other: int, stamp_s: float, direction_world: np.ndarray,
            relative_velocity_world: np.ndarray) -> None:
        """One direction sample; a non-finite one, or one whose stamp is already held, is
        ignored."""
        u = np.asarray(direction_world, float)
        v = np.asarray(relative_velocity_world, float)
        norm = float(np.linalg.norm(u))
        if not (math.isfinite(stamp_s) and np.all(np.isfinite(v)) and math.isfinite(norm)
                and norm > 1e-9):
            return
        track = self._samples[other]
        if any(s.stamp_s == stamp_s for s in track):
            return
        track.append(RangeSample(float(stamp_s), u / norm, v.copy()))

    def forget(self, other: int) -> None:
        self._samples.pop(other, None)

    def fix(self, other: int, now_s: float) -> RangeFix | None:
        """The distance to `other` now, or None when the window's motion does not fix it."""
        track = self._samples.get(other)
        if not track:
            return None
        while track and track[0].stamp_s < now_s - self.window_s:
            track.popleft()
        samples = sorted((s for s in track if s.stamp_s <= now_s), key=lambda s: s.stamp_s)
        if len(samples) < MIN_SAMPLES:
            return None
        times = np.array([s.stamp_s for s in samples])
        u = np.array([s.direction_world for s in samples])
        v = np.array([s.relative_velocity_world for s in samples])
        steps = 0.5 * (v[1:] + v[:-1]) * np.diff(times)[:, None]
        displacement = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
        if not self._turns(u):
            return None
        projectors = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
        r0 = _linear_start(projectors, displacement)
        if r0 is None:
            return None
        for _ in range(GAUSS_NEWTON_STEPS):
            refined = _gauss_newton_step(r0, u, displacement)
            if refined is None:
                return None
            r0, information = refined
        r = r0 + displacement
        if np.any(np.einsum("kj,kj->k", r, u) <= 0.0):
            return None
        residuals = u - r / np.linalg.norm(r, axis=1, keepdims=True)
        chi2 = float(np.sum(residuals**2)) / self.bearing_noise_rad**2
        if chi2 > CHI2_FACTOR * max(2 * len(samples) - 3, 1):
            return None
        information = information / self.bearing_noise_rad**2
        now = r0 + displacement[-1] + v[-1] * (now_s - times[-1])
        distance = float(np.linalg.norm(now))
        if not (math.isfinite(distance) and distance > 0):
            return None
        along = now / distance
        std = float(math.sqrt(max(along @ np.linalg.solve(information, along), 0.0)))
        if std > self.max_relative_std * distance:
            return None
        return RangeFix(distance, std, len(samples))


    def _turns(self, u: np.ndarray) -> bool:
        """The window's direction turns by MIN_SWING_SIGMAS of its noise: without it a fix
        fits the noise with a short range (whose standard deviation, small at a short range,
        would not refuse it)."""
        third = len(u) // 3
        first, last = u[:third].mean(axis=0), u[-third:].mean(axis=0)
        cosine = first @ last / (np.linalg.norm(first) * np.linalg.norm(last))
        swing = math.acos(float(np.clip(cosine, -1.0, 1.0)))
        return swing >= MIN_SWING_SIGMAS * self.bearing_noise_rad * math.sqrt(2.0 / third)


def _linear_start(projectors: np.ndarray, displacement: np.ndarray) -> np.ndarray | None:
    """r_0 of min sum |P_k (r_0 + D_k)|^2; None when the directions do not turn."""
    information = projectors.sum(axis=0)
    eigenvalues = np.linalg.eigvalsh(information)
    if eigenvalues[0] <= 1e-9 * max(eigenvalues[-1], 1e-300):
        return None
    return np.linalg.solve(information, -np.einsum("kij,kj->i", projectors, displacement))


def _gauss_newton_step(r0: np.ndarray, u: np.ndarray, displacement: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """One step on sum |u_k - r_k / |r_k||^2: (the new r_0, J^T J at the old one)."""
    r = r0 + displacement
    distance = np.linalg.norm(r, axis=1)
    if np.any(distance < 1e-6):
        return None
    unit = r / distance[:, None]
    jacobian = (np.eye(3)[None] - unit[:, :, None] * unit[:, None, :]) / distance[:, None, None]
    normal = np.einsum("kji,kjl->il", jacobian, jacobian)
    eigenvalues = np.linalg.eigvalsh(normal)
    if eigenvalues[0] <= 1e-9 * max(eigenvalues[-1], 1e-300):
        return None
    gradient = np.einsum("kji,kj->i", jacobian, u - unit)
    return r0 + np.linalg.solve(normal, gradient), normal
