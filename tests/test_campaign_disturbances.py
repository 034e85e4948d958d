"""The Monte Carlo's disturbances (issue 17 item 3): each changes what it says, defaults none.

What one delivery of measurements gives the real agent cores (no flight), and short
lock-step rigidity flights (1 s) for the records."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from campaign.flight import FlightSetup, Radio, deliver_measurements, make_cores
from campaign.montecarlo import CampaignConfig, RunTask, campaign_draw, run_one
from campaign.montecarlo_cli import _journal_header
from formation.quaternion import rot_z, yaw_from_quaternion
from simulator.world import SimulatedSwarm

SHORT = CampaignConfig(agents=(3,), runs=1, controllers=("rigidity",), duration_s=1.0)
TASK = RunTask(seed=3, agents=3, controller="rigidity")


def _delivery(config: CampaignConfig, *, sensor_noise: bool = True, delay_s: float = 0.0
              ) -> tuple[SimulatedSwarm, list, FlightSetup, Radio]:
    """The draw of TASK hovering at its start, cores fed once as run_one's flight feeds them."""
    desired, start, yaws = campaign_draw(TASK, lift_m=20.0)
    params = config.vehicle()
    swarm = SimulatedSwarm(params, desired.n, physics_dt_s=5e-3, noise=sensor_noise)
    swarm.reset_hover(start, yaws)
    setup = FlightSetup(controller="rigidity", control_rate_hz=30.0,
                        yaw_bias_deg=config.yaw_biases(desired.n), radio_delay_s=delay_s,
                        neighbour_loss=config.neighbour_loss)
    cores = make_cores(desired, setup, params, None)
    radio = Radio(delay_s)
    deliver_measurements(cores, swarm, desired, setup, params, np.random.default_rng(0), radio)
    return swarm, cores, setup, radio


def _bearing_deviation(scale: float) -> float:
    swarm, cores, _, _ = _delivery(replace(SHORT, noise_scale=scale))
    desired = campaign_draw(TASK, lift_m=20.0)[0]
    deviations = []
    for (i, j) in desired.edges:
        true = swarm.positions_world[j] - swarm.positions_world[i]
        true_yaw_frame = rot_z(swarm.yaws_rad[i]).T @ true
        measured = cores[i].fresh_own_bearings(0.0)[desired.ids[j]]
        deviations.append(np.linalg.norm(measured - true_yaw_frame / np.linalg.norm(true)))
    return float(np.mean(deviations))


def test_noise_scale_scales_the_bearing_noise_only() -> None:
    base = SHORT.vehicle()
    assert SHORT.noise_scale == 1.0 and replace(SHORT, noise_scale=1.0).vehicle() == base
    scaled = replace(SHORT, noise_scale=4.0).vehicle()
    assert scaled.noise_bearing == pytest.approx(4.0 * base.noise_bearing)
    assert scaled.noise_gyro_rad_s == base.noise_gyro_rad_s
    assert _bearing_deviation(0.0) < 1e-12  # noiseless bearings
    assert _bearing_deviation(4.0) > 2.0 * _bearing_deviation(1.0) > 0.0
    with pytest.raises(ValueError, match="noise_scale"):
        CampaignConfig(noise_scale=-1.0)


def test_yaw_bias_alternates_and_biases_each_agents_yaw_estimate() -> None:
    config = replace(SHORT, yaw_bias_deg=10.0)
    assert config.yaw_biases(3) == (10.0, -10.0, 10.0) and SHORT.yaw_biases(3) == ()
    swarm, cores, _, _ = _delivery(config, sensor_noise=False)
    for index, core in enumerate(cores):
        state = core.state
        assert state is not None
        offset = float(yaw_from_quaternion(state.quaternion)) - swarm.yaws_rad[index]
        assert offset == pytest.approx(np.radians(config.yaw_biases(3)[index]), abs=1e-9)
    record = run_one(TASK, config)
    assert record.factors["yaw_bias_deg"] == 10.0
    assert record.series_e != run_one(TASK, SHORT).series_e


def test_radio_delay_holds_own_data_one_delay_and_relayed_bearings_two() -> None:
    """Own bearings (mocap) and neighbours' yaws arrive one delay late; a neighbour's
    bearings, relayed after they reached it, two."""
    swarm, cores, setup, radio = _delivery(SHORT, delay_s=0.1)
    desired = campaign_draw(TASK, lift_m=20.0)[0]
    assert cores[0].fresh_own_bearings(0.0) == {}
    rng = np.random.default_rng(1)

    def fly(seconds: float) -> None:
        for _ in range(round(seconds * 30)):
            swarm.advance(1.0 / 30.0)
            deliver_measurements(cores, swarm, desired, setup, SHORT.vehicle(), rng, radio)

    fly(0.1)
    now = swarm.time_s
    targets = sorted(cores[0].fresh_own_bearings(now))
    assert targets and max(cores[0].bearing_stamps(targets)) == pytest.approx(0.0, abs=1e-9)
    yaw_ages = [v for k, v in cores[0].data_ages(now).items() if k.startswith("yaw/")]
    assert yaw_ages and min(yaw_ages) == pytest.approx(0.1, abs=1e-6)
    assert all(core.observed_bearings(now) == [] for core in cores)
    fly(0.1)
    observed = [o for core in cores for o in core.observed_bearings(swarm.time_s)]
    assert observed and all(o.measured_s == pytest.approx(0.0, abs=1e-9) for o in observed)
    record = run_one(TASK, replace(SHORT, radio_delay_s=0.1))
    assert record.factors["radio_delay_s"] == 0.1
    assert record.series_e != run_one(TASK, SHORT).series_e


def test_neighbour_loss_drops_that_share_of_messages_deterministically() -> None:
    config = replace(SHORT, neighbour_loss=0.3)
    swarm, cores, setup, radio = _delivery(config)
    desired = campaign_draw(TASK, lift_m=20.0)[0]
    rng, loss_rng = np.random.default_rng(1), np.random.default_rng(2)
    missed = total = 0
    for _ in range(200):
        swarm.advance(1.0 / 30.0)
        deliver_measurements(cores, swarm, desired, setup, config.vehicle(), rng, radio,
                             loss_rng)
        ages = [v for core in cores for k, v in core.data_ages(swarm.time_s).items()
                if k.startswith("yaw/")]
        missed, total = missed + sum(a > 1e-9 for a in ages), total + len(ages)
    assert 0.25 < missed / total < 0.35
    lossy = run_one(TASK, config)
    assert lossy.factors["neighbour_loss"] == 0.3
    assert lossy.series_e == run_one(TASK, config).series_e  # seeded
    assert lossy.series_e != run_one(TASK, SHORT).series_e
    with pytest.raises(ValueError, match="neighbour_loss"):
        CampaignConfig(neighbour_loss=1.0)


def test_disturbances_recorded_and_left_out_of_old_journals_at_their_defaults() -> None:
    header = json.loads(_journal_header(CampaignConfig()))["config"]
    assert not {"noise_scale", "yaw_bias_deg", "radio_delay_s", "neighbour_loss"} & set(header)
    assert json.loads(_journal_header(CampaignConfig(radio_delay_s=0.05)))["config"][
        "radio_delay_s"] == 0.05
    assert run_one(TASK, SHORT).factors["noise_scale"] == 1.0
