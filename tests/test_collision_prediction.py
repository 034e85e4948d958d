"""Collision avoidance's neighbour prediction (issue 19, second pass): the formation's shape
from its bearings (DHatMode.SHAPE) and the neighbours' published plans."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from agent.core import AgentCoreConfig
from agent.modes import DHatMode
from agent.neighbour_plans import NeighbourPlan, NeighbourPlans, plan_velocity_world
from agent.reference import reference_from_spec
from agent.shape_estimate import shape_positions
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import RunTask, campaign_draw
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.quaternion import quat_from_euler
from formation.shape import shape_from_bearings
from formation.spec import load_formation, resolve_formation
from formation.trivial import formation_scale
from formation.vehicle import VehicleParams
from simulator.sensors import emulate_bearings


def _gaps(positions: np.ndarray) -> np.ndarray:
    n = len(positions)
    return np.linalg.norm(positions[:, None] - positions[None], axis=-1)[np.triu_indices(n, 1)]


@pytest.mark.parametrize("name", ["fig4-3", "fig4-4", "fig4-5"])
def test_shape_from_exact_bearings_gives_every_true_distance(name: str) -> None:
    spec = load_formation(resolve_formation(name))
    positions = np.random.default_rng(3).normal(size=(spec.n, 3)) * 1.5
    bearings = {}
    for i, j in np.asarray(spec.edges).tolist():
        g = positions[j] - positions[i]
        bearings[(i, j)] = g / np.linalg.norm(g)
    shape = shape_from_bearings(spec.n, bearings, float(formation_scale(positions)))
    assert shape is not None
    np.testing.assert_allclose(_gaps(shape), _gaps(positions), rtol=1e-6)


def test_shape_is_refused_when_the_bearings_do_not_fix_it() -> None:
    """Three agents and one bearing: any distance to the third agent fits."""
    assert shape_from_bearings(3, {(0, 1): np.array([1.0, 0.0, 0.0])}, 1.0) is None
    assert shape_from_bearings(3, {}, 1.0) is None


def test_shape_is_refused_when_noisy_bearings_hide_that_the_graph_is_not_rigid() -> None:
    """A triangle 1-2-3 and agent 0 held by one line of sight (0->1, 1->0), as a camera
    leaves it: not rigid (0 slides along the line). With noise (sigma 0.05) the eigenvalue
    gap alone passed on 23 of 40 draws, with 1, 2, 3 collapsed to within 0.01-0.14 m of one
    another (a camera4 flight's shape gave d_hat 1e-13 m so, docs/results.md section 5);
    the rigidity at the recovered positions refuses every draw. With 0-2 too it is kept."""
    positions = np.array([[0.0, 0.0, 2.0], [1.2, 0.3, 2.0], [2.4, 1.5, 2.2], [2.2, -1.0, 1.8]])
    line = [(0, 1), (1, 0)]
    triangle = [(1, 2), (2, 1), (1, 3), (3, 1), (2, 3), (3, 2)]

    def noisy(edges: list[tuple[int, int]], rng: np.random.Generator
              ) -> dict[tuple[int, int], np.ndarray]:
        out = {}
        for i, j in edges:
            g = positions[j] - positions[i]
            g = g / np.linalg.norm(g) + rng.normal(0.0, 0.05, 3)
            out[(i, j)] = g / np.linalg.norm(g)
        return out

    for seed in range(10):
        rng = np.random.default_rng(seed)
        assert shape_from_bearings(4, noisy(triangle + line, rng), 1.5) is None, seed
        full = shape_from_bearings(4, noisy(triangle + line + [(0, 2), (2, 0)], rng), 1.5)
        assert full is not None, seed
        ratio = (_gaps(full) / _gaps(full).mean()) / (_gaps(positions) / _gaps(positions).mean())
        assert np.all(np.abs(ratio - 1.0) < 0.4), (seed, ratio)  # 0 on two lines: loosely held


def test_shape_positions_turn_each_observers_yaw_frame_bearings_to_the_world() -> None:
    """Yaw-frame bearings as the simulator gives them, each agent with its own yaw; agent 0
    holds its own and the others' published ones: the distances are the true ones."""
    spec = load_formation(resolve_formation("fig4-4"))
    reference = reference_from_spec(spec)
    rng = np.random.default_rng(5)
    positions = rng.normal(size=(spec.n, 3)) * 1.2
    yaws = rng.uniform(-np.pi, np.pi, spec.n)
    quaternions = np.array([quat_from_euler(0.1, -0.2, y) for y in yaws])
    measured = emulate_bearings(positions, quaternions, spec.edges, frame="yaw")
    own_id = spec.ids[0]
    own = {spec.ids[m.target]: m.bearing for m in measured if m.observer == 0}
    others = {(spec.ids[m.observer], spec.ids[m.target]): m.bearing for m in measured
              if m.observer != 0}
    found = shape_positions(reference, own_id, float(yaws[0]), own, others,
                            {spec.ids[k]: float(yaws[k]) for k in range(1, spec.n)},
                            float(formation_scale(positions)))
    assert found is not None
    estimate = np.array([found[agent_id] for agent_id in spec.ids])
    np.testing.assert_allclose(_gaps(estimate), _gaps(positions), rtol=1e-6)
    wrong_yaws = {spec.ids[k]: float(yaws[k]) + 1.0 for k in range(1, spec.n)}
    skewed = shape_positions(reference, own_id, float(yaws[0]), own, others, wrong_yaws,
                             float(formation_scale(positions)))
    assert skewed is None or not np.allclose(
        _gaps(np.array([skewed[a] for a in spec.ids])), _gaps(positions), rtol=1e-2)


def test_plan_velocity_is_the_plans_mean_velocity_turned_by_its_yaw() -> None:
    interval = 0.1
    velocity_yaw = np.array([1.0, -0.5, 0.2])
    positions = np.outer(np.arange(16) * interval, velocity_yaw)
    yaw = 0.7
    plan = NeighbourPlan(positions, yaw, received_s=10.0)
    expected = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0],
                         [0, 0, 1]]) @ velocity_yaw
    np.testing.assert_allclose(plan_velocity_world(plan, 10.05, interval), expected, atol=1e-12)
    # past the plan's end the neighbour is taken to stop there
    np.testing.assert_allclose(plan_velocity_world(plan, 12.0, interval), 0.0, atol=1e-12)
    plans = NeighbourPlans(interval)
    plans.add(3, positions, yaw, 10.0)
    assert plans.velocity_world(3, 10.2) is not None
    assert plans.velocity_world(3, 10.0 + plans.max_age_s + 0.01) is None
    assert plans.velocity_world(4, 10.2) is None
    plans.add(5, np.full((16, 3), np.nan), yaw, 10.0)
    plans.add(5, np.zeros((16, 2)), yaw, 10.0)
    assert plans.dropped == 2 and plans.velocity_world(5, 10.1) is None


