"""The NMPC's observed-bearing slots and its convergence from random starts (issue: the NMPC must
converge wherever the baseline does). Real CasADi solvers, the lock-step simulator."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from agent.core import AgentCoreConfig
from agent.nmpc import BearingNmpc, NmpcConfig, NmpcInputs, ObservedSlots
from agent.nmpc_model import STATE_SIZE, observed_bearing_residual_symbolic
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig, RunTask, campaign_draw
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.bearings import bearing_yaw
from formation.metrics import THRESHOLD_DEG, error_to_angle_deg
from formation.quaternion import quat_from_euler, rot_z
from formation.vehicle import VehicleParams


def _residual_function() -> ca.Function:
    x, o, od = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("o", 3), ca.SX.sym("od", 3)
    d_hat, vf, yaw_rate, t = ca.SX.sym("d"), ca.SX.sym("vf", 3), ca.SX.sym("r"), ca.SX.sym("t")
    residual = observed_bearing_residual_symbolic(x, o, od, d_hat, vf, yaw_rate, t, 0.0)
    return ca.Function("observed", [x, o, od, d_hat, vf, yaw_rate, t], [residual])


def test_observed_residual_is_the_observers_bearing_error_in_the_agents_frame() -> None:
    """Independent computation: k's yaw-frame bearing of i, (7), turned into i's frame."""
    residual = _residual_function()
    rng = np.random.default_rng(11)
    for _ in range(20):
        p_i, p_k = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        psi_i, psi_k = rng.uniform(-np.pi, np.pi, 2)
        beta_ki = bearing_yaw(p_k, psi_k, p_i)
        desired = rng.normal(size=3)
        desired /= np.linalg.norm(desired)
        turn = rot_z(psi_k - psi_i)
        moved_world = p_i + rng.normal(0, 0.5, 3)
        x = np.concatenate([quat_from_euler(0.1, -0.1, 0.3), np.zeros(3),
                            rot_z(psi_i).T @ (moved_world - p_i)])
        value = np.asarray(residual(x, turn @ beta_ki, turn @ desired,
                                    np.linalg.norm(p_i - p_k), np.zeros(3), 0.0, 0.7)).ravel()
        expected = turn @ (desired - bearing_yaw(p_k, psi_k, moved_world))
        assert np.allclose(value, expected, atol=1e-9)


def test_observed_residual_turns_the_desired_bearing_with_the_formation_yaw_rate() -> None:
    residual = _residual_function()
    x = np.concatenate([[1.0, 0.0, 0.0, 0.0], np.zeros(6)])
    o = np.array([1.0, 0.0, 0.0])
    value = np.asarray(residual(x, o, o, 2.0, np.zeros(3), 0.5, 1.0)).ravel()
    assert np.allclose(value + o, [np.cos(0.5), np.sin(0.5), 0.0], atol=1e-12)


@pytest.fixture(scope="module")
def cache_dir(shared_nmpc_cache: Path) -> Path:
    return shared_nmpc_cache


def test_unused_observed_slots_leave_the_papers_problem(cache_dir: Path) -> None:
    """observed=None (or zero weights) solves exactly the problem without observed slots.
    Through CasADi's uncompiled conic path (the formulation; tests/test_nmpc_native.py shows
    the native step solves the same problem), so no problem is compiled for this test."""
    python_step = NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3, native=False,
                             compile=False, tilt_limit_deg=None)
    with_slots = BearingNmpc(python_step)
    paper = BearingNmpc(replace(python_step, observed_slots=0))
    bearings = np.array([[0.8, 0.6, 0.0], [0.0, 1.0, 0.0], [1, 0, 0], [1, 0, 0]])
    desired = np.array([[1.0, 0.0, 0.0], [0.0, 0.8, 0.6], [1, 0, 0], [1, 0, 0]])
    inputs = NmpcInputs(np.array([1.0, 0, 0, 0]), np.zeros(3), bearings, desired,
                        np.array([1.0, 1.0, 0.0, 0.0]), np.full(4, 2.0))
    zero = replace(inputs, observed=ObservedSlots(np.tile([0.0, 1.0, 0.0], (4, 1)),
                                                  np.tile([1.0, 0.0, 0.0], (4, 1)),
                                                  np.zeros(4), np.full(4, 2.0)))
    a, b = paper.solve(inputs), with_slots.solve(inputs)
    with_slots.reset()
    c = with_slots.solve(zero)
    assert a.cost == pytest.approx(b.cost, rel=1e-9)
    assert a.cost == pytest.approx(c.cost, rel=1e-9)
    assert np.allclose(a.predicted_positions_yaw, b.predicted_positions_yaw, atol=1e-9)


def test_an_observed_slot_moves_the_agent_to_fix_the_observers_bearing(cache_dir: Path) -> None:
    """k measures i to its +x; k wants i to its +y: i's plan heads towards +y (and not x)."""
    nmpc = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3))
    observed = ObservedSlots(np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]),
                             np.ones(1), np.full(1, 2.0))
    idle = np.tile([1.0, 0.0, 0.0], (4, 1))
    result = nmpc.solve(NmpcInputs(np.array([1.0, 0, 0, 0]), np.zeros(3), idle, idle,
                                   np.zeros(4), np.full(4, 2.0), observed=observed))
    end = result.predicted_positions_yaw[-1]
    assert end[1] > 0.2 and abs(end[1]) > abs(end[2])


