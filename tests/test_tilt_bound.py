"""The NMPC's soft tilt bound (NmpcConfig.tilt_limit_deg, docs/math.md)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.nmpc import BearingNmpc, IpoptReference, NmpcConfig, NmpcInputs
from agent.nmpc_model import TILT_FACES, merge_variables
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig, campaign_nmpc_config
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses


def _tilt_deg(states: np.ndarray) -> np.ndarray:
    """The angle between body z and the vertical of each state's (unit) quaternion."""
    q = states[:, 0:4] / np.linalg.norm(states[:, 0:4], axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))


def _face_tilt_deg(limit_deg: float) -> float:
    """The tilt at the centre of a face of the bound's polygon (its corners are on the
    limit's disc)."""
    sin_half = math.sin(math.radians(limit_deg) / 2) * math.cos(math.pi / TILT_FACES)
    return math.degrees(2 * math.asin(sin_half))


def _sprint_inputs(slots: int) -> NmpcInputs:
    """Hover; the formation (and the one neighbour, 2 m ahead) asked to move at 3.6 m/s."""
    ahead = np.tile([1.0, 0.0, 0.0], (slots, 1))
    weights = np.zeros(slots)
    weights[0] = 1.0
    velocity = np.array([3.0, 2.0, 0.0])
    return NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), ahead, ahead.copy(), weights,
                      np.full(slots, 2.0), velocity_desired_yaw=velocity,
                      formation_velocity_yaw=velocity)


def test_tilt_bound_is_checked() -> None:
    with pytest.raises(ValueError, match="tilt_limit_deg"):
        NmpcConfig(tilt_limit_deg=95.0)
    with pytest.raises(ValueError, match="tilt_penalty"):
        NmpcConfig(tilt_limit_deg=30.0, tilt_penalty=0.0)
    with pytest.raises(ValueError, match="riccati"):
        NmpcConfig(tilt_limit_deg=30.0, qp_solver="hpipm")
    assert NmpcConfig(tilt_limit_deg=None).soft_parameters["tilt_penalty"] == 0.0
    assert NmpcConfig().tilt_limit_deg == 35.0  # the vehicle's limit, on by default
    assert NmpcConfig().soft_parameters["tilt_penalty"] == 1000.0


def test_native_tilt_bounded_step_is_ipopts_optimum_and_keeps_the_bound() -> None:
    """A sprint from hover tilts the free plan past 30 deg. With a 20 deg bound the
    converged native step (Riccati IPM with the soft polygon) = ipopt on the explicit-slack
    problem, and no node tilts beyond the bound."""
    limit = 20.0
    config = NmpcConfig(tilt_limit_deg=limit, cold_start_iterations=30, time_budget_ms=1e4)
    inputs = _sprint_inputs(config.slots)
    free = BearingNmpc(replace(config, tilt_limit_deg=None))
    free.solve(inputs)
    assert free.plan is not None
    assert np.max(_tilt_deg(free.plan.states)) > limit + 10.0

    nmpc = BearingNmpc(config)
    parameters, psi0 = nmpc.parameters_for(inputs)
    guess = nmpc.initial_guess(parameters, psi0)
    assert nmpc.solve(inputs).status.value == "ok"
    assert nmpc.plan is not None
    w = merge_variables(nmpc.plan.states, nmpc.plan.inputs)
    optimum = IpoptReference(nmpc).solve(parameters, guess)
    assert optimum.success
    assert np.max(np.abs(w - optimum.w)) < 1e-5
    tilts = _tilt_deg(nmpc.plan.states)
    assert np.max(tilts) <= limit + 1e-3
    assert np.max(tilts) > _face_tilt_deg(limit) - 1e-3  # the bound is active, not slack
    assert nmpc.tilt_margin(w, parameters) > -1e-8
    free_parameters, _ = free.parameters_for(inputs)
    assert math.isinf(free.tilt_margin(w, free_parameters))  # off: no entry in use


def test_lockstep_random_start_flies_less_tilted_with_the_bound() -> None:
    """A 4-agent random start the shipped NMPC flies banked to 52 deg: with a 35 deg bound
    the peak true tilt (simulator, every control step) is 39 deg (the rate loop's lag lets
    it pass the bound by a few degrees; docs/math.md)."""
    spec = load_formation(resolve_formation("fig4-4"))
    positions, yaws = initial_poses(spec, 1, random=True, lift_m=20.0)
    params = VehicleParams()
    peaks = {}
    for limit in (None, 35.0):
        config = replace(lockstep_nmpc_config(50.0), tilt_limit_deg=limit)
        setup = FlightSetup(controller="mpc", duration_s=2.0, seed=1, physics_dt_s=5e-3)
        result = run_flight(spec, positions, yaws, setup, params,
                            NmpcPool(params, config))
        assert result.failure is None
        peaks[limit] = result.peak_tilt_deg
    assert peaks[None] > 45.0, peaks
    assert peaks[35.0] < 43.0, peaks
    assert peaks[35.0] < peaks[None] - 8.0, peaks


def test_fly_cli_tilt_limit(tmp_path: Path) -> None:
    """`formation fly --tilt-limit-deg`: checked; the default bound holds the flight's peak
    tilt, and the flight reports it."""
    out = tmp_path / "fly.json"
    command = [sys.executable, "-m", "launcher", "fly", "--formation", "fig4-4",
               "--random-start", "--seed", "1", "--duration", "2", "--json", str(out)]
    bad = subprocess.run(command + ["--tilt-limit-deg", "95"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "(0, 90)" in bad.stdout + bad.stderr
    good = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert good.returncode == 0, good.stdout + good.stderr
    summary = json.loads(out.read_text())
    assert 30.0 < summary["peak_tilt_deg"] < 43.0, summary["peak_tilt_deg"]
    assert f"peak tilt {summary['peak_tilt_deg']:.0f} deg" in good.stdout


def test_montecarlo_records_the_tilt_bound_and_flies_with_it() -> None:
    config = CampaignConfig(tilt_limit_deg=30.0)
    assert config.factors()["tilt_limit_deg"] == 30.0
    assert campaign_nmpc_config(config).tilt_limit_deg == 30.0
    assert campaign_nmpc_config(CampaignConfig()).tilt_limit_deg == 35.0  # the default
    assert CampaignConfig(tilt_limit_deg=None).factors()["tilt_limit_deg"] is None
