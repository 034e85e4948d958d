"""Bearing rigidity in R3 x S1 (9)-(11) for directed graphs.

Velocities are yaw-frame: u_i = Rz(psi_i)^T p_i'. Columns of B are ordered per agent as
[u_x, u_y, u_z, psi'], so B has shape (3|E|, 4n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation.bearings import edge_bearings, edge_distances
from formation.quaternion import rot_z

E3 = np.array([0.0, 0.0, 1.0])
TRIVIAL_MOTIONS = 5
RANK_TOLERANCE = 1e-9


def rigidity_matrix(positions: np.ndarray, yaws: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """B such that d/dt stack(beta_ij) = B @ stack([u_i, psi_i'])."""
    positions = np.asarray(positions, float)
    yaws = np.asarray(yaws, float)
    edges = np.asarray(edges, int).reshape(-1, 2)
    n = len(positions)
    b = np.zeros((3 * len(edges), 4 * n))
    bearings = edge_bearings(positions, yaws, edges)
    distances = edge_distances(positions, edges)
    for e, ((i, j), beta, d) in enumerate(zip(edges, bearings, distances, strict=True)):
        projector = np.eye(3) - np.outer(beta, beta)
        rows = slice(3 * e, 3 * e + 3)
        b[rows, 4 * i : 4 * i + 3] = -projector / d
        b[rows, 4 * j : 4 * j + 3] = projector @ rot_z(yaws[j] - yaws[i]) / d
        b[rows, 4 * i + 3] = np.cross(beta, E3)
    return b


def trivial_motion_basis(positions: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """The five trivial motions (11) as columns of a (4n, 5) matrix in yaw-frame velocities.

    Order: translation x, y, z in the world, rotation about z0, scaling about the centroid.
    """
    positions = np.asarray(positions, float)
    yaws = np.asarray(yaws, float)
    n = len(positions)
    offsets = positions - positions.mean(axis=0)
    basis = np.zeros((4 * n, TRIVIAL_MOTIONS))
    for i in range(n):
        rz_t = rot_z(yaws[i]).T
        rows = slice(4 * i, 4 * i + 3)
        basis[rows, 0:3] = rz_t
        basis[rows, 3] = rz_t @ np.cross(E3, offsets[i])
        basis[4 * i + 3, 3] = 1.0
        basis[rows, 4] = rz_t @ offsets[i]
    return basis


@dataclass(frozen=True)
class RigidityReport:
    n: int
    edges: int
    rank: int
    required_rank: int
    lambda6: float
    rigid: bool

    @property
    def flexible_dof(self) -> int:
        """Degrees of freedom beyond the five trivial motions."""
        return max(self.required_rank - self.rank, 0)

    def as_dict(self) -> dict:
        return {
            "n": self.n,
            "edges": self.edges,
            "rank": self.rank,
            "required_rank": self.required_rank,
            "lambda6": self.lambda6,
            "rigid": self.rigid,
        }


def rigidity_report(positions: np.ndarray, yaws: np.ndarray, edges: np.ndarray) -> RigidityReport:
    """Infinitesimal rigidity test rank(B) = 4n - 5 and the rigidity eigenvalue lambda_6."""
    n = len(positions)
    b = rigidity_matrix(positions, yaws, edges)
    eigenvalues = np.sort(np.linalg.eigvalsh(b.T @ b))
    singular = np.linalg.svd(b, compute_uv=False) if b.size else np.zeros(0)
    scale = max(singular[0] if len(singular) else 1.0, 1.0)
    rank = int(np.sum(singular > RANK_TOLERANCE * scale * max(b.shape)))
    lambda6 = float(eigenvalues[TRIVIAL_MOTIONS]) if len(eigenvalues) > TRIVIAL_MOTIONS else 0.0
    required = 4 * n - TRIVIAL_MOTIONS
    return RigidityReport(
        n=n, edges=len(np.asarray(edges).reshape(-1, 2)), rank=rank, required_rank=required,
        lambda6=lambda6, rigid=rank == required,
    )
