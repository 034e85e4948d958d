"""Emulated sensors: motion-capture bearings (6)-(7), noisy attitude, yaw estimates.

Bearings. For each directed edge (i, j), agent i measures the unit vector to agent j:
- frame='yaw': beta_ij = Rz(psi_i)^T (p_j - p_i) / d_ij, (7), via formation.bearings;
- frame='body': what a body-fixed camera sees, R(q_i)^T (p_j - p_i) / d_ij; re-project it
  with formation.bearings.body_to_yaw_frame (6).
Noise of std noise_sigma (noise_shape 'uniform': each component uniform of full width
noise_sigma, the authors' `value * (rand - 0.5)`) is added across the line of sight only
(the component along the bearing is removed before adding), then the bearing is
renormalised. Each measurement is
dropped with probability `dropout`. With fov_deg set, the camera looks along body +x (FLU
forward) and sees j only when the angle between body +x and the true body-frame bearing is at
most fov_deg / 2 (a cone of full angle fov_deg), whatever the frame of the output.

Detections (emulate_detections): what the camera itself sees, every vehicle inside its cone
and within DETECTION_RANGE_M, not only the formation's out-neighbours: a body-frame bearing
with the bearings' noise and a range from the vehicle's apparent size, the true distance
times (1 + DETECTION_RANGE_NOISE * N(0, 1)).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol, TypeVar

import numpy as np

from formation.bearings import edge_bearings
from formation.quaternion import quat_multiply, quat_to_rotation, wrap_angle, yaw_from_quaternion
from formation.types import BearingMeasurement, Detection

NOISE_SHAPES = ("gaussian", "uniform")


class _Observed(Protocol):
    @property
    def observer(self) -> int: ...


_O = TypeVar("_O", bound=_Observed)


def by_observer(measurements: Iterable[_O]) -> dict[int, list[_O]]:
    """Bearings or detections grouped by their observer's row, each group in the order
    given (an observer with none has no entry)."""
    groups: dict[int, list[_O]] = {}
    for measurement in measurements:
        groups.setdefault(measurement.observer, []).append(measurement)
    return groups


def draw_noise(rng: np.random.Generator, scale: float | np.ndarray, size: tuple[int, ...],
               shape: str = "gaussian") -> np.ndarray:
    """Zero-mean noise: Gaussian of standard deviation `scale`, or uniform of full width
    `scale` (standard deviation scale / sqrt(12)); an array `scale` broadcasts against
    `size` (the draws are taken in C order, as the same calls one element at a time)."""
    if shape == "gaussian":
        return rng.normal(0.0, scale, size)
    if shape == "uniform":
        return scale * (rng.random(size) - 0.5)
    raise ValueError(f"noise shape must be one of {NOISE_SHAPES}, got {shape!r}")


def _require_rng(rng: np.random.Generator | None, why: str) -> np.random.Generator:
    if rng is None:
        raise ValueError(f"{why} needs a seeded numpy Generator (rng=...)")
    return rng


def emulate_bearings(positions: np.ndarray, quaternions: np.ndarray, edges: np.ndarray, *,
                     frame: str = "yaw", noise_sigma: float = 0.0, dropout: float = 0.0,
                     fov_deg: float | None = None, rng: np.random.Generator | None = None,
                     stamp_s: float = 0.0, noise_shape: str = "gaussian"
                     ) -> list[BearingMeasurement]:
    """Bearings along `edges` (|E|, 2) = (observer, target) for (n, 3) positions, (n, 4) q."""
    if frame not in ("yaw", "body"):
        raise ValueError(f"frame must be 'yaw' or 'body', got {frame!r}")
    positions = np.asarray(positions, float)
    quaternions = np.asarray(quaternions, float)
    edges = np.asarray(edges, int).reshape(-1, 2)
    if len(edges) == 0:
        return []
    body = _camera_bearings(positions, quaternions, edges) \
        if frame == "body" or fov_deg is not None else None  # only for a camera or a cone
    if frame == "body" and body is not None:
        bearings = body
    else:
        bearings = edge_bearings(positions, np.asarray(yaw_from_quaternion(quaternions)), edges)
    keep = np.ones(len(edges), bool)
    if fov_deg is not None and body is not None:
        keep &= body[:, 0] >= np.cos(np.radians(fov_deg) / 2.0)
    if noise_sigma > 0.0:
        noise = draw_noise(_require_rng(rng, "bearing noise"), noise_sigma, bearings.shape,
                           noise_shape)
        noise -= np.einsum("ei,ei->e", noise, bearings)[:, None] * bearings
        bearings = bearings + noise
        bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
    if dropout > 0.0:
        keep &= _require_rng(rng, "bearing dropout").random(len(edges)) >= dropout
    return [BearingMeasurement(int(i), int(j), bearings[k].copy(), stamp_s, frame)
            for k, (i, j) in enumerate(edges) if keep[k]]


DETECTION_RANGE_M = 6.0
"""How far the camera detects a vehicle (its image is then a few pixels)."""
DETECTION_RANGE_NOISE = 0.1
"""Relative standard deviation of a detection's range from the vehicle's apparent size."""


def emulate_detections(positions: np.ndarray, quaternions: np.ndarray, fov_deg: float, *,
                       noise_sigma: float = 0.0, range_noise: float = DETECTION_RANGE_NOISE,
                       rng: np.random.Generator | None = None, stamp_s: float = 0.0,
                       observers: np.ndarray | None = None) -> list[Detection]:
    """Every vehicle inside each observer's camera cone (all of them, or the rows
    `observers`) and within DETECTION_RANGE_M: its body-frame bearing (emulate_bearings'
    noise) and a range from its apparent size."""
    positions = np.asarray(positions, float)
    n = len(positions)
    rows = range(n) if observers is None else np.asarray(observers, int).tolist()
    pairs = np.array([(i, j) for i in rows for j in range(n) if i != j], int).reshape(-1, 2)
    seen = emulate_bearings(positions, quaternions, pairs, frame="body", fov_deg=fov_deg,
                            noise_sigma=noise_sigma, rng=rng, stamp_s=stamp_s)
    out = []
    for m in seen:
        distance = float(np.linalg.norm(positions[m.target] - positions[m.observer]))
        if distance > DETECTION_RANGE_M:
            continue
        if range_noise > 0.0:
            distance *= max(1.0 + range_noise * float(
                _require_rng(rng, "detection range noise").normal()), 0.1)
        out.append(Detection(m.observer, m.target, m.bearing, distance, stamp_s))
    return out


def _camera_bearings(positions: np.ndarray, quaternions: np.ndarray, edges: np.ndarray
                     ) -> np.ndarray:
    """What each observer's body-fixed camera sees along `edges`: R(q_i)^T u_ij."""
    delta_world = positions[edges[:, 1]] - positions[edges[:, 0]]
    unit_world = delta_world / np.linalg.norm(delta_world, axis=1, keepdims=True)
    return np.einsum("eji,ej->ei", quat_to_rotation(quaternions[edges[:, 0]]), unit_world)


