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
not well above the first (a bearing left out, a non-rigid graph, aligned agents).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

RIGIDITY_GAP = 5.0
"""The second-smallest eigenvalue must be this many times the smallest (and > MIN_LAMBDA2)."""
MIN_LAMBDA2 = 1e-3


def shape_from_bearings(n: int, bearings_world: Mapping[tuple[int, int], np.ndarray],
                        scale_m: float) -> np.ndarray | None:
    """(n, 3) positions, zero centroid, mean pairwise distance scale_m, from world-frame unit
    bearings g_ij (i to j, by index); None when the bearings do not fix the shape."""
    if n < 2 or not bearings_world or not np.isfinite(scale_m) or scale_m <= 0:
        return None
    laplacian = np.zeros((3 * n, 3 * n))
    for (i, j), g in bearings_world.items():
        g = np.asarray(g, float) / np.linalg.norm(g)
        block = np.eye(3) - np.outer(g, g)
        for a, sa in ((i, -1.0), (j, 1.0)):
            for b, sb in ((i, -1.0), (j, 1.0)):
                laplacian[3 * a: 3 * a + 3, 3 * b: 3 * b + 3] += sa * sb * block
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
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    mean_gap = float(gaps[np.triu_indices(n, 1)].mean())
    if mean_gap <= 0:
        return None
    return positions * scale_m / mean_gap
