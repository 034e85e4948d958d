"""Error metrics reproduce the paper's Table I; bearings and quaternion helpers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation.bearings import bearing_body, bearing_yaw, body_to_yaw_frame, edge_bearings
from formation.metrics import (
    FINAL_WINDOW_S,
    TABLE_I,
    THRESHOLD_DEG,
    THRESHOLD_ERROR,
    angle_deg_to_error,
    error_to_angle_deg,
    final_error,
    frame_error,
    normalized_bearing_error,
    time_to_threshold,
    within_threshold,
)
from formation.quaternion import (
    euler_from_quaternion,
    quat_from_euler,
    quat_multiply,
    quat_to_rotation,
    rot_z,
    yaw_from_quaternion,
)
from formation.spec import load_formation, resolve_formation


@pytest.mark.parametrize(("angle_deg", "printed_error"), TABLE_I)
def test_table_one_is_reproduced_to_two_decimals(angle_deg, printed_error):
    beta = np.array([1.0, 0.0, 0.0])
    rotated = rot_z(np.radians(angle_deg)) @ beta
    error = normalized_bearing_error(rotated[None], beta[None])
    assert round(error, 2) == pytest.approx(printed_error, abs=1e-9)
    assert round(float(angle_deg_to_error(angle_deg)), 2) == pytest.approx(printed_error)
    assert error_to_angle_deg(error) == pytest.approx(angle_deg, abs=1e-6)


def test_normalized_error_is_bounded_by_two():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(20, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    assert 0.0 <= normalized_bearing_error(a, -a) <= 2.0 + 1e-12
    assert normalized_bearing_error(a, -a) == pytest.approx(2.0)


def test_time_to_threshold_needs_the_error_to_stay_below():
    t = np.arange(6.0)
    assert time_to_threshold(t, np.array([1, 0.5, 0.01, 0.2, 0.01, 0.01]), 0.1) == 4.0
    assert time_to_threshold(t, np.ones(6), 0.1) is None
    assert time_to_threshold(t, np.full(6, 0.01), 0.1) == 0.0
    assert time_to_threshold(t, np.array([1, 0.05, 0.05, 0.05, 0.05, 0.2])) is None


def test_the_threshold_is_five_degrees():
    assert THRESHOLD_DEG == 5.0
    assert THRESHOLD_ERROR == pytest.approx(float(angle_deg_to_error(5.0)))
    assert within_threshold(THRESHOLD_ERROR) and not within_threshold(THRESHOLD_ERROR * 1.01)
    assert not within_threshold(None) and not within_threshold(float("nan"))


def test_final_error_is_the_mean_over_the_last_second():
    t = np.arange(0.0, 5.01, 0.1)
    e = np.where(t < 5.0 - FINAL_WINDOW_S - 1e-9, 1.0, 0.02)
    assert FINAL_WINDOW_S == 1.0
    assert final_error(t, e) == pytest.approx(0.02)
    assert final_error(t, np.r_[np.ones(len(t) - 1), 0.0]) == pytest.approx(10 / 11)
    assert final_error(np.zeros(0), np.zeros(0)) is None


def test_frame_error_matches_the_bearings_in_any_frame_order_and_needs_every_agent():
    spec = load_formation(resolve_formation("fig4-4"))
    rng = np.random.default_rng(3)
    positions = spec.positions + rng.normal(0.0, 0.3, spec.positions.shape)
    yaws = spec.yaws_rad + rng.normal(0.0, 0.2, spec.n)
    expected = normalized_bearing_error(edge_bearings(positions, yaws, spec.edges),
                                        spec.desired_bearings())
    order = rng.permutation(spec.n)
    ids = [spec.ids[k] for k in order] + [99]  # shuffled, and an agent not in the formation
    shuffled_positions = np.vstack([positions[order], [[9.0, 9.0, 9.0]]])
    shuffled_yaws = np.r_[yaws[order], 0.0]
    assert frame_error(ids, shuffled_positions, shuffled_yaws, spec.ids, spec.edges,
                       spec.desired_bearings()) == pytest.approx(expected)
    assert frame_error(ids[1:], shuffled_positions[1:], shuffled_yaws[1:], spec.ids,
                       spec.edges, spec.desired_bearings()) is None


angles = st.floats(-1.2, 1.2)


@given(angles, angles, st.floats(-3.1, 3.1))
def test_yaw_of_euler_quaternion(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert float(yaw_from_quaternion(q)) == pytest.approx(yaw, abs=1e-9)
    r, p, y = euler_from_quaternion(q)
    np.testing.assert_allclose([r, p, y], [roll, pitch, yaw], atol=1e-9)


@given(angles, angles, st.floats(-3.1, 3.1))
def test_body_bearing_reprojects_to_yaw_bearing(roll, pitch, yaw):
    p_i, p_j = np.array([0.3, -0.2, 1.0]), np.array([1.5, 0.7, 2.1])
    q = quat_from_euler(roll, pitch, yaw)
    reprojected = body_to_yaw_frame(bearing_body(p_i, q, p_j), q)
    np.testing.assert_allclose(reprojected, bearing_yaw(p_i, yaw, p_j), atol=1e-12)


def test_rotation_matrix_composes_like_the_hamilton_product():
    a, b = quat_from_euler(0.1, 0.2, 0.3), quat_from_euler(-0.4, 0.5, 1.3)
    np.testing.assert_allclose(quat_to_rotation(quat_multiply(a, b)),
                               quat_to_rotation(a) @ quat_to_rotation(b), atol=1e-12)
    np.testing.assert_allclose(quat_to_rotation(quat_from_euler(0, 0, 0.7)), rot_z(0.7),
                               atol=1e-12)
