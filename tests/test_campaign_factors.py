"""The Monte Carlo's study factors (issue 17): each changes what it says, defaults unchanged.

Lock-step flights with the real rigidity controller and simulator, kept short (1 s)."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from agent.rigidity_controller import ObservedBearing, RigidityConfig, rigidity_command
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import (
    CampaignConfig,
    RunTask,
    authors_draw,
    campaign_draw,
    classify_failure,
    results_document,
    run_one,
    wilson_interval,
)
from campaign.montecarlo_cli import _journal_header
from formation.vehicle import VehicleParams
from simulator.sensors import draw_noise
from simulator.world import SimulatedSwarm

SHORT = CampaignConfig(agents=(3,), runs=1, controllers=("rigidity",), duration_s=1.0)
TASK = RunTask(seed=3, agents=3, controller="rigidity")


def _observed(relative_yaw: float) -> list[ObservedBearing]:
    beta = np.array([0.6, 0.0, 0.8])
    desired = np.array([0.0, 0.6, 0.8])
    return [ObservedBearing(beta, desired, relative_yaw)]


def _rotation_flight(rotation: str, yaw_rad: float) -> np.ndarray:
    """Three agents, noise off, every start and desired yaw = yaw_rad, no yaw-rate term: the
    relative yaws stay 0 (the yaw term would turn the agents apart)."""
    desired, start, _ = campaign_draw(TASK, lift_m=20.0)
    desired = desired.with_poses(desired.positions, np.full(3, yaw_rad))
    core = replace(FlightSetup().core, rigidity=RigidityConfig(yaw_rotation=rotation,
                                                             yaw_gain=0.0))
    setup = FlightSetup(controller="rigidity", duration_s=1.0, control_rate_hz=30.0,
                        noise=False, physics_dt_s=5e-3, core=core)
    return run_flight(desired, start, np.full(3, yaw_rad), setup).errors


def test_authors_rotation_is_the_transpose_and_equal_at_zero_relative_yaw() -> None:
    own = [np.array([1.0, 0.0, 0.0])], [np.array([0.0, 1.0, 0.0])]
    correct = RigidityConfig(limits=False)
    authors = RigidityConfig(limits=False, yaw_rotation="authors")
    same = [rigidity_command(*own, _observed(0.0), c).velocity_yaw_m_s for c in (correct, authors)]
    assert np.array_equal(same[0], same[1])
    turned = [rigidity_command(*own, _observed(0.5), c).velocity_yaw_m_s
              for c in (correct, authors)]
    mirrored = rigidity_command(*own, _observed(-0.5), correct).velocity_yaw_m_s
    assert not np.allclose(turned[0], turned[1])
    assert np.allclose(turned[1], mirrored)  # Rz(-a) = Rz(a)^T
    with pytest.raises(ValueError, match="yaw_rotation"):
        RigidityConfig(yaw_rotation="transposed")


def test_authors_rotation_flight_matches_at_zero_relative_yaw_differs_otherwise() -> None:
    """Bitwise identity holds at exactly zero relative yaw (the test above); in flight the
    vehicles' yaws drift apart slightly as they tilt (zero body z rate is not zero world yaw
    rate), so equal commanded yaws give a tiny gap and the drawn +-30 deg a large one."""
    equal_yaws = np.max(np.abs(_rotation_flight("correct", 0.4)
                               - _rotation_flight("authors", 0.4)))
    default = run_one(TASK, SHORT)
    authors = run_one(TASK, replace(SHORT, rigidity_yaw_rotation="authors"))
    drawn_yaws = np.max(np.abs(np.array(default.series_e) - np.array(authors.series_e)))
    assert equal_yaws < 2e-3 and drawn_yaws > 25 * equal_yaws
    assert authors.factors["rigidity_yaw_rotation"] == "authors"


def test_limits_off_lets_the_baseline_exceed_2_m_s() -> None:
    own = [np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])], [np.array([0.0, 1.0, 0.0])] * 2
    big = RigidityConfig(gain=2.5, limits=False)
    assert np.linalg.norm(rigidity_command(*own, [], big).velocity_yaw_m_s) == pytest.approx(5.0)
    limited = rigidity_command(*own, [], replace(big, limits=True)).velocity_yaw_m_s
    assert np.linalg.norm(limited) == pytest.approx(2.0)
    on = run_one(TASK, replace(SHORT, rigidity_gain=2.5))
    off = run_one(TASK, replace(SHORT, rigidity_gain=2.5, rigidity_limits=False))
    assert on.peak_speed_m_s is not None and off.peak_speed_m_s is not None
    assert off.peak_speed_m_s > on.peak_speed_m_s


def test_gain_changes_the_flight_and_is_recorded() -> None:
    low, default = run_one(TASK, replace(SHORT, rigidity_gain=1.0)), run_one(TASK, SHORT)
    assert low.factors["rigidity_gain"] == 1.0 and default.factors["rigidity_gain"] == 2.0
    assert low.series_e != default.series_e
    with pytest.raises(ValueError, match="rigidity_gain"):
        CampaignConfig(rigidity_gain=0.0)


def test_authors_draws_zero_yaw_no_separation_and_prephase() -> None:
    desired, start, yaws, prephase = authors_draw(TASK, lift_m=20.0)
    assert np.array_equal(yaws, np.zeros(3))
    assert np.array_equal(prephase.positions, start)
    assert np.any(prephase.yaws_rad != 0.0)
    closest = [min(np.linalg.norm(a - b) for k, a in enumerate(pos) for b in pos[k + 1:])
               for pos in (authors_draw(RunTask(s, 5, "rigidity"))[1] for s in range(40))]
    assert min(closest) < 0.5  # no minimum separation (the project's draws keep 0.5 m)
    record = run_one(TASK, replace(SHORT, draws="authors"))
    assert record.series_t[0] == 0.0 and record.series_t[-1] == pytest.approx(1.0)
    assert record.factors["draws"] == "authors"


def test_authors_noise_std_is_a_twelfth_root_smaller_and_changes_the_flight() -> None:
    params, authors = VehicleParams(), VehicleParams().authors_noise_std()
    assert authors.noise_bearing == pytest.approx(params.noise_bearing / np.sqrt(12.0))
    assert authors.noise_gyro_rad_s == pytest.approx(params.noise_gyro_rad_s / np.sqrt(12.0))
    quiet = run_one(TASK, replace(SHORT, noise_model="authors-std"))
    assert quiet.series_e != run_one(TASK, SHORT).series_e


def test_factors_in_config_and_every_record_defaults_keep_old_journals() -> None:
    config = replace(SHORT, rigidity_limits=False)
    document = json.loads(json.dumps(results_document([run_one(TASK, config)], config, 0.0)))
    assert document["config"]["rigidity_limits"] is False
    assert all(run["factors"]["rigidity_limits"] is False for run in document["runs"])
    header = json.loads(_journal_header(CampaignConfig()))["config"]
    assert "rigidity_gain" not in header and "draws" not in header
    assert json.loads(_journal_header(replace(CampaignConfig(), draws="authors"))
                      )["config"]["draws"] == "authors"
    assert asdict(CampaignConfig().rigidity()) == asdict(RigidityConfig())


def test_authors_approx_inner_loop_drops_the_tilt_limit() -> None:
    config = replace(SHORT, rigidity_gain=2.5, rigidity_limits=False)
    ours = run_one(TASK, config)
    theirs = run_one(TASK, replace(config, inner_loop="authors-approx"))
    assert theirs.factors["inner_loop"] == "authors-approx"
    assert ours.peak_tilt_deg is not None and theirs.peak_tilt_deg is not None
    assert ours.peak_tilt_deg < 36.0 < theirs.peak_tilt_deg  # 35 deg limit vs none
    with pytest.raises(ValueError, match="inner_loop"):
        CampaignConfig(inner_loop="authors-exact")


def test_authors_inner_loop_flies_the_baseline_in_the_vehicle_and_keeps_the_mpc() -> None:
    """--inner-loop authors: the baseline's velocity goes to the simulated vehicle's velocity
    mode (their loop); the NMPC's thrust and rates go through their rate mode 5 (shown at
    the simulator, tests/test_authors_loop.py: an NMPC run here would build the solver)."""
    config = replace(SHORT, rigidity_gain=2.5, rigidity_limits=False)
    ours = run_one(TASK, config)
    records = {loop: run_one(TASK, replace(config, inner_loop=loop))
               for loop in ("authors", "authors-784aa3c")}
    assert CampaignConfig(inner_loop="authors").velocity_loop() == "authors"
    assert CampaignConfig(inner_loop="authors-approx").velocity_loop() == "project"
    for loop, record in records.items():
        assert record.factors["inner_loop"] == loop
        assert record.series_e != ours.series_e
    assert records["authors"].series_e != records["authors-784aa3c"].series_e
    assert CampaignConfig(inner_loop="authors").vehicle() == VehicleParams()


def test_the_last_error_is_kept_at_25_hz() -> None:
    """25 Hz samples every 2 steps end at 0.96 s of a 1 s run: the 1 s error is still kept."""
    record = run_one(TASK, replace(SHORT, rate_hz=25.0))
    assert record.series_t[-1] == pytest.approx(0.96) and record.error_at[0] is not None


def test_failure_classes_and_wilson_interval() -> None:
    assert classify_failure(True, None, 9.0, 70.0) is None
    assert classify_failure(False, "crash", 1.0, 10.0) == "diverged"
    assert classify_failure(False, "local_minimum", 8.5, 10.0) == "diverged"
    assert classify_failure(False, "local_minimum", 2.0, 61.0) == "diverged"
    assert classify_failure(False, "local_minimum", 2.0, 30.0) == "stuck"
    low, high = wilson_interval(12, 100)
    assert low == pytest.approx(0.0699, abs=1e-3) and high == pytest.approx(0.1984, abs=1e-3)
    assert wilson_interval(0, 60)[0] == 0.0 and wilson_interval(0, 60)[1] == pytest.approx(
        0.0602, abs=1e-3)


def test_uniform_noise_has_the_authors_full_widths_and_changes_the_flight() -> None:
    rng = np.random.default_rng(0)
    draws = draw_noise(rng, 0.1, (20000,), "uniform")
    assert np.max(np.abs(draws)) <= 0.05 and np.std(draws) == pytest.approx(
        0.1 / np.sqrt(12.0), rel=0.03)
    params = VehicleParams()
    swarm = SimulatedSwarm(params, 2, physics_dt_s=5e-3, noise_shape="uniform")
    swarm.reset_hover(np.array([[0.0, 0.0, 20.0], [1.0, 0.0, 20.0]]), np.zeros(2))
    errors = [swarm.sensed_state(0).velocity_world_m_s - swarm.velocities_world[0]
              for _ in range(200)]
    assert np.max(np.abs(errors)) <= params.noise_velocity_m_s / 2
    uniform = run_one(TASK, replace(SHORT, noise_model="uniform"))
    assert uniform.factors["noise_model"] == "uniform"
    assert uniform.series_e != run_one(TASK, SHORT).series_e
    with pytest.raises(ValueError, match="noise_shape"):
        SimulatedSwarm(params, 2, noise_shape="laplace")