def test_shape_and_plans_keep_apart_a_pair_the_shipped_d_hat_lets_collide() -> None:
    """fig4-4, the campaign's seed 34 (lock-step, 1 s): agents 2 and 3 start 0.5 m apart with
    a desired-shape d_hat 3.7x their distance; with it the separation guards a point behind
    the neighbour and they touch at 0.29 s, with the shape's distances and the plans not
    (docs/results.md section 5 lists the campaign's cases)."""
    spec = load_formation(resolve_formation("fig4-4"))
    desired, positions, yaws = campaign_draw(RunTask(34, spec.n, "mpc", "fig4-4"), 20.0)
    config = replace(lockstep_nmpc_config(30.0), collision_avoidance=True)
    pool = NmpcPool(VehicleParams(), config)
    base = FlightSetup(duration_s=1.0, control_rate_hz=30.0, physics_dt_s=5e-3, seed=34)
    shipped = run_flight(desired, positions, yaws, base, nmpc_factory=pool)
    fixed = run_flight(desired, positions, yaws, replace(
        base, share_plans=True, core=AgentCoreConfig(d_hat_mode=DHatMode.SHAPE,
                                                     neighbour_plans=True)), nmpc_factory=pool)
    assert shipped.collisions and not fixed.collisions, (shipped.collisions, fixed.collisions)
    assert fixed.failure is None and fixed.min_pair_distance_m > 0.34


