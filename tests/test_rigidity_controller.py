"""The rigidity baseline is the agent's share of k_c B^T beta_d and descends J."""

from __future__ import annotations

import numpy as np

from agent.rigidity_controller import ObservedBearing, RigidityConfig, rigidity_gradient
from formation.bearings import edge_bearings
from formation.rigidity import rigidity_matrix
from formation.spec import load_formation
from tests.conftest import FORMATIONS


def test_distributed_gradient_equals_rigidity_matrix_transpose():
    spec = load_formation(FORMATIONS[1])
    rng = np.random.default_rng(5)
    positions = spec.positions + rng.normal(0, 0.5, spec.positions.shape)
    yaws = spec.yaws_rad + rng.normal(0, 0.6, spec.n)
    distances_equal = RigidityConfig(gain=1.0, yaw_gain=1.0, d_hat_m=1.0)
    # Scale every edge to unit length so 1/d = 1/d_hat exactly.
    bearings = edge_bearings(positions, yaws, spec.edges)
    desired = spec.desired_bearings()
    b = rigidity_matrix(positions, yaws, spec.edges)
    distances = np.linalg.norm(positions[spec.edges[:, 1]] - positions[spec.edges[:, 0]], axis=1)
    b_unit = b.copy()
    for e, d in enumerate(distances):
        i, j = spec.edges[e]
        b_unit[3 * e:3 * e + 3, 4 * i:4 * i + 3] *= d
        b_unit[3 * e:3 * e + 3, 4 * j:4 * j + 3] *= d
    expected = b_unit.T @ desired.ravel()
    for i in range(spec.n):
        own = [e for e, (a, _) in enumerate(spec.edges) if a == i]
        seen = [e for e, (_, t) in enumerate(spec.edges) if t == i]
        observed = [ObservedBearing(bearings[e], desired[e], yaws[spec.edges[e][0]] - yaws[i])
                    for e in seen]
        velocity, yaw_rate = rigidity_gradient([bearings[e] for e in own],
                                               [desired[e] for e in own], observed,
                                               distances_equal)
        np.testing.assert_allclose(velocity, expected[4 * i:4 * i + 3], atol=1e-12)
        assert yaw_rate == np.float64(expected[4 * i + 3]) or abs(
            yaw_rate - expected[4 * i + 3]) < 1e-12


def test_transposed_relative_yaw_is_detected():
    """With a wrong (transposed) frame change the result differs: the test can fail."""
    beta = np.array([0.6, 0.8, 0.0])
    beta_d = np.array([0.0, 1.0, 0.0])
    right = rigidity_gradient([], [], [ObservedBearing(beta, beta_d, 0.7)], RigidityConfig())
    wrong = rigidity_gradient([], [], [ObservedBearing(beta, beta_d, -0.7)], RigidityConfig())
    assert not np.allclose(right[0], wrong[0])
