"""Bearings brought to now from the agent's own motion (agent/bearing_age.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.bearing_age import (
    OwnMotionHistory,
    bearing_brought_to_now,
    observed_bearing_brought_to_now,
)
from agent.core import AgentCoreConfig
from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.metrics import THRESHOLD_DEG
from formation.quaternion import rot_z
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses


def yaw_frame_bearing(observer: np.ndarray, target: np.ndarray, yaw: float) -> np.ndarray:
    delta = target - observer
    return rot_z(yaw).T @ delta / np.linalg.norm(delta)


@pytest.mark.parametrize("age_s", [0.05, 0.15, 0.3])
def test_constant_motion_is_undone_exactly(age_s: float) -> None:
    """Observer at constant velocity and yaw rate, neighbour at the formation velocity: with
    the true distance the corrected bearing is the true bearing now."""
    v_own, v_formation = np.array([0.8, -0.4, 0.3]), np.array([0.2, 0.1, 0.0])
    yaw0, yaw_rate = 0.3, 0.9
    p_own0, p_target0 = np.array([0.0, 0.0, 1.5]), np.array([1.5, 1.0, 2.0])
    history = OwnMotionHistory()
    now = 10.0
    for t in np.arange(now - 0.5, now + 1e-9, 0.01):
        history.add(float(t), yaw0 + yaw_rate * (t - now), v_own)
    then = now - age_s

    def pose(t: float):
        return (p_own0 + v_own * (t - now), p_target0 + v_formation * (t - now),
                yaw0 + yaw_rate * (t - now))

    own_then, target_then, yaw_then = pose(then)
    measured = yaw_frame_bearing(own_then, target_then, yaw_then)
    distance_then = float(np.linalg.norm(target_then - own_then))
    corrected = bearing_brought_to_now(measured, then, now, distance_then, v_formation, history,
                                       max_age_s=0.3)
    own_now, target_now, yaw_now = pose(now)
    truth = yaw_frame_bearing(own_now, target_now, yaw_now)
    assert np.linalg.norm(corrected - truth) < 1e-9
    assert np.linalg.norm(measured - truth) > 0.02 * age_s / 0.05  # there was something to undo


def test_future_and_stale_stamps_do_not_extrapolate() -> None:
    history = OwnMotionHistory()
    for t in np.arange(0.0, 1.0, 0.01):
        history.add(float(t), 0.0, np.array([1.0, 0.0, 0.0]))
    beta = np.array([0.0, 1.0, 0.0])
    assert np.allclose(bearing_brought_to_now(beta, 1.2, 1.0, 2.0, np.zeros(3), history, 0.3),
                       beta)  # measured "after" now: a clock offset, left alone
    far = bearing_brought_to_now(beta, -50.0, 1.0, 2.0, np.zeros(3), history, 0.3)
    capped = bearing_brought_to_now(beta, 0.7, 1.0, 2.0, np.zeros(3), history, 0.3)
    assert np.allclose(far, capped)
    assert np.allclose(bearing_brought_to_now(beta, 0.5, 1.0, 2.0, np.zeros(3),
                                              OwnMotionHistory(), 0.3), beta)


def test_history_keeps_its_span_and_ignores_old_samples() -> None:
    history = OwnMotionHistory(span_s=0.5)
    for t in np.arange(0.0, 2.0, 0.1):
        history.add(float(t), 0.0, np.zeros(3))
    history.add(0.2, 1.0, np.ones(3))          # out of order: ignored
    assert len(history) == 6                   # 1.4 .. 1.9
    assert np.allclose(history.displacement_world(1.5, 1.9), 0.0)


@pytest.fixture(scope="module")
def pool() -> NmpcPool:
    return NmpcPool(VehicleParams(), lockstep_nmpc_config(50.0))


@pytest.mark.parametrize("bring_to_now, converges", [(True, True), (False, False)])
def test_the_correction_keeps_the_nmpc_converging_at_250ms_of_radio_delay(
        pool, bring_to_now: bool, converges: bool) -> None:
    """Lock-step fig4-3 with every radio message 250 ms late (own bearings 250 ms, neighbours'
    data 500 ms; the state onboard): measured 1.6-1.8 deg with the corrections (own and
    observed bearings), 13.3-13.5 deg (oscillating) without (seeds 0, 1). At 150 ms the
    shipped NMPC converges either way (2.2 deg without)."""
    spec = load_formation(resolve_formation("fig4-3"))
    setup = FlightSetup(controller="mpc", duration_s=15.0, seed=0, radio_delay_s=0.25,
                        core=AgentCoreConfig(bring_bearings_to_now=bring_to_now,
                                            bring_observed_bearings_to_now=bring_to_now))
    result = run_flight(spec, *initial_poses(spec, 0, 0.5, 20.0, False), setup,
                        VehicleParams(), pool)
    assert result.failure is None
    assert (result.final_error_deg <= THRESHOLD_DEG) == converges, result.final_error_deg


@pytest.mark.parametrize("age_s", [0.05, 0.3])
def test_an_observed_bearing_is_brought_to_now_exactly_for_constant_motion(age_s: float) -> None:
    """Observer k at the formation velocity with constant yaw; this agent at constant velocity
    and yaw rate: k's bearing of this agent, measured `age_s` ago, becomes the true direction
    k -> agent in the agent's yaw frame now."""
    v_own, v_formation = np.array([-0.6, 0.5, 0.2]), np.array([0.3, -0.2, 0.1])
    yaw0, yaw_rate, yaw_k = -0.4, -1.1, 1.2
    p_own0, p_k0 = np.array([0.5, -1.0, 2.0]), np.array([-1.0, 0.8, 1.2])
    history = OwnMotionHistory()
    now = 5.0
    for t in np.arange(now - 0.6, now + 1e-9, 0.01):
        history.add(float(t), yaw0 + yaw_rate * (t - now), v_own)
    then = now - age_s
    own_then, k_then = p_own0 + v_own * (then - now), p_k0 + v_formation * (then - now)
    beta_ki = yaw_frame_bearing(k_then, own_then, yaw_k)
    relative_now = yaw_k - yaw0
    corrected = observed_bearing_brought_to_now(
        beta_ki, relative_now, then, now, float(np.linalg.norm(own_then - k_then)),
        v_formation, history, max_age_s=0.3)
    truth = yaw_frame_bearing(p_k0, p_own0, yaw0)
    assert np.linalg.norm(corrected - truth) < 1e-9
    stale = rot_z(relative_now) @ beta_ki
    assert np.linalg.norm(stale - truth) > 0.1 * age_s  # there was something to undo
    assert np.allclose(observed_bearing_brought_to_now(beta_ki, relative_now, now + 1.0, now,
                                                       2.0, v_formation, history, 0.3), stale)