def test_agent_flags_reach_the_core_and_a_bad_source_is_refused() -> None:
    import typer

    from agent.cli import AgentFlags, resolve_settings

    settings = resolve_settings(AgentFlags(agent_id=1, vehicle="zenoh", collision_avoidance="on",
                                           d_hat_source="shape", neighbour_plans="on"), None)
    assert settings.core.d_hat_mode == DHatMode.SHAPE and settings.core.neighbour_plans
    for bad in (AgentFlags(agent_id=1, vehicle="zenoh", d_hat_source="measured"),
                AgentFlags(agent_id=1, vehicle="zenoh", neighbour_plans="yes")):
        with pytest.raises(typer.BadParameter, match="d-hat-source|neighbour-plans"):
            resolve_settings(bad, None)


def test_the_shape_lets_collision_avoidance_guard_a_pair_that_is_no_edge() -> None:
    """fig4-5 leaves agents 1 and 4 unconnected (no edge either way): on the campaign's seed
    8 they touch at 1.75 s with the shape and the plans, unless the agents also guard the
    ones that are neither neighbour nor observer (AgentCoreConfig.guard_others)."""
    spec = load_formation(resolve_formation("fig4-5"))
    desired, positions, yaws = campaign_draw(RunTask(8, spec.n, "mpc", "fig4-5"), 20.0)
    config = replace(lockstep_nmpc_config(30.0), collision_avoidance=True,
                     tilt_limit_deg=None)  # the seed was found without the tilt bound
    pool = NmpcPool(VehicleParams(), config)
    results = {}
    for guard in (False, True):
        setup = FlightSetup(duration_s=2.0, control_rate_hz=30.0, physics_dt_s=5e-3, seed=8,
                            share_plans=True, core=AgentCoreConfig(
                                d_hat_mode=DHatMode.SHAPE, neighbour_plans=True,
                                guard_others=guard))
        results[guard] = run_flight(desired, positions, yaws, setup, nmpc_factory=pool)
    assert [c[1:] for c in results[False].collisions] == [(1, 4)], results[False].collisions
    assert not results[True].collisions and results[True].failure is None


@pytest.mark.parametrize("d_hat, plans", [("shape", True), ("measured", False),
                                          ("desired", False)])
def test_the_campaigns_d_hat_and_plans_reach_the_flight_setup(d_hat: str, plans: bool) -> None:
    """`formation montecarlo --d-hat D --neighbour-plans on|off` and `formation fly`'s same
    flags go through one FlightSetup.with_prediction."""
    from campaign.montecarlo import CampaignConfig, task_flight

    config = CampaignConfig(agents=(4,), runs=1, controllers=("mpc",), d_hat=d_hat,
                            neighbour_plans=plans, rigidity_gain=1.5)
    setup = task_flight(RunTask(0, 4, "mpc"), config)[-1]
    assert setup.core.d_hat_mode == DHatMode(d_hat)
    assert setup.ranging == (d_hat == "measured")
    assert setup.core.neighbour_plans == plans and setup.share_plans == plans
    assert setup.core.rigidity.gain == 1.5  # the rest of the core is kept
    with pytest.raises(ValueError, match="d_hat must be one of"):
        CampaignConfig(d_hat="ranges")


def test_fly_cli_flies_the_shape_and_the_plans(tmp_path) -> None:
    """`formation fly --d-hat shape --neighbour-plans on` on the start where the shipped
    d_hat lets agents 2 and 3 touch at 0.29 s (fig4-4, random start seed 34, the test
    above, in-process): the summary's config shows both reached the controllers, and the
    pair stays apart. About 15 s (the NMPC build cached)."""
    out = tmp_path / "fly.json"
    command = [sys.executable, "-m", "launcher", "fly", "--formation", "fig4-4",
               "--random-start", "--seed", "34", "--duration", "1", "--rate", "30",
               "--collision-avoidance", "on", "--json", str(out)]
    for flag, value, message in (("--d-hat", "ranges", "--d-hat must be one of"),
                                 ("--neighbour-plans", "yes", "--neighbour-plans must be on")):
        bad = subprocess.run(command + [flag, value], capture_output=True, text=True,
                             timeout=120)
        assert bad.returncode == 2 and message in " ".join((bad.stdout + bad.stderr).split())
    assert not out.exists()
    good = subprocess.run(command + ["--d-hat", "shape", "--neighbour-plans", "on"],
                          capture_output=True, text=True, timeout=300)
    assert good.returncode == 0, good.stdout + good.stderr
    summary = json.loads(out.read_text())
    assert {k: summary["config"][k] for k in ("collision_avoidance", "d_hat", "ranging",
                                              "neighbour_plans", "share_plans")} == {
        "collision_avoidance": True, "d_hat": "shape", "ranging": False,
        "neighbour_plans": True, "share_plans": True}
    assert summary["failure"] is None
    assert summary["collisions"] == [] and summary["min_pair_distance_m"] > 0.34, summary


