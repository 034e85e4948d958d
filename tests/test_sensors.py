"""Emulated bearings (6)-(7) and yaw estimates (simulator/sensors.py)."""

from __future__ import annotations

import numpy as np
import pytest

from formation.bearings import body_to_yaw_frame, edge_bearings
from formation.quaternion import quat_from_euler, wrap_angle, yaw_from_quaternion
from simulator.sensors import emulate_bearings, yaw_estimates

RNG = np.random.default_rng(11)
N = 5
POSITIONS = RNG.uniform(-2.0, 2.0, (N, 3))
QUATERNIONS = quat_from_euler(RNG.uniform(-0.4, 0.4, N), RNG.uniform(-0.4, 0.4, N),
                              RNG.uniform(-np.pi, np.pi, N))
EDGES = np.array([(i, j) for i in range(N) for j in range(N) if i != j])


def as_array(measurements) -> np.ndarray:
    return np.array([m.bearing for m in measurements])


def test_yaw_frame_bearings_match_formation_bearings_without_noise():
    got = emulate_bearings(POSITIONS, QUATERNIONS, EDGES, frame="yaw", stamp_s=1.5)
    assert [(m.observer, m.target) for m in got] == [tuple(e) for e in EDGES]
    assert all(m.frame == "yaw" and m.stamp_s == 1.5 for m in got)
    expected = edge_bearings(POSITIONS, np.asarray(yaw_from_quaternion(QUATERNIONS)), EDGES)
    np.testing.assert_allclose(as_array(got), expected, atol=1e-12)


def test_body_frame_bearings_reprojected_equal_yaw_frame_bearings():
    body = emulate_bearings(POSITIONS, QUATERNIONS, EDGES, frame="body")
    yaw = emulate_bearings(POSITIONS, QUATERNIONS, EDGES, frame="yaw")
    assert all(m.frame == "body" for m in body)
    reprojected = [body_to_yaw_frame(m.bearing, QUATERNIONS[m.observer]) for m in body]
    np.testing.assert_allclose(reprojected, as_array(yaw), atol=1e-12)
    # with roll and pitch the body frame differs from the yaw frame
    assert not np.allclose(as_array(body), as_array(yaw), atol=1e-3)


def test_noise_is_across_the_line_of_sight_with_the_requested_size():
    positions = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    q = quat_from_euler(np.zeros(2), np.zeros(2), np.zeros(2))
    edges = np.tile([[0, 1]], (4000, 1))
    sigma = 0.05
    got = as_array(emulate_bearings(positions, q, edges, noise_sigma=sigma,
                                    rng=np.random.default_rng(0)))
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    # true bearing is +x: noise shows up in y and z only (to first order)
    assert got[:, 1:].std(axis=0) == pytest.approx([sigma, sigma], rel=0.1)
    assert abs(got[:, 1:].mean()) < 0.005
    again = as_array(emulate_bearings(positions, q, edges, noise_sigma=sigma,
                                      rng=np.random.default_rng(0)))
    assert np.array_equal(got, again)


def test_dropout_removes_the_requested_share():
    edges = np.tile(EDGES, (200, 1))
    kept = emulate_bearings(POSITIONS, QUATERNIONS, edges, dropout=0.3,
                            rng=np.random.default_rng(1))
    assert len(kept) / len(edges) == pytest.approx(0.7, abs=0.03)
    assert emulate_bearings(POSITIONS, QUATERNIONS, EDGES, dropout=1.0,
                            rng=np.random.default_rng(1)) == []


def test_field_of_view_is_a_cone_about_body_x():
    positions = np.array([[0.0, 0.0, 1.0], [2.0, 0.5, 1.0], [-2.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    q = quat_from_euler(np.zeros(4), np.zeros(4), np.zeros(4))
    edges = np.array([[0, 1], [0, 2], [0, 3]])
    seen = emulate_bearings(positions, q, edges, fov_deg=90.0)
    assert [m.target for m in seen] == [1]
    seen_wide = emulate_bearings(positions, q, edges, fov_deg=181.0)
    assert [m.target for m in seen_wide] == [1, 3]
    # turning the observer to face -x swaps what it sees
    q_back = q.copy()
    q_back[0] = quat_from_euler(0.0, 0.0, np.pi)
    assert [m.target for m in emulate_bearings(positions, q_back, edges, fov_deg=90.0)] == [2]


def test_noise_or_dropout_without_generator_is_refused():
    with pytest.raises(ValueError, match="Generator"):
        emulate_bearings(POSITIONS, QUATERNIONS, EDGES, noise_sigma=0.1)
    with pytest.raises(ValueError, match="frame"):
        emulate_bearings(POSITIONS, QUATERNIONS, EDGES, frame="camera")


def test_yaw_estimates_add_per_agent_bias():
    bias = np.linspace(-0.2, 0.3, N)
    got = yaw_estimates(QUATERNIONS, bias)
    np.testing.assert_allclose(got, wrap_angle(yaw_from_quaternion(QUATERNIONS) + bias),
                               atol=1e-12)
    noisy = yaw_estimates(QUATERNIONS, bias, noise_sigma_rad=0.01, rng=np.random.default_rng(2))
    assert 0.0 < np.abs(noisy - got).max() < 0.05


def test_by_observer_groups_bearings_and_detections_in_their_order() -> None:
    from simulator.sensors import by_observer, emulate_bearings, emulate_detections

    positions = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.1, 1.0], [0.0, 1.0, 1.0]])
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (4, 1))
    edges = np.array([[0, 1], [2, 0], [0, 3], [2, 1]])
    measured = emulate_bearings(positions, quaternions, edges)
    groups = by_observer(measured)
    assert sorted(groups) == [0, 2]
    assert [m.target for m in groups[0]] == [1, 3] and [m.target for m in groups[2]] == [0, 1]
    seen = emulate_detections(positions, quaternions, 120.0, range_noise=0.0)
    assert by_observer(seen) == {o: [d for d in seen if d.observer == o]
                                 for o in dict.fromkeys(d.observer for d in seen)}
