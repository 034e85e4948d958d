"""`formation agent --config FILE`: every field of a vehicle TOML acts, a bad one exits 2.

In-process: the merged settings of the shipped deploy/vehicles files. Processes: the real
`formation agent` refusing bad files, and a real swarm whose agent flies the file's
sqp_iterations (its AgentStatus says how many iterations each step ran).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer

from agent.cli import AgentFlags, resolve_settings
from agent.nmpc import NmpcConfig
from agent.rigidity_controller import RigidityConfig
from agent.vehicle_config import load_agent_config, nmpc_config_with
from formation.errors import ConfigError
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from tests.conftest import REPO, free_port
from tests.swarm_harness import Observer, TestSwarm, wait_for

pytestmark = pytest.mark.serial

FIG4_3 = load_formation(resolve_formation("fig4-3"))
VEHICLE_FILES = sorted((REPO / "deploy" / "vehicles").glob("*.toml"))


@pytest.mark.parametrize("path", VEHICLE_FILES, ids=lambda p: p.stem)
def test_every_field_of_a_shipped_vehicle_file_reaches_the_agent(path: Path) -> None:
    config = load_agent_config(path)
    ctl, limits = config.controller, config.limits
    assert ctl.horizon_steps and ctl.step_s and limits.max_thrust and limits.min_thrust
    settings = resolve_settings(AgentFlags(), path)
    assert settings.agent_id == config.id and settings.swarm == config.swarm
    assert settings.vehicle == "mavsdk" and settings.mavsdk_url == config.mavsdk_url
    assert settings.zenoh_config == config.zenoh_config
    assert settings.takeoff_height_m == config.takeoff_height_m
    assert settings.controller == ctl.kind and settings.rate_hz == ctl.rate_hz
    nmpc = nmpc_config_with(NmpcConfig(), settings.nmpc_settings)
    assert nmpc.horizon_steps == ctl.horizon_steps and nmpc.sqp_iterations == ctl.sqp_iterations
    assert nmpc.horizon_s == pytest.approx(ctl.horizon_steps * ctl.step_s)
    assert settings.core.rigidity.gain == ctl.rigidity_gain
    assert settings.core.rigidity.max_speed_m_s == limits.max_speed_m_s
    assert settings.core.rigidity.max_yaw_rate_rad_s == limits.max_yaw_rate_rad_s
    p, peak = settings.params, VehicleParams().rotor_thrust_peak_n
    assert p.thrust_max_n == pytest.approx(limits.max_thrust * peak)
    assert p.thrust_min_n == pytest.approx(limits.min_thrust * peak)
    assert p.rates_xy_max_rad_s == limits.max_roll_pitch_rate_rad_s
    assert p.rate_z_max_rad_s == limits.max_yaw_rate_rad_s
    assert p.tilt_max_rad == pytest.approx(limits.max_tilt_rad)
    assert limits.max_tilt_rad is not None and ctl.kind == "mpc"
    assert settings.soft_constraints.tilt_limit_deg == pytest.approx(
        math.degrees(limits.max_tilt_rad))  # the NMPC's tilt bound too


def test_a_field_left_out_keeps_the_built_in_value(tmp_path: Path) -> None:
    path = tmp_path / "agent-5.toml"
    path.write_text("id = 5\n[controller]\nsqp_iterations = 1\n")
    settings = resolve_settings(AgentFlags(), path)
    assert settings.params == VehicleParams() and settings.rate_hz == 50.0
    assert settings.core.rigidity == RigidityConfig() and settings.controller == "mpc"
    nmpc = nmpc_config_with(NmpcConfig(), settings.nmpc_settings)
    assert nmpc.sqp_iterations == 1 and nmpc.horizon_steps == NmpcConfig().horizon_steps
    assert nmpc.horizon_s == pytest.approx(NmpcConfig().horizon_s)


def test_a_flag_may_repeat_a_field_but_not_change_it(tmp_path: Path) -> None:
    path = tmp_path / "agent-5.toml"
    path.write_text('id = 5\nswarm = "blue"\n[controller]\nrate_hz = 40.0\n')
    assert resolve_settings(AgentFlags(agent_id=5, swarm="blue"), path).rate_hz == 40.0
    with pytest.raises(ConfigError) as err:
        resolve_settings(AgentFlags(rate=50.0), path)
    assert err.value.field == "controller.rate_hz" and "--rate" in err.value.reason


def test_min_thrust_above_the_thrust_bound_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "agent-5.toml"
    path.write_text("id = 5\n[limits]\nmin_thrust = 0.9\n")  # the built-in bound is 0.85
    with pytest.raises(ConfigError) as err:
        resolve_settings(AgentFlags(), path)
    assert err.value.field == "limits.min_thrust"


def run_agent(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "launcher", "agent", *args],
                          capture_output=True, text=True, timeout=60, cwd=REPO)


def test_a_misspelt_field_exits_2_naming_file_field_and_the_allowed_ones(tmp_path: Path):
    path = tmp_path / "agent-0.toml"
    path.write_text("id = 0\n[controller]\nsqp_iteration = 1\n")
    result = run_agent("--config", str(path), "--vehicle", "zenoh")
    assert result.returncode == 2, result.stderr
    assert str(path) in result.stderr and "controller.sqp_iteration" in result.stderr
    assert "controller.sqp_iterations" in result.stderr  # among the allowed ones


def test_a_field_the_vehicle_would_ignore_exits_2(tmp_path: Path):
    path = tmp_path / "agent-0.toml"
    path.write_text('id = 0\nmavsdk_url = "udpin://0.0.0.0:14540"\n')
    result = run_agent("--config", str(path), "--vehicle", "zenoh")
    assert result.returncode == 2, result.stderr
    assert str(path) in result.stderr and "'mavsdk_url'" in result.stderr


@pytest.mark.slow
def test_the_files_tilt_limit_bounds_the_nmpc_and_a_flag_may_not_change_it(tmp_path: Path):
    path = tmp_path / "agent-5.toml"
    path.write_text("id = 5\n[limits]\nmax_tilt_deg = 30.0\n")
    settings = resolve_settings(AgentFlags(tilt_limit_deg="30"), path)
    assert settings.soft_constraints.nmpc_changes()["tilt_limit_deg"] == pytest.approx(30.0)
    with pytest.raises(ConfigError) as err:
        resolve_settings(AgentFlags(tilt_limit_deg="45"), path)
    assert err.value.field == "limits.max_tilt_deg" and "--tilt-limit-deg" in err.value.reason
    with pytest.raises(ConfigError, match="limits.max_tilt_deg"):
        resolve_settings(AgentFlags(tilt_limit_deg="off"), path)  # off is a change too
    assert resolve_settings(AgentFlags(agent_id=5, tilt_limit_deg="45"), None) \
        .soft_constraints.tilt_limit_deg == 45.0
    assert resolve_settings(AgentFlags(agent_id=5), None).soft_constraints.tilt_limit_deg \
        == pytest.approx(math.degrees(VehicleParams().tilt_max_rad))  # the vehicle's 35 deg
    assert resolve_settings(AgentFlags(agent_id=5, tilt_limit_deg="off"), None) \
        .soft_constraints.tilt_limit_deg is None  # the paper's problem
    with pytest.raises(typer.BadParameter, match="degrees or off"):
        resolve_settings(AgentFlags(agent_id=5, tilt_limit_deg="steep"), None)
    with pytest.raises(typer.BadParameter, match="only the mpc"):
        resolve_settings(AgentFlags(agent_id=5, controller="rigidity", tilt_limit_deg="30"),
                         None)


def test_sqp_iterations_from_the_file_is_what_the_agent_runs(tmp_path: Path):
    one, two = FIG4_3.ids[0], FIG4_3.ids[1]
    config = tmp_path / f"agent-{one}.toml"
    config.write_text(f"id = {one}\n[controller]\nsqp_iterations = 1\n")
    with TestSwarm(tmp_path, 3, controller="mpc", router_port=free_port(),
                   extra={f"agent-{one}": ["--config", str(config)]}) as swarm:
        obs = swarm.observer()
        swarm.start()
        assert obs.wait_flying(3, timeout_s=120.0), swarm.procs.log(f"agent-{one}")
        t0 = time.time()
        assert wait_for(lambda: len(solved(obs, one, t0)) >= 5
                        and len(solved(obs, two, t0)) >= 5, 20.0)
        assert set(solved(obs, one, t0)) == {1}
        assert set(solved(obs, two, t0)) == {NmpcConfig().sqp_iterations}
        codes = swarm.stop()
    assert all(code == 0 for code in codes.values()), codes


def solved(obs: Observer, agent_id: int, t0: float) -> list[int]:
    """Iterations of the steps this agent flew on a warm-started solve since t0."""
    with obs._lock:
        statuses = [s for t, s in obs.history[agent_id] if t >= t0]
    return [s.iterations for s in statuses if s.mode == "flying" and s.solver_status == "ok"
            and s.iterations < NmpcConfig().cold_start_iterations]
