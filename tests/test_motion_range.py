"""Bearing-only ranges from known relative motion (agent/motion_range.py), against the
geometry they come from: noise-free exactness, the unobservable constant bearing, and the
stated standard deviation against the spread of noisy fixes."""

from __future__ import annotations

import numpy as np
import pytest

from agent.motion_range import MotionRanging

RATE_HZ, WINDOW_S = 30.0, 0.6


def _feed(ranging: MotionRanging, start: np.ndarray, velocity: np.ndarray,
          noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Relative positions start + velocity t at RATE_HZ over WINDOW_S; returns the last."""
    times = np.arange(0.0, WINDOW_S, 1 / RATE_HZ)
    for t in times:
        r = start + velocity * t
        u = r / np.linalg.norm(r)
        if noise and rng is not None:
            u = u + rng.normal(scale=noise, size=3)
        ranging.add(7, float(t), u, velocity)
    return start + velocity * times[-1]


def test_noise_free_directions_and_motion_give_the_exact_distance() -> None:
    ranging = MotionRanging(window_s=WINDOW_S + 0.01)
    last = _feed(ranging, np.array([1.5, 0.4, 0.2]), np.array([-0.5, 1.5, 0.1]))
    fix = ranging.fix(7, WINDOW_S - 1 / RATE_HZ)
    assert fix is not None
    assert fix.distance_m == pytest.approx(float(np.linalg.norm(last)), rel=1e-9)
    later = ranging.fix(7, WINDOW_S - 1 / RATE_HZ + 0.1)  # brought to now with v
    assert later is not None
    assert later.distance_m == pytest.approx(
        float(np.linalg.norm(last + 0.1 * np.array([-0.5, 1.5, 0.1]))), rel=1e-9)


def test_a_constant_bearing_does_not_fix_the_distance() -> None:
    """Closing straight in: the direction never turns, the range is unobservable."""
    ranging = MotionRanging(window_s=WINDOW_S + 0.01)
    _feed(ranging, np.array([2.0, 0.0, 0.0]), np.array([-2.0, 0.0, 0.0]))
    assert ranging.fix(7, WINDOW_S) is None
    assert ranging.fix(8, WINDOW_S) is None  # nothing held


def test_noisy_fixes_scatter_as_their_stated_std() -> None:
    """200 draws at the simulator's bearing noise (0.05 per axis): the fixes' errors over
    their stated std have a spread near 1, and about 95 % lie within 2 std."""
    rng = np.random.default_rng(11)
    start, velocity = np.array([1.2, 0.0, 0.0]), np.array([0.0, 1.5, 0.0])
    normalised = []
    for _ in range(200):
        ranging = MotionRanging(window_s=WINDOW_S + 0.01, bearing_noise_rad=0.05)
        last = _feed(ranging, start, velocity, 0.05, rng)
        fix = ranging.fix(7, WINDOW_S - 1 / RATE_HZ)
        if fix is not None:
            normalised.append((fix.distance_m - float(np.linalg.norm(last))) / fix.std_m)
    assert len(normalised) > 150
    within = float(np.mean(np.abs(normalised) <= 2.0))
    assert 0.85 <= within <= 1.0, within
    assert 0.6 < float(np.std(normalised)) < 1.5


def test_inconsistent_motion_is_refused_not_believed() -> None:
    """The plan says the other is still while it flies 2 m/s across: refused."""
    ranging = MotionRanging(window_s=WINDOW_S + 0.01, bearing_noise_rad=0.01)
    times = np.arange(0.0, WINDOW_S, 1 / RATE_HZ)
    for t in times:
        r = np.array([1.0, 0.0, 0.0]) + np.array([0.0, 2.0, 0.0]) * t
        ranging.add(7, float(t), r / np.linalg.norm(r), np.array([0.3, 0.0, 0.0]))
    assert ranging.fix(7, float(times[-1])) is None


def test_bad_samples_are_ignored() -> None:
    ranging = MotionRanging()
    ranging.add(7, 0.0, np.array([np.nan, 0.0, 0.0]), np.zeros(3))
    ranging.add(7, 0.1, np.zeros(3), np.zeros(3))
    ranging.add(7, float("inf"), np.array([1.0, 0.0, 0.0]), np.zeros(3))
    assert ranging.fix(7, 0.2) is None
    with pytest.raises(ValueError):
        MotionRanging(window_s=0.0)