def test_observed_slots_reject_non_finite_values(cache_dir: Path) -> None:
    nmpc = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3))
    bad = ObservedSlots(np.array([[np.nan, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]),
                        np.ones(1), np.full(1, 2.0))
    idle = np.tile([1.0, 0.0, 0.0], (4, 1))
    result = nmpc.solve(NmpcInputs(np.array([1.0, 0, 0, 0]), np.zeros(3), idle, idle,
                                   np.ones(4), np.full(4, 2.0), observed=bad))
    assert result.status == "invalid_input"
    assert np.isfinite(result.command.thrust_n)


SEEDS = (0, 1, 2, 4, 6, 8)
"""Fixed seeds; with the paper's own-bearings-only cost, 0, 1, 2 and 4 stay above 12 deg
(docs/math.md, "Why the paper's NMPC gets stuck")."""


@pytest.mark.slow
def test_fig4_4_from_random_starts_settles_below_5_deg(cache_dir: Path) -> None:
    """Lock-step, the shipped campaign's draw (random starts lifted 20 m), 10 s, noise on."""
    params = VehicleParams()
    config = CampaignConfig(desired="shipped", formations=("fig4-4",), runs=len(SEEDS))
    pool = NmpcPool(params, replace(lockstep_nmpc_config(50.0), cache_dir=cache_dir))
    finals = {}
    for seed in SEEDS:
        desired, positions, yaws = campaign_draw(RunTask(seed, 4, "mpc", "fig4-4"),
                                                 config.lift_m)
        setup = FlightSetup(controller="mpc", duration_s=10.0, seed=seed, physics_dt_s=5e-3,
                            core=AgentCoreConfig())
        result = run_flight(desired, positions, yaws, setup, params, pool)
        assert result.failure is None, (seed, result.failure)
        finals[seed] = float(error_to_angle_deg(result.final_error))
        assert result.time_to_5deg is not None, finals
    assert max(finals.values()) < THRESHOLD_DEG, finals


@pytest.mark.slow
def test_the_yaw_tree_untwists_fig4_5s_ring(cache_dir: Path) -> None:
    """Seed 21: without the yaw agreement (weight 0) the ring stays twisted at ~32 deg
    (docs/math.md item 19); with the shipped weight it settles below 5 deg."""
    params = VehicleParams()
    desired, positions, yaws = campaign_draw(RunTask(21, 5, "mpc", "fig4-5"),
                                             CampaignConfig.lift_m)
    finals = {}
    for weight in (0.0, NmpcConfig().yaw_agreement_weight):
        pool = NmpcPool(params, replace(lockstep_nmpc_config(50.0), cache_dir=cache_dir,
                                        yaw_agreement_weight=weight))
        setup = FlightSetup(controller="mpc", duration_s=10.0, seed=21, physics_dt_s=5e-3,
                            core=AgentCoreConfig())
        result = run_flight(desired, positions, yaws, setup, params, pool)
        assert result.failure is None, (weight, result.failure)
        finals[weight] = float(error_to_angle_deg(result.final_error))
    assert finals[0.0] > 20.0, finals
    assert finals[NmpcConfig().yaw_agreement_weight] < THRESHOLD_DEG, finals


@pytest.mark.slow
@pytest.mark.parametrize("sequence", ["e3", "e4"])
def test_every_switch_of_a_shipped_sequence_settles_below_5_deg(sequence: str,
                                                                 cache_dir: Path) -> None:
    """Lock-step, from each formation's converged poses to the next one's bearings."""
    from campaign.switches import fly_switch
    from groundstation.sequence import load_sequence, sequences_dir

    specs = [entry.spec for entry in load_sequence(sequences_dir() / f"{sequence}.toml").entries]
    pool = NmpcPool(VehicleParams(), replace(lockstep_nmpc_config(50.0), cache_dir=cache_dir))
    for source, target in zip(specs, specs[1:]):
        result = fly_switch(source, target, "mpc", 0, 8.0, 50.0, pool)
        assert result.converged, result
        assert result.final_error_deg < THRESHOLD_DEG, result


def test_a_hold_makes_the_next_nmpc_solve_a_cold_start(cache_dir: Path) -> None:
    """After stale data the plan is stale too: the NMPC is reset, not warm-started from it."""
    from agent.core import AgentCore
    from agent.reference import reference_from_spec
    from formation.spec import load_formation, resolve_formation
    from formation.types import VehicleState

    spec = load_formation(resolve_formation("fig4-3"))
    nmpc = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3))
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(), nmpc)
    core.set_reference(reference_from_spec(spec))
    desired = spec.desired_bearings()

    def fresh(now_s: float) -> None:
        core.on_state(VehicleState(now_s, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3)))
        core.on_own_bearings([1, 2], desired[:2], now_s)

    fresh(0.0)
    assert core.step(0.0).mode == "flying" and nmpc.plan is not None
    held = core.step(1.0)  # the state is 1 s old
    assert held.hold_reason is not None and nmpc.plan is None
    fresh(1.0)
    assert core.step(1.0).iterations == nmpc.config.cold_start_iterations


