"""FovSearch (docs/math.md item 18): an out-neighbour the camera does not see gets an own
slot at its predicted direction, and the field-of-view constraint turns the camera to it."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import typer

from agent.cli import AgentFlags, resolve_settings
from agent.core import AgentCore, AgentCoreConfig
from agent.modes import FovSearch, HoldReason, StepMode
from agent.nmpc import BearingNmpc, NmpcConfig
from agent.reference import reference_from_spec
from campaign.flight import run_flight
from campaign.montecarlo import CampaignConfig, RunTask, campaign_nmpc_config, task_flight
from campaign.solvers import NmpcPool
from formation.metrics import error_to_angle_deg
from formation.spec import FormationSpec
from formation.types import VehicleState
from formation.vehicle import VehicleParams

NOW_S = 10.0
CAMERA3 = str(Path(__file__).parent / "data" / "camera3.toml")


def _triangle() -> FormationSpec:
    """Agent 0 at the origin facing +x; agent 2 ahead (+x, inside a 120 deg camera), agent
    1 on its left (+y, 90 deg off: outside it). The desired formation is where they are."""
    positions = np.array([[0.0, 0.0, 2.0], [0.0, 1.5, 2.0], [1.5, 0.0, 2.0]])
    edges = np.array([[0, 1], [0, 2], [1, 0], [2, 0], [1, 2], [2, 1]])
    return FormationSpec((0, 1, 2), positions, np.zeros(3), edges, "fov-triangle")


@pytest.fixture(scope="module")
def fov_nmpc() -> BearingNmpc:
    return BearingNmpc(NmpcConfig(fov_constraint=True, fov_deg=120.0))


def _first_yaw_rate(nmpc: BearingNmpc, search: FovSearch, knows: str) -> float:
    """Agent 0's commanded body yaw rate (rad/s) on its first step, knowing about unseen
    agent 1 `knows`: "observed" (1's fresh bearing of 0 and its yaw), "memory" (0's own
    bearing of 1, 0.5 s old) or "nothing"."""
    spec = _triangle()
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(fov_search=search), nmpc)
    nmpc.reset()
    core.set_reference(reference_from_spec(spec))
    core.on_state(VehicleState(NOW_S, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                               np.zeros(3)))
    core.on_own_bearings([2], np.array([[1.0, 0.0, 0.0]]), NOW_S)
    if knows == "observed":
        core.on_neighbour_yaw(1, 0.0, NOW_S)
        core.on_neighbour_bearings(1, [0], np.array([[0.0, -1.0, 0.0]]), [NOW_S])
    elif knows == "memory":
        core.on_own_bearings([1], np.array([[0.0, 1.0, 0.0]]), NOW_S - 0.5)
    step = core.step(NOW_S)
    assert step.mode is StepMode.FLYING and step.solver_status is not None
    assert not step.solver_status.is_fallback, step.solver_status
    return float(step.thrust_rates.rates_body_rad_s[2])


@pytest.mark.parametrize("knows", ["observed", "memory"])
def test_predicted_unseen_neighbour_turns_the_camera_toward_it(fov_nmpc: BearingNmpc,
                                                               knows: str) -> None:
    """Agent 1 is 90 deg left of a 120 deg camera and not seen: without the search nothing
    turns agent 0 (its only measured neighbour is ahead and in view); with it, knowing
    where agent 1 is from 1's own measurement or from 0's last bearing, it yaws left."""
    off = _first_yaw_rate(fov_nmpc, FovSearch.OFF, knows)
    on = _first_yaw_rate(fov_nmpc, FovSearch.PREDICTED, knows)
    assert abs(off) < 0.05, off
    assert on > 0.2, on


def test_nothing_known_gives_no_slot_unless_searching_toward_the_desired_bearing(
        fov_nmpc: BearingNmpc) -> None:
    """PREDICTED gives an unseen neighbour nobody knows about no slot (no turn); DESIRED
    looks where it should be, its desired bearing (+y: a left turn)."""
    assert abs(_first_yaw_rate(fov_nmpc, FovSearch.PREDICTED, "nothing")) < 0.05
    assert _first_yaw_rate(fov_nmpc, FovSearch.DESIRED, "nothing") > 0.2


def test_the_unseen_slot_does_not_steer_the_bearing_cost() -> None:
    """Without the field-of-view constraint the unseen slot's vanishing bearing weight
    leaves the command as it is without the search."""
    nmpc = BearingNmpc(NmpcConfig())
    off = _first_yaw_rate(nmpc, FovSearch.OFF, "observed")
    on = _first_yaw_rate(nmpc, FovSearch.PREDICTED, "observed")
    assert abs(on - off) < 1e-3, (off, on)


def test_bad_fov_search_settings_are_refused() -> None:
    nmpc = BearingNmpc(NmpcConfig())
    with pytest.raises(ValueError, match="fov_search"):
        AgentCore(0, VehicleParams(), replace(AgentCoreConfig(), fov_search="look"),  # type: ignore[arg-type]
                  nmpc)
    with pytest.raises(ValueError, match="unseen_memory_s"):
        AgentCore(0, VehicleParams(), AgentCoreConfig(unseen_memory_s=2.0), nmpc)


@pytest.mark.parametrize("search", [FovSearch.OFF, FovSearch.PREDICTED])
def test_an_agent_that_sees_nobody_turns_in_place_only_when_searching(
        fov_nmpc: BearingNmpc, search: FovSearch) -> None:
    """No bearing either way (a camera that sees nobody, seen by nobody): the hold for want of
    data turns at search_yaw_rate_rad_s with the search, and holds its yaw without it."""
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(fov_search=search), fov_nmpc)
    core.set_reference(reference_from_spec(_triangle()))
    core.on_state(VehicleState(NOW_S, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                               np.zeros(3)))
    step = core.step(NOW_S)
    assert step.mode is StepMode.HOLD and step.hold_reason is HoldReason.NO_DATA
    yaw_rate = float(step.thrust_rates.rates_body_rad_s[2])
    if search is FovSearch.OFF:
        assert abs(yaw_rate) < 1e-9
    else:
        assert yaw_rate > 0.5 * AgentCoreConfig().search_yaw_rate_rad_s, yaw_rate


@pytest.mark.parametrize("seed", [5])
def test_lockstep_search_keeps_more_neighbours_in_view_with_the_yaw_tree(seed: int) -> None:
    """camera3 (desired bearings inside a 120 deg camera) from the campaign's random start
    `seed`, yaw tree and tilt bound on (the shipped NMPC), field-of-view constraint on: with
    the search fewer of the edges' bearings are lost and the formation converges; without
    it this start leaves an agent blind and the formation stuck (docs/results.md section 5,
    third pass: 0.71 against 0.16 out of view over 5 s)."""
    config = CampaignConfig(desired="shipped", formations=(CAMERA3,), controllers=("mpc",),
                            fov_deg=120.0, fov_constraint=True, duration_s=3.0)
    desired, positions, yaws, prephase, setup = task_flight(
        RunTask(seed, 3, "mpc", CAMERA3), config)
    pool = NmpcPool(config.vehicle(), campaign_nmpc_config(config))
    results = {}
    for search in (FovSearch.OFF, FovSearch.PREDICTED):
        flown = replace(setup, core=replace(setup.core, fov_search=search))
        results[search] = run_flight(desired, positions, yaws, flown, config.vehicle(), pool,
                                     prephase)
        assert results[search].failure is None
    off, on = results[FovSearch.OFF], results[FovSearch.PREDICTED]
    assert on.out_of_view_share < off.out_of_view_share - 0.2, (off.out_of_view_share,
                                                                on.out_of_view_share)
    assert error_to_angle_deg(on.error_at(3.0)) < 10.0 < error_to_angle_deg(off.error_at(3.0))


def test_fly_cli_takes_fov_search_and_records_it(tmp_path: Path) -> None:
    out = tmp_path / "fly.json"
    command = [sys.executable, "-m", "launcher", "fly", "--formation", str(CAMERA3),
               "--duration", "0.5", "--rate", "30", "--bearing-frame", "body",
               "--fov-deg", "120", "--fov-constraint", "on", "--json", str(out)]
    bad = subprocess.run(command + ["--fov-search", "look"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "--fov-search must be one of" in bad.stdout + bad.stderr
    good = subprocess.run(command + ["--fov-search", "predicted"], capture_output=True,
                          text=True, timeout=120)
    assert good.returncode == 0, good.stdout + good.stderr
    assert json.loads(out.read_text())["config"]["fov_search"] == "predicted"


def test_agent_fov_search_flag_reaches_the_core_and_a_bad_one_is_refused() -> None:
    """`formation agent --fov-search` (in-process: the merged settings)."""
    settings = resolve_settings(AgentFlags(agent_id=5, fov_search="predicted"), None)
    assert settings.core.fov_search is FovSearch.PREDICTED
    assert resolve_settings(AgentFlags(agent_id=5), None).core.fov_search is FovSearch.OFF
    with pytest.raises(typer.BadParameter, match="--fov-search"):
        resolve_settings(AgentFlags(agent_id=5, fov_search="look"), None)