def test_the_agent_reports_each_neighbours_plan_age_only_when_it_uses_plans() -> None:
    """AgentStatus.data_ages_s's "plan/<j>" (and "shape", which needs a solve: the swarm
    test in test_swarm_runtime.py sees it)."""
    from agent.core import AgentCore

    positions = np.outer(np.arange(16) * 0.1, [1.0, 0.0, 0.0])
    ages = {}
    for plans in (False, True):
        core = AgentCore(0, VehicleParams(), AgentCoreConfig(controller="rigidity",
                                                             neighbour_plans=plans))
        core.on_neighbour_plan(3, positions, 0.0, 10.0)
        ages[plans] = core.data_ages(10.25)
    assert ages[True]["plan/3"] == pytest.approx(0.25)
    assert not any(k.startswith("plan/") for k in ages[False]) and "shape" not in ages[True]


def test_a_guarded_non_neighbour_is_kept_apart_under_the_camera_constraint() -> None:
    """Four agents, 0 and 1 no edge either way, 1 0.45 m behind 0 (inside d_min); 0 holds
    the bearings that fix the shape (its own of 2 and 3, theirs of each other and of 1).
    With both constraints on, agent 0 guards 1 in a free slot (separation only, no camera
    entry: before, the guarding was off under the camera constraint) and its plan moves
    away from 1 while it keeps facing 2 and 3; without the guard it stays."""
    from agent.core import AgentCore
    from agent.nmpc import BearingNmpc, NmpcConfig
    from formation.spec import FormationSpec
    from formation.types import VehicleState

    positions = np.array([[0.0, 0.0, 2.0], [-0.45, 0.0, 2.0], [1.5, 0.6, 2.0],
                          [1.5, -0.6, 2.0]])
    edges = np.array([[0, 2], [2, 0], [0, 3], [3, 0], [2, 3], [3, 2], [1, 2], [2, 1],
                      [1, 3], [3, 1]])
    spec = FormationSpec((0, 1, 2, 3), positions, np.zeros(4), edges, "guard-behind")
    nmpc = BearingNmpc(NmpcConfig(collision_avoidance=True, fov_constraint=True,
                                  fov_deg=120.0, tilt_limit_deg=None))
    now = 10.0

    def bearing(i: int, j: int) -> np.ndarray:
        g = positions[j] - positions[i]
        return g / np.linalg.norm(g)

    forward = {}
    for guard in (False, True):
        core = AgentCore(0, VehicleParams(), AgentCoreConfig(d_hat_mode=DHatMode.SHAPE,
                                                             guard_others=guard), nmpc)
        nmpc.reset()
        core.set_reference(reference_from_spec(spec))
        core.on_state(VehicleState(now, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                   np.zeros(3)))
        core.on_own_bearings([2, 3], np.array([bearing(0, 2), bearing(0, 3)]), now)
        for k in (1, 2, 3):
            core.on_neighbour_yaw(k, 0.0, now)
            targets = [int(j) for i, j in edges if i == k]
            core.on_neighbour_bearings(k, targets, np.array([bearing(k, j) for j in targets]),
                                       [now] * len(targets))
        step = core.step(now)
        assert core.shape_estimate is not None
        assert step.solver_status is not None and not step.solver_status.is_fallback
        guarded = core.slot_assignment["guarded"]
        assert [j for j, _ in guarded] == ([1] if guard else [])
        if guard:
            assert guarded[0][1] == pytest.approx(0.45, rel=1e-6)
        assert step.predicted_positions_yaw is not None
        forward[guard] = float(step.predicted_positions_yaw[-1, 0])
        assert abs(float(step.thrust_rates.rates_body_rad_s[2])) < 0.3  # no turn to 1
    assert forward[True] > forward[False] + 0.1, forward
