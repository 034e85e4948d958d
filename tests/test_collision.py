"""Vehicle-vehicle contact (simulator/world.py) and the NMPC's soft separation constraint."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

import agent.collision_flags as soft
from agent.nmpc import BearingNmpc, IpoptReference, NmpcConfig, NmpcInputs
from agent.nmpc_model import (
    SOFT_UNUSED,
    STATE_SIZE,
    OcpStructure,
    build_ocp,
    merge_variables,
    pack_parameters,
    parameter_sizes,
)
from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.trivial import TrivialMotion
from formation.types import VelocityYawRate
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses
from simulator.stats import SimStats
from simulator.world import SimulatedSwarm


def test_two_vehicles_flown_into_each_other_collide_once_with_time_and_pair() -> None:
    params = VehicleParams()
    swarm = SimulatedSwarm(params, 3, physics_dt_s=5e-3, noise=False)
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 5.0, 5.0]]),
                      np.zeros(3))
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(np.array([0.5, 0.0, 0.0]), 0.0))
    swarm.command_velocity_yaw_rate(1, VelocityYawRate(np.array([-0.5, 0.0, 0.0]), 0.0))
    swarm.advance(0.5)
    assert swarm.contacts() == []
    swarm.advance(2.5)
    contacts = swarm.contacts()
    assert len(contacts) == 1, contacts
    contact = contacts[0]
    assert (contact.a, contact.b) == (0, 1)
    assert contact.distance_m < params.contact_distance_m == 2 * params.arm_length_m
    assert 0.5 < contact.time_s < 3.0
    gap = np.linalg.norm(swarm.positions_world[0] - swarm.positions_world[1])
    assert gap > 1.0  # flown through each other (no rigid bodies), counted once
    closest = swarm.closest_approach()
    assert closest is not None and (closest.a, closest.b) == (0, 1)
    assert closest.distance_m <= contact.distance_m and closest.time_s >= contact.time_s
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 5.0, 5.0]]),
                      np.zeros(3))
    assert swarm.contacts() == [] and swarm.closest_approach() is None


def test_the_closest_approach_is_the_smallest_gap_between_any_two_vehicles() -> None:
    """Sampled every physics step from the true positions, the smallest gap of the flight is
    the one the world reports, with its time and pair (here 0 passes 2 about 0.8 m away;
    the world checks at the start of each inner-loop tick, so one step's sample is left for
    the next call, and the flight goes on past the pass)."""
    swarm = SimulatedSwarm(VehicleParams(), 3, physics_dt_s=5e-3, noise=False)
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [3.0, 0.0, 5.0], [1.5, 2.0, 5.0]]), np.zeros(3))
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(np.array([0.6, 0.4, 0.0]), 0.0))
    sampled = []
    for _ in range(1200):
        swarm.advance(5e-3)
        p = swarm.positions_world
        sampled.append(min((float(np.linalg.norm(p[i] - p[j])), swarm.time_s, i, j)
                           for i, j in ((0, 1), (0, 2), (1, 2))))
    distance, time_s, a, b = min(sampled)
    closest = swarm.closest_approach()
    assert closest is not None and (closest.a, closest.b) == (a, b) == (0, 2)
    assert closest.distance_m == pytest.approx(distance, abs=1e-9)
    assert closest.time_s == pytest.approx(time_s, abs=5e-3) and 2.0 < closest.time_s < 5.0


def test_sim_stats_carry_collisions_through_json() -> None:
    stats = SimStats(crashed=(2,), collisions=((1.25, 1, 3),))
    assert SimStats.from_json(stats.to_json()).collisions == ((1.25, 1, 3),)


# ---------------------------------------------------------------------------- the NMPC

@pytest.mark.parametrize("family", ["separation", "fov", "tilt"])
def test_soft_constraint_gradients_match_finite_differences(family: str) -> None:
    """nmpc_soft's G against central differences of its h over the node's whole state."""
    structure = OcpStructure(horizon_steps=4, slots=2, observed_slots=1)
    ocp = build_ocp(structure)
    rng = np.random.default_rng(3)
    sizes = parameter_sizes(2, 1)
    values: dict[str, np.ndarray | float] = {name: rng.normal(size=size)
                                             for name, size in sizes.items()}
    values["slot_sqrt_weights"] = np.array([1.0, 0.0])  # slot 1 empty: unused
    values["fov_slot_flags"] = np.array([1.0, 1.0])
    values["observed_sqrt_weights"] = np.array([0.7])
    values["d_hat_m"] = np.array([1.2, 1.0])
    values["observed_d_hat_m"] = np.array([0.9])
    values["separation_min_m"], values["fov_cos_half"] = 0.6, 0.7
    values["tilt_sin_half"] = 0.3
    penalties = {"separation": 100.0, "fov": 10.0, "tilt": 50.0}
    for name in penalties:
        values[f"{name}_penalty"] = penalties[name] if name == family else 0.0
    p = pack_parameters(2, 1, **values)
    w = rng.normal(size=structure.variable_count)
    h, g, used, penalty = (np.asarray(v) for v in ocp.soft_constraints(w, p))
    h, used, penalty = h.ravel(), used.ravel(), penalty.ravel()
    sep, fov = ocp.separation_count, ocp.separation_count + 4 * 2
    families = {"separation": [1.0, 0.0, 1.0] * 4, "fov": [1.0, 0.0] * 4, "tilt": [1.0] * 48}
    assert used.tolist() == sum((families[name] if name == family
                                 else [0.0] * len(families[name]) for name in families), [])
    assert np.all(h[used == 0] == SOFT_UNUSED) and np.all(g[:, used == 0] == 0)
    assert np.all(penalty[used > 0] == penalties[family])
    stage, step = STATE_SIZE + 4, 1e-6
    for i in np.flatnonzero(used):
        node = 1 + (i // 3 if i < sep else (i - sep) // 2 if i < fov else (i - fov) // 12)
        for c in range(STATE_SIZE):
            plus, minus = w.copy(), w.copy()
            plus[node * stage + c] += step
            minus[node * stage + c] -= step
            difference = (np.asarray(ocp.soft_constraints(plus, p)[0]).ravel()[i]
                          - np.asarray(ocp.soft_constraints(minus, p)[0]).ravel()[i]) / (2 * step)
            assert g[c, i] == pytest.approx(difference, abs=1e-7)
    for name in penalties:  # off: nothing in use
        values[f"{name}_penalty"] = 0.0
    off = np.asarray(ocp.soft_constraints(w, pack_parameters(2, 1, **values))[2])
    assert not off.any()


def _approach_inputs(slots: int, d_hat_m: float) -> NmpcInputs:
    """One neighbour ahead, predicted d_hat_m away; the motion term asks for 1 m/s towards
    it."""
    ahead = np.tile([1.0, 0.0, 0.0], (slots, 1))
    weights = np.zeros(slots)
    weights[0] = 1.0
    return NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), ahead, ahead, weights,
                      np.full(slots, d_hat_m), velocity_desired_yaw=np.array([1.0, 0.0, 0.0]))


@pytest.mark.parametrize("d_hat_factor", [1.0, 2.0])
def test_native_constrained_step_agrees_with_ipopt(d_hat_factor: float) -> None:
    """The neighbour is 0.9 m ahead. Converged native step (Riccati IPM with the soft
    constraint) = ipopt on the explicit-slack problem. With the right d_hat the plan stops
    0.6 m from the neighbour; with a 2x d_hat (1.8 m) the constraint guards the wrong point
    and the plan flies to within 0.15 m of the real neighbour (docs/math.md)."""
    true_m = 0.9
    config = NmpcConfig(collision_avoidance=True, cold_start_iterations=30)
    nmpc = BearingNmpc(config)
    inputs = _approach_inputs(config.slots, true_m * d_hat_factor)
    parameters, psi0 = nmpc.parameters_for(inputs)
    guess = nmpc.initial_guess(parameters, psi0)
    assert nmpc.solve(inputs).status.value == "ok"
    plan = nmpc.plan
    assert plan is not None
    w = merge_variables(plan.states, plan.inputs)
    optimum = IpoptReference(nmpc).solve(parameters, guess)
    assert optimum.success
    assert np.max(np.abs(w - optimum.w)) < 1e-6
    assert nmpc.separation_margin(w, parameters) > -1e-8
    closest_true = float(np.min(np.linalg.norm(plan.states[:, 7:10] - [true_m, 0, 0], axis=1)))
    if d_hat_factor == 1.0:
        assert closest_true == pytest.approx(config.min_distance_m, abs=1e-6)
        free = BearingNmpc(replace(config, collision_avoidance=False))
        free.solve(inputs)
        assert free.plan is not None
        assert nmpc.separation_margin(merge_variables(free.plan.states, free.plan.inputs),
                                      parameters) < -0.3
    else:
        assert closest_true < 0.15


def test_collision_avoidance_needs_the_riccati_native_step() -> None:
    with pytest.raises(ValueError, match="riccati"):
        NmpcConfig(collision_avoidance=True, qp_solver="hpipm")
    with pytest.raises(ValueError, match="min_distance_m"):
        NmpcConfig(collision_avoidance=True, min_distance_m=-1.0)
    soft = NmpcConfig().soft_parameters
    assert soft["separation_penalty"] == soft["fov_penalty"] == 0.0


def _pair() -> FormationSpec:
    return FormationSpec((1, 2), np.array([[0.0, 0.0, 5.0], [2.0, 0.0, 5.0]]), np.zeros(2),
                         np.array([[0, 1], [1, 0]]), "pair")


def test_lockstep_pair_shrinking_collides_without_and_keeps_apart_with_avoidance() -> None:
    """The formation shrinks at 0.8 m/s: the agents fly into each other unless the NMPC
    keeps them min_distance_m apart."""
    spec = _pair()
    setup = FlightSetup(duration_s=5.0, control_rate_hz=30.0, physics_dt_s=5e-3, seed=1,
                        motion=TrivialMotion(scale_rate_m_s=-0.8))
    results = {}
    for on in (False, True):
        config = replace(lockstep_nmpc_config(30.0), collision_avoidance=on)
        results[on] = run_flight(spec, spec.positions, spec.yaws_rad, setup,
                                 nmpc_factory=NmpcPool(VehicleParams(), config))
    assert results[False].failure is None and results[True].failure is None
    assert results[False].collisions, results[False].min_pair_distance_m
    assert not results[True].collisions
    assert results[True].min_pair_distance_m > 0.5, results[True].min_pair_distance_m
    assert math.isfinite(results[True].final_error)


def test_fly_cli_collision_avoidance_flags(tmp_path) -> None:
    out = tmp_path / "fly.json"
    command = [sys.executable, "-m", "launcher", "fly", "--formation", "fig4-3",
               "--duration", "1", "--rate", "30", "--json", str(out)]
    bad = subprocess.run(command + ["--collision-avoidance", "maybe"], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "on or off" in bad.stdout + bad.stderr
    nan = subprocess.run(command + ["--collision-avoidance", "on", "--collision-penalty", "nan"],
                         capture_output=True, text=True, timeout=120)
    assert nan.returncode == 2 and "--collision-penalty must be > 0" in nan.stdout + nan.stderr
    good = subprocess.run(command + ["--collision-avoidance", "on", "--min-distance", "0.8",
                                     "--collision-penalty", "1000"],
                          capture_output=True, text=True, timeout=120)
    assert good.returncode == 0, good.stdout + good.stderr
    summary = json.loads(out.read_text())
    assert summary["collisions"] == [] and summary["min_pair_distance_m"] > 0.34
    assert summary["config"]["collision_penalty"] == 1000.0  # read back from the NmpcConfig
    assert "vehicle collisions 0" in good.stdout


def test_native_qp_with_both_soft_constraints_is_the_explicit_qp() -> None:
    """One SQP iteration of the native step (Riccati IPM, separation and field-of-view
    entries) = the same linearised QP with explicit slacks solved by ipopt."""
    config = NmpcConfig(collision_avoidance=True, fov_constraint=True, fov_deg=90.0,
                        tilt_limit_deg=None,
                        cold_start_iterations=1)
    nmpc = BearingNmpc(config)
    bearings = np.tile([1.0, 0.0, 0.0], (config.slots, 1))
    weights = np.zeros(config.slots)
    weights[:2] = 1.0
    bearings[0] = [math.cos(1.0), math.sin(1.0), 0.0]  # 57 deg left: outside the cone
    inputs = NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), bearings, bearings.copy(),
                        weights, np.array([1.5, 0.8, 1.0, 1.0]),
                        velocity_desired_yaw=np.array([1.0, 0.0, 0.0]))  # into slot 1
    parameters, psi0 = nmpc.parameters_for(inputs)
    guess = nmpc.initial_guess(parameters, psi0)
    assert nmpc.solve(inputs).status.value == "ok"
    assert nmpc.plan is not None
    native_step = merge_variables(nmpc.plan.states, nmpc.plan.inputs) - guess
    hessian, gradient, jac, gap, _ = (np.asarray(ca.DM(v))
                                      for v in nmpc.ocp.qp_data(guess, parameters))
    h, g, used, penalty = (np.asarray(v) for v in nmpc.ocp.soft_constraints(guess, parameters))
    active = np.flatnonzero(used.ravel() > 0)
    assert len(active) == 15 * 2 + 15 * 2  # two slots: separation and field of view
    rows = np.zeros((len(active), len(guess)))
    count, per_node = nmpc.ocp.separation_count, config.slots + config.observed_slots
    for row, i in enumerate(active):
        node = 1 + (i // per_node if i < count else (i - count) // config.slots)
        assert i < count + 15 * config.slots  # no tilt entry: the bound is off
        rows[row, node * 14: node * 14 + STATE_SIZE] = g[:, i]
    dw, s = ca.SX.sym("dw", len(guess)), ca.SX.sym("s", len(active))
    qp = {"x": ca.vertcat(dw, s),
          "f": 0.5 * ca.mtimes([dw.T, hessian, dw]) + ca.dot(gradient, dw)
          + ca.dot(penalty.ravel()[active], s),
          "g": ca.vertcat(ca.mtimes(jac, dw) + gap, h.ravel()[active] + ca.mtimes(rows, dw) + s)}
    solver = ca.nlpsol("explicit_qp", "ipopt", qp, {"print_time": False,
                                                    "ipopt": {"print_level": 0, "tol": 1e-12,
                                                              "sb": "yes"}})
    free = np.full(len(active), np.inf)
    solution = solver(x0=np.zeros(len(guess) + len(active)),
                      lbg=np.zeros(len(gap) + len(active)),
                      ubg=np.concatenate([np.zeros(len(gap)), free]),
                      lbx=np.concatenate([nmpc.variable_lower - guess, np.zeros(len(active))]),
                      ubx=np.concatenate([nmpc.variable_upper - guess, free]))
    explicit = np.asarray(solution["x"]).ravel()[: len(guess)]
    assert np.max(np.abs(native_step - explicit)) < 1e-5
    assert np.max(np.abs(explicit)) > 0.5  # a real step


def test_lockstep_fov_constraint_keeps_more_neighbours_in_view() -> None:
    """fig4-4 from a random start with a 120 deg camera (body-frame bearings): the soft
    field-of-view constraint loses fewer of the edges' bearings than the paper's NMPC. The
    yaw tree is off in both arms: it turns the agents too (out of view 0.69 instead of 0.81
    on this seed, with the constraint 0.66; docs/results.md section 5), and this test
    isolates the constraint. With the yaw tree on the constraint adds nothing measurable
    (docs/math.md item 18: it holds only measured neighbours, and the yaw tree is what
    brings the unseen ones into view), so no yaw-tree-on version of this test can pass
    without loosening it; with the search for unseen neighbours (FovSearch) it can:
    tests/test_fov_search.py. The tilt bound is off in both arms too: with the default 35 deg
    bound the constraint's gain on this seed is smaller (out of view 0.71 without it, 0.64
    with it)."""
    spec = load_formation(resolve_formation("fig4-4"))
    start = initial_poses(spec, 1, random=True, lift_m=20.0)
    setup = FlightSetup(duration_s=5.0, control_rate_hz=30.0, physics_dt_s=5e-3, seed=1,
                        fov_deg=120.0, bearing_frame="body")
    share = {}
    for on in (False, True):
        config = replace(lockstep_nmpc_config(30.0), fov_constraint=on, fov_deg=120.0,
                         yaw_agreement_weight=0.0, tilt_limit_deg=None)
        result = run_flight(spec, *start, setup,
                            nmpc_factory=NmpcPool(VehicleParams(), config))
        assert result.failure is None
        share[on] = result.out_of_view_share
    assert share[True] < share[False] - 0.1, share


def test_measured_neighbour_velocity_moves_the_separation_prediction() -> None:
    """A neighbour 1.2 m ahead coming at 1 m/s (separation_velocities_yaw): the plan backs
    off; predicted static ((15) with v_F = 0) it holds. The bearing cost is unchanged."""
    config = NmpcConfig(collision_avoidance=True, cold_start_iterations=20)
    nmpc = BearingNmpc(config)
    static = _approach_inputs(config.slots, 1.2)
    static = replace(static, velocity_desired_yaw=np.zeros(3))
    approaching = np.zeros((config.slots + config.observed_slots, 3))
    approaching[0] = (-1.0, 0.0, 0.0)
    plans = {}
    for name, inputs in (("static", static),
                         ("approaching", replace(static, separation_velocities_yaw=approaching))):
        nmpc.reset()
        assert nmpc.solve(inputs).status.value == "ok"
        assert nmpc.plan is not None
        plans[name] = nmpc.plan.states[:, 7]
    assert np.min(plans["static"]) > -0.05
    assert np.min(plans["approaching"]) < -0.2
    bad = replace(static, separation_velocities_yaw=np.zeros((2, 3)))
    assert nmpc.solve(bad).status.value != "ok"


def test_a_slot_without_its_fov_flag_keeps_the_separation_but_not_the_camera() -> None:
    """A neighbour ahead in a 90 deg cone (slot 0) and a guarded agent 0.45 m behind (slot
    1, bearing weight 1e-6, as agent.core gives a non-neighbour): with slot 1's
    field-of-view flag 0 its separation entries are in use and its camera entries not, so
    the plan backs away from it and keeps facing ahead; with the flag 1 (None: every used
    slot) the constraint also keeps the guarded agent in view and the plan turns round to
    it. A negative or NaN flag is an invalid input."""
    from formation.quaternion import yaw_from_quaternion

    config = NmpcConfig(collision_avoidance=True, fov_constraint=True, fov_deg=90.0,
                        tilt_limit_deg=None, cold_start_iterations=20)
    nmpc = BearingNmpc(config)
    k, n = config.slots, config.horizon_steps
    bearings = np.tile([1.0, 0.0, 0.0], (k, 1))
    bearings[1] = np.array([-1.0, 0.2, 0.0]) / math.hypot(1.0, 0.2)
    weights = np.zeros(k)
    weights[:2] = 1.0, 1e-6
    base = NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), bearings, bearings.copy(),
                      weights, np.array([1.5, 0.45, 1.0, 1.0]))
    turned = {}
    for flags in (np.array([1.0, 0.0, 1.0, 1.0]), None):
        inputs = replace(base, fov_slots=flags)
        nmpc.reset()
        assert nmpc.solve(inputs).status.value == "ok"
        plan = nmpc.plan
        assert plan is not None
        parameters, _ = nmpc.parameters_for(inputs)
        used = np.asarray(nmpc.ocp.soft_constraints(merge_variables(plan.states, plan.inputs),
                                                    parameters)[2]).ravel()
        count = nmpc.ocp.separation_count
        separation = used[:count].reshape(n, k + config.observed_slots).sum(axis=0)
        camera = used[count: count + n * k].reshape(n, k).sum(axis=0)
        assert separation.tolist()[:2] == [n, n]
        assert camera.tolist() == ([n, 0, 0, 0] if flags is not None else [n, n, 0, 0])
        turned[flags is None] = max(abs(math.degrees(yaw_from_quaternion(q)))
                                    for q in plan.states[:, :4])
        if flags is not None:
            assert plan.states[-1, 7] > 0.3  # away from the guarded agent behind
    assert turned[False] < 45.0 and turned[True] > 60.0, turned
    for bad in (np.array([1.0, -1.0, 1.0, 1.0]), np.array([1.0, np.nan, 1.0, 1.0]),
                np.ones(3)):
        assert nmpc.solve(replace(base, fov_slots=bad)).status.value == "invalid_input"


def test_perturbed_starts_never_begin_in_contact() -> None:
    """The switch study's random sequences drew 5 starts in 300 inside two arm lengths
    (session 10); the start draw now redraws them, and says so when it cannot."""
    from campaign.studies.switch_sequences import PERTURB_M, random_sequence
    from formation.trivial import closest_pair
    from simulator.starts import perturbed_start

    contact = VehicleParams().contact_distance_m
    for agents, seed in ((4, 57), (4, 80), (4, 92), (5, 66), (5, 72)):
        spec = random_sequence(agents, seed)[0]
        rng = np.random.default_rng(seed)
        first_draw = spec.positions + rng.normal(0.0, PERTURB_M, spec.positions.shape)
        assert closest_pair(first_draw)[0] < contact  # the draw that began in contact
        positions, _ = initial_poses(spec, seed, perturb_m=PERTURB_M)
        assert closest_pair(positions)[0] >= contact
    graph = load_formation(resolve_formation("fig4-3"))
    tight = graph.with_poses(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [2.0, 0.0, 1.0]]),
                             np.zeros(3))
    with pytest.raises(RuntimeError, match="could not perturb"):
        perturbed_start(tight, np.random.default_rng(0), 0.0, 0.0)


def test_separation_penalty_outweighs_the_tilt_bound_in_a_close_swap() -> None:
    """Random switches, five agents, seed 18 (session 11): agents 0 and 2 start 0.53 m
    apart and are asked to swap sides. At the old penalty (1e3, the tilt bound's) the plans
    sat 0.3-0.4 m inside d_min (ipopt's too) and the pair touched at 0.41 s; at the
    default (3e3) it stays apart."""
    from campaign.studies.switch_sequences import fly

    old = fly(5, 18, "on_shape_plans_guards_rho1e3", "random", until_s=0.6)
    assert [c[1:] for c in old["contacts"]] == [[0, 2]]
    shipped = fly(5, 18, "on_shape_plans_guards", "random", until_s=0.6)
    assert shipped["contacts"] == []
    assert shipped["min_pair_distance_m"] > 0.5


def test_collision_penalty_reaches_the_nmpc_of_a_campaign_and_an_agent() -> None:
    """--collision-penalty: CampaignConfig.collision_penalty is the campaign's NMPC's (and a
    recorded study factor), the agent's flag its NmpcConfig's; 3000 by default."""
    from agent.cli import AgentFlags, resolve_settings
    from campaign.montecarlo import CampaignConfig, campaign_nmpc_config

    assert NmpcConfig().collision_penalty == soft.DEFAULT_COLLISION_PENALTY == 3000.0
    campaign = CampaignConfig(collision_avoidance=True, collision_penalty=1000.0)
    assert campaign_nmpc_config(campaign).collision_penalty == 1000.0
    assert campaign.factors()["collision_penalty"] == 1000.0
    settings = resolve_settings(AgentFlags(agent_id=1, vehicle="zenoh", collision_avoidance="on",
                                           collision_penalty=1e4), None)
    assert settings.soft_constraints.nmpc_changes()["collision_penalty"] == 1e4
    for bad in (0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match="--collision-penalty must be > 0"):
            soft.SoftConstraintFlags.parse("on", 0.6, "off", None, collision_penalty=bad)
