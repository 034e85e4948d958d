"""ENU/FLU <-> NED/FRD conversions (formation/frames.py) round trip and agree with each other."""

from __future__ import annotations

import numpy as np

from formation.frames import (
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from formation.quaternion import (
    quat_derivative_body_rates,
    quat_from_euler,
    quat_normalize,
    quat_to_rotation,
    yaw_from_quaternion,
)

RNG = np.random.default_rng(7)


def random_quaternions(n: int) -> np.ndarray:
    return quat_normalize(RNG.standard_normal((n, 4)))


def same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(quat_to_rotation(a), quat_to_rotation(b), atol=1e-12))


def test_vectors_round_trip_both_ways():
    v = RNG.standard_normal((50, 3))
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)
    assert np.allclose(enu_to_ned(ned_to_enu(v)), v)
    assert np.allclose(frd_to_flu(flu_to_frd(v)), v)
    assert np.allclose(flu_to_frd(frd_to_flu(v)), v)
    assert np.allclose(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])  # east, north, up
    assert np.allclose(flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


def test_quaternions_round_trip_both_ways():
    for q in random_quaternions(50):
        assert same_rotation(quat_ned_frd_to_enu_flu(quat_enu_flu_to_ned_frd(q)), q)
        assert same_rotation(quat_enu_flu_to_ned_frd(quat_ned_frd_to_enu_flu(q)), q)


def test_quaternion_conversion_agrees_with_vector_conversion():
    """A body vector mapped to the world gives the same physical vector in both frame pairs."""
    for q_enu_flu in random_quaternions(20):
        v_flu = RNG.standard_normal(3)
        v_enu = quat_to_rotation(q_enu_flu) @ v_flu
        v_ned = quat_to_rotation(quat_enu_flu_to_ned_frd(q_enu_flu)) @ flu_to_frd(v_flu)
        assert np.allclose(ned_to_enu(v_ned), v_enu)


def test_yaw_conversion_matches_quaternion_yaw():
    for yaw_enu in np.linspace(-3.0, 3.0, 13):
        q_enu = quat_from_euler(0.0, 0.0, yaw_enu)
        heading_ned = float(yaw_from_quaternion(quat_enu_flu_to_ned_frd(q_enu)))
        assert np.isclose(np.cos(heading_ned - yaw_enu_to_ned(yaw_enu)), 1.0)
        assert np.isclose(np.cos(yaw_ned_to_enu(yaw_enu_to_ned(yaw_enu)) - yaw_enu), 1.0)
    assert np.isclose(yaw_enu_to_ned(0.0), np.pi / 2)  # facing east: heading 90 deg


def test_positive_enu_yaw_rate_turns_counter_clockwise_in_both_frames():
    """+z FLU rate (counter-clockwise from above) is a negative FRD yaw rate: the NED heading
    decreases while the ENU yaw increases, and both integrations describe the same attitude."""
    q_enu = quat_from_euler(0.1, -0.2, 0.3)
    q_ned = quat_enu_flu_to_ned_frd(q_enu)
    rates_flu = np.array([0.0, 0.0, 0.5])
    rates_frd = flu_to_frd(rates_flu)
    assert rates_frd[2] < 0.0
    yaw0, heading0 = float(yaw_from_quaternion(q_enu)), float(yaw_from_quaternion(q_ned))
    for _ in range(200):
        q_enu = quat_normalize(q_enu + 0.005 * quat_derivative_body_rates(q_enu, rates_flu))
        q_ned = quat_normalize(q_ned + 0.005 * quat_derivative_body_rates(q_ned, rates_frd))
    assert float(yaw_from_quaternion(q_enu)) > yaw0 + 0.3
    assert float(yaw_from_quaternion(q_ned)) < heading0 - 0.3
    assert np.allclose(quat_to_rotation(quat_ned_frd_to_enu_flu(q_ned)), quat_to_rotation(q_enu),
                       atol=1e-9)