def rotation_vector_to_quaternion(rotation_vector: np.ndarray) -> np.ndarray:
    """exp of a rotation vector (..., 3) (axis * angle, rad) as a unit quaternion (..., 4)."""
    rv = np.asarray(rotation_vector, float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a -> 1/2 as a -> 0
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-300), 0.5)
    return np.concatenate([np.cos(half), rv * scale], axis=-1)


# Coefficients of q_a d_b in q (x) [0, d] (a: qw..qz, b: dx..dz), shape (12, 4).
_PRODUCT_TERMS = np.zeros((4, 3, 4))
for _a, _b, _c, _k in [(1, 0, 0, -1), (2, 1, 0, -1), (3, 2, 0, -1), (0, 0, 1, 1), (2, 2, 1, 1),
                       (3, 1, 1, -1), (0, 1, 2, 1), (1, 2, 2, -1), (3, 0, 2, 1), (0, 2, 3, 1),
                       (1, 1, 3, 1), (2, 0, 3, -1)]:
    _PRODUCT_TERMS[_a, _b, _c] = _k
_PURE_PRODUCT = _PRODUCT_TERMS.reshape(12, 4)


def rotate_quaternions_small(quaternions: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """q (x) exp(delta) to second order, renormalised: (n, 4), (n, 3) -> (n, 4).

    Fast form for the inner loops' attitude noise (error O(|delta|^3), 1e-4 rad at 0.05)."""
    n = quaternions.shape[0]
    outer = (quaternions[:, :, None] * (0.5 * rotation_vector)[:, None, :]).reshape(n, 12)
    q = quaternions * (1.0 - 0.125 * np.einsum("ij,ij->i", rotation_vector,
                                               rotation_vector))[:, None]
    q += outer @ _PURE_PRODUCT
    return q / np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]


def perturb_quaternions(quaternions: np.ndarray, sigma_rad: float,
                        rng: np.random.Generator, shape: str = "gaussian") -> np.ndarray:
    """q (x) exp(delta), delta ~ N(0, sigma^2 I3) a body-frame rotation vector (shape
    'uniform': each component uniform of full width sigma_rad)."""
    quaternions = np.asarray(quaternions, float)
    delta = draw_noise(rng, sigma_rad, quaternions.shape[:-1] + (3,), shape)
    return quat_multiply(quaternions, rotation_vector_to_quaternion(delta))


def yaw_estimates(quaternions: np.ndarray, yaw_bias_rad: np.ndarray | float = 0.0, *,
                  noise_sigma_rad: float = 0.0,
                  rng: np.random.Generator | None = None) -> np.ndarray:
    """Each agent's estimate of its own yaw (8): true yaw + per-agent bias (+ white noise)."""
    yaws = np.asarray(yaw_from_quaternion(quaternions), float) + np.asarray(yaw_bias_rad, float)
    if noise_sigma_rad > 0.0:
        yaws = yaws + _require_rng(rng, "yaw noise").normal(0.0, noise_sigma_rad, yaws.shape)
    return np.asarray(wrap_angle(yaws), float)