def test_a_neighbours_predicted_velocity_is_its_own_trivial_motion_velocity() -> None:
    """(15) with item 14: at the desired formation, agent i's prediction of j's velocity
    (its yaw frame) is j's own (12) velocity turned from j's yaw frame into i's."""
    from agent.core import AgentCore
    from agent.reference import reference_from_spec
    from formation.quaternion import quat_from_euler
    from formation.spec import load_formation, resolve_formation
    from formation.trivial import TrivialMotion
    from formation.types import VehicleState

    spec = load_formation(resolve_formation("fig4-4"))
    reference = reference_from_spec(spec)
    motion = TrivialMotion(velocity_world=(0.3, -0.2, 0.1), yaw_rate_rad_s=0.4,
                           scale_rate_m_s=-0.3)
    cores = {}
    for index, agent_id in enumerate(spec.ids):
        core = AgentCore(agent_id, VehicleParams(), AgentCoreConfig(controller="rigidity"))
        core.set_reference(reference)
        core.set_motion(motion)
        core.on_state(VehicleState(0.0, quat_from_euler(0.0, 0.0, spec.yaws_rad[index]),
                                   np.zeros(3), np.zeros(3)))
        cores[agent_id] = core
    for i, j in spec.edge_ids():
        beta = reference.desired_bearings[(i, j)]
        predicted = cores[i].trivial_velocity_yaw(beta * reference.desired_distance(i, j))
        own = cores[j].desired_motion_yaw()[0]
        turn = rot_z(cores[j].own_yaw() - cores[i].own_yaw())
        assert np.allclose(predicted, turn @ own, atol=1e-9), (i, j)
