"""Trivial motions of a formation and the mapping (12) to each agent's velocity and yaw rate.

Convention (documented choice, see docs/math.md): a positive scale rate s_F' expands the
formation, and the offset from the centroid is divided by the current scale s_F so that the
mean inter-agent distance changes at exactly s_F'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation.quaternion import rot_z

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class TrivialMotion:
    """A desired trivial motion M_d of the whole formation."""

    velocity_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """v_F in m/s, world frame."""
    yaw_rate_rad_s: float = 0.0
    """psi_F', rad/s, about z0."""
    scale_rate_m_s: float = 0.0
    """s_F', m/s: rate of change of the mean inter-agent distance (positive expands)."""

    def as_array(self) -> np.ndarray:
        return np.array([*self.velocity_world, self.yaw_rate_rad_s, self.scale_rate_m_s])

    @property
    def is_still(self) -> bool:
        """No motion at all: (12) gives every agent zero velocity (agents skip the algebra)."""
        return self.yaw_rate_rad_s == 0.0 and self.scale_rate_m_s == 0.0 \
            and all(v == 0.0 for v in self.velocity_world)


def formation_scale(positions: np.ndarray) -> float:
    """s_F: the mean distance over all pairs of agents."""
    positions = np.asarray(positions, float)
    n = len(positions)
    if n < 2:
        return 1.0
    i, j = np.triu_indices(n, 1)
    return float(np.mean(np.linalg.norm(positions[i] - positions[j], axis=1)))


def closest_pair(positions: np.ndarray) -> tuple[float, int, int]:
    """The smallest distance between two of the positions, and that pair's indices (inf,
    0, 0 for fewer than two)."""
    positions = np.asarray(positions, float)
    if len(positions) < 2:
        return math.inf, 0, 0
    i, j = np.triu_indices(len(positions), 1)
    gaps = np.linalg.norm(positions[i] - positions[j], axis=1)
    k = int(np.argmin(gaps))
    return float(gaps[k]), int(i[k]), int(j[k])


def agent_velocity_world(
    motion: TrivialMotion, offset_from_centroid_world: np.ndarray, scale_m: float
) -> np.ndarray:
    """(12) before the yaw-frame rotation: v_F + psi_F' z0 x r + (s_F'/s_F) r."""
    r = np.asarray(offset_from_centroid_world, float)
    return (
        np.asarray(motion.velocity_world, float)
        + motion.yaw_rate_rad_s * _z_cross(r)
        + (motion.scale_rate_m_s / max(scale_m, 1e-6)) * r
    )


def _z_cross(r: np.ndarray) -> np.ndarray:
    """z0 x r: np.cross(E3, r), for one vector with np.cross's own arithmetic, term by term
    (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0 with a = (0, 0, 1)), without its overhead."""
    if r.shape != (3,):
        return np.cross(E3, r)
    r0, r1, r2 = r.tolist()
    return np.array([0.0 * r2 - 1.0 * r1, 1.0 * r0 - 0.0 * r2, 0.0 * r1 - 0.0 * r0])


def map_trivial_motion(
    motion: TrivialMotion, positions: np.ndarray, yaws: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(12) for all agents: yaw-frame velocities (n, 3) and yaw rates (n,)."""
    positions = np.asarray(positions, float)
    offsets = positions - positions.mean(axis=0)
    scale = formation_scale(positions)
    velocities_yaw = np.array(
        [rot_z(psi).T @ agent_velocity_world(motion, r, scale) for r, psi in zip(offsets, yaws)]
    )
    return velocities_yaw, np.full(len(positions), motion.yaw_rate_rad_s)
