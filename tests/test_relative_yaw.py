"""Relative yaw from mutual bearings is robust to each agent's yaw-estimate bias."""

from __future__ import annotations

import numpy as np
import pytest

from agent.core import AgentCoreConfig
from agent.relative_yaw import relative_yaw_from_mutual_bearings
from campaign.flight import FlightSetup, deliver_measurements, make_cores, run_flight
from formation.bearings import bearing_yaw
from formation.metrics import THRESHOLD_DEG
from formation.quaternion import wrap_angle
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses
from simulator.world import SimulatedSwarm

SPEC = load_formation(resolve_formation("fig4-3"))
BIASES_DEG = (25.0, -15.0, 0.0)


def test_mutual_bearings_give_the_true_relative_yaw():
    rng = np.random.default_rng(1)
    for _ in range(50):
        p_i, p_j = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        psi_i, psi_j = rng.uniform(-np.pi, np.pi, 2)
        estimate = relative_yaw_from_mutual_bearings(bearing_yaw(p_i, psi_i, p_j),
                                                     bearing_yaw(p_j, psi_j, p_i))
        if estimate is not None:
            assert wrap_angle(estimate - (psi_j - psi_i)) == pytest.approx(0.0, abs=1e-9)
    assert relative_yaw_from_mutual_bearings(np.array([0, 0, 1.0]),
                                             np.array([0, 0, -1.0])) is None


@pytest.mark.parametrize("mutual", [True, False])
def test_yaw_bias_only_corrupts_the_exchanged_yaw_estimate(mutual):
    params = VehicleParams().without_noise()
    setup = FlightSetup(controller="rigidity", noise=False, yaw_bias_deg=BIASES_DEG,
                        core=AgentCoreConfig(controller="rigidity", use_mutual_bearings=mutual))
    swarm = SimulatedSwarm(params, SPEC.n, noise=False)
    swarm.reset_hover(*initial_poses(SPEC, 0))
    cores = make_cores(SPEC, setup, params, None)
    deliver_measurements(cores, swarm, SPEC, setup, params, np.random.default_rng(0))
    deliver_measurements(cores, swarm, SPEC, setup, params, np.random.default_rng(0))
    true_yaws = swarm.yaws_rad
    for i, core in enumerate(cores):
        for j in range(SPEC.n):
            if j == i:
                continue
            truth = true_yaws[j] - true_yaws[i]
            estimate = core.relative_yaw(j, swarm.time_s)
            assert estimate is not None, (i, j)
            error_deg = np.degrees(abs(float(wrap_angle(estimate - truth))))
            bias_gap = abs(BIASES_DEG[j] - BIASES_DEG[i])
            if mutual:
                assert error_deg < 1e-6, (i, j, core.relative_yaw_sources[j])
            else:
                assert error_deg == pytest.approx(bias_gap, abs=1e-6)


def test_rigidity_flight_with_yaw_bias_converges_using_mutual_bearings():
    setup = FlightSetup(controller="rigidity", duration_s=8.0, yaw_bias_deg=BIASES_DEG,
                        seed=2)
    result = run_flight(SPEC, *initial_poses(SPEC, 2), setup)
    assert result.failure is None
    assert result.final_error_deg < THRESHOLD_DEG
