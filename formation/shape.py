"""The formation's current shape from its measured bearings (bearing rigidity), at a scale.

For a framework that is infinitesimally bearing rigid the bearings fix the positions up to a
translation and a scale (Zhao and Zelazo, "Bearing rigidity theory"): p solves
P(g_ij) (p_j - p_i) = 0 for every measured edge, P(g) = I - g g^T, so p spans, with the
three translations, the null space of the bearing Laplacian L = sum_ij E_ij^T P(g_ij) E_ij
(E_ij p = p_j - p_i). With noisy bearings p is the eigenvector of L, restricted to zero
centroid, of the smallest eigenvalue; its sign is the one that puts most p_j - p_i along
g_ij, its scale the formation's measured scale s_F (the mean pairwise distance, which the
ground station sends). Every pairwise distance follows, edges or not.

The shape is refused (None) when the measured edges do not fix it: a second eigenvalue
not well above the first (a bearing left out, a non-rigid graph, aligned agents); and,
since with noisy bearings that test can pass on a graph that is not rigid, when the measured
edges are not rigid at the recovered positions themselves (their noise-free Laplacian) or
two recovered agents (nearly) coincide.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

RIGIDITY_GAP = 5.0
"""The second-smallest eigenvalue must be this many times the smallest (and > MIN_LAMBDA2)."""
MIN_LAMBDA2 = 1e-3
STRUCTURAL_LAMBDA2 = 1e-3
"""_rigid_at: the second eigenvalue over the largest (a rigid framework's is far above)."""
MIN_GAP_SHARE = 0.05
"""A recovered shape with two agents closer than this share of the mean pairwise distance
is refused (a degenerate null vector, e.g. a rigid part collapsed to a point)."""


def shape_from_bearings(n: int, bearings_world: Mapping[tuple[int, int], np.ndarray],
                        scale_m: float) -> np.ndarray | None:
    """(n, 3) positions, zero centroid, mean pairwise distance scale_m, from world-frame unit
    bearings g_ij (i to j, by index); None when the bearings do not fix the shape."""
    if n < 2 or not bearings_world or not np.isfinite(scale_m) or scale_m <= 0:
        return None
    laplacian = _bearing_laplacian(n, bearings_world)
    translations = np.kron(np.ones((n, 1)), np.eye(3)) / np.sqrt(n)
    basis = np.linalg.svd(np.eye(3 * n) - translations @ translations.T)[0][:, : 3 * n - 3]
    values, vectors = np.linalg.eigh(basis.T @ laplacian @ basis)
    if len(values) < 2 or values[1] < max(RIGIDITY_GAP * max(values[0], 0.0), MIN_LAMBDA2):
        return None
    positions = (basis @ vectors[:, 0]).reshape(n, 3)
    along = sum(float(np.dot(g, positions[j] - positions[i]))
                for (i, j), g in bearings_world.items())
    if along < 0:
        positions = -positions
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)[np.triu_indices(n, 1)]
    mean_gap = float(gaps.mean())
    if mean_gap <= 0 or float(gaps.min()) < MIN_GAP_SHARE * mean_gap \
            or not _rigid_at(positions, list(bearings_world), basis):
        return None
    return positions * scale_m / mean_gap


def _rigid_at(positions: np.ndarray, edges: list[tuple[int, int]], basis: np.ndarray) -> bool:
    """Whether the measured edges are infinitesimally bearing rigid at the recovered
    positions: their noise-free bearing Laplacian has one zero eigenvalue past the
    translations (the scale), the next well above it. With noisy bearings the eigenvalue
    test above can pass on a graph that is not rigid (an agent held by one line of sight
    slides along it at no cost, and the smallest eigenvector then mixes in that slide)."""
    laplacian = _bearing_laplacian(len(positions), {
        (i, j): positions[j] - positions[i] for i, j in edges})
    values = np.linalg.eigvalsh(basis.T @ laplacian @ basis)
    return bool(values[1] > STRUCTURAL_LAMBDA2 * max(float(values[-1]), 1e-12))


def _bearing_laplacian(n: int, bearings: Mapping[tuple[int, int], np.ndarray]) -> np.ndarray:
    """sum_ij E_ij^T P(g_ij) E_ij over the (i, j) -> g_ij given (normalised here)."""
    laplacian = np.zeros((3 * n, 3 * n))
    for (i, j), g in bearings.items():
        g = np.asarray(g, float) / np.linalg.norm(g)
        block = np.eye(3) - np.outer(g, g)
        for a, sa in ((i, -1.0), (j, 1.0)):
            for b, sb in ((i, -1.0), (j, 1.0)):
                laplacian[3 * a: 3 * a + 3, 3 * b: 3 * b + 3] += sa * sb * block
    return laplacian
