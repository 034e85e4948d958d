"""The bearing rigidity matrix, rigidity test and trivial motions against independent math."""

from __future__ import annotations

import numpy as np
import pytest

from formation.bearings import edge_bearings
from formation.quaternion import rot_z
from formation.rigidity import rigidity_matrix, rigidity_report, trivial_motion_basis
from formation.spec import load_formation
from formation.trivial import TrivialMotion, map_trivial_motion
from tests.conftest import FORMATIONS


def stacked_bearings_after(positions, yaws, edges, velocities_yaw, yaw_rates, h):
    """Bearings after moving every agent for time h with yaw-frame velocity and yaw rate."""
    world_velocities = np.einsum("nab,nb->na", rot_z(yaws), velocities_yaw)
    return edge_bearings(positions + h * world_velocities, yaws + h * yaw_rates, edges).ravel()


def random_configuration(spec, rng):
    positions = spec.positions + rng.normal(0.0, 0.4, spec.positions.shape)
    yaws = spec.yaws_rad + rng.normal(0.0, 0.5, spec.n)
    return positions, yaws


@pytest.mark.parametrize("path", FORMATIONS, ids=lambda p: p.stem)
def test_rigidity_matrix_equals_finite_difference_jacobian(path):
    spec = load_formation(path)
    rng = np.random.default_rng(7)
    for _ in range(5):
        positions, yaws = random_configuration(spec, rng)
        b = rigidity_matrix(positions, yaws, spec.edges)
        h = 1e-6
        jacobian = np.zeros_like(b)
        for col in range(4 * spec.n):
            agent, component = divmod(col, 4)
            velocities, yaw_rates = np.zeros((spec.n, 3)), np.zeros(spec.n)
            if component < 3:
                velocities[agent, component] = 1.0
            else:
                yaw_rates[agent] = 1.0
            plus = stacked_bearings_after(positions, yaws, spec.edges, velocities, yaw_rates, h)
            minus = stacked_bearings_after(positions, yaws, spec.edges, velocities, yaw_rates, -h)
            jacobian[:, col] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(b, jacobian, rtol=1e-5, atol=1e-5 * np.abs(b).max())


@pytest.mark.parametrize("path", FORMATIONS, ids=lambda p: p.stem)
def test_shipped_formation_is_rigid_with_five_dimensional_kernel(path):
    spec = load_formation(path)
    report = rigidity_report(spec.positions, spec.yaws_rad, spec.edges)
    assert report.rigid, report
    b = rigidity_matrix(spec.positions, spec.yaws_rad, spec.edges)
    singular = np.linalg.svd(b, compute_uv=False)
    kernel_dim = 4 * spec.n - int(np.sum(singular > 1e-9))
    assert kernel_dim == 5
    assert report.lambda6 > 1e-6


@pytest.mark.parametrize("path", FORMATIONS, ids=lambda p: p.stem)
def test_trivial_motions_give_zero_bearing_rate(path):
    spec = load_formation(path)
    positions, yaws = random_configuration(spec, np.random.default_rng(3))
    b = rigidity_matrix(positions, yaws, spec.edges)
    basis = trivial_motion_basis(positions, yaws)
    np.testing.assert_allclose(b @ basis, 0.0, atol=1e-12)
    motions = [
        TrivialMotion(velocity_world=(1.0, 0.0, 0.0)),
        TrivialMotion(velocity_world=(0.0, -0.7, 0.3)),
        TrivialMotion(yaw_rate_rad_s=0.4),
        TrivialMotion(scale_rate_m_s=0.5),
        TrivialMotion(velocity_world=(0.2, 0.1, -0.1), yaw_rate_rad_s=-0.3, scale_rate_m_s=0.2),
    ]
    for motion in motions:
        velocities_yaw, yaw_rates = map_trivial_motion(motion, positions, yaws)
        stacked = np.column_stack([velocities_yaw, yaw_rates]).ravel()
        np.testing.assert_allclose(b @ stacked, 0.0, atol=1e-12)


def test_scale_rate_changes_mean_distance_at_that_rate():
    from formation.trivial import formation_scale

    spec = load_formation(FORMATIONS[0])
    velocities_yaw, _ = map_trivial_motion(TrivialMotion(scale_rate_m_s=0.5), spec.positions,
                                           spec.yaws_rad)
    world = np.einsum("nab,nb->na", rot_z(spec.yaws_rad), velocities_yaw)
    h = 1e-4
    rate = (formation_scale(spec.positions + h * world) - formation_scale(spec.positions)) / h
    assert rate == pytest.approx(0.5, rel=1e-3)


def test_chain_and_sparse_graphs_are_not_rigid():
    rng = np.random.default_rng(0)
    positions = rng.uniform(-2, 2, (4, 3))
    yaws = rng.uniform(-1, 1, 4)
    chain = np.array([[0, 1], [1, 2], [2, 3]])
    report = rigidity_report(positions, yaws, chain)
    assert not report.rigid and report.flexible_dof > 0
    sparse = np.array([[0, 1], [1, 2], [2, 0], [0, 3]])
    assert not rigidity_report(positions, yaws, sparse).rigid
    complete = np.array([[i, j] for i in range(4) for j in range(4) if i != j])
    assert rigidity_report(positions, yaws, complete).rigid
