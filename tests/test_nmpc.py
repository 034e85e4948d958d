"""The bearing NMPC with real CasADi: model, closed loop, bounds, slots, cache, fallbacks."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.modes import SolverStatus
from agent.nmpc import BearingNmpc, IpoptReference, NmpcConfig, NmpcInputs
from agent.nmpc_cache import cache_key, generate_source
from agent.nmpc_model import (
    OcpStructure,
    build_ocp,
    predicted_bearing_function,
    rk4_step_function,
    split_variables,
)
from formation.bearings import bearing_yaw
from formation.metrics import error_to_angle_deg
from formation.quaternion import quat_from_euler, yaw_from_quaternion
from formation.vehicle import VehicleParams
from tests.conftest import REPO

SLOTS = 4


@pytest.fixture(scope="session")
def cache_dir(shared_nmpc_cache: Path) -> Path:
    return shared_nmpc_cache


@pytest.fixture(scope="session")
def nmpc(cache_dir: Path) -> BearingNmpc:
    """Built once per session (from the session's shared build cache)."""
    return BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3), VehicleParams())


def _inputs(q: np.ndarray, v: np.ndarray, bearings: np.ndarray, desired: np.ndarray,
            **overrides: object) -> NmpcInputs:
    count = len(bearings)
    padded_b, padded_d, weights = np.zeros((SLOTS, 3)), np.zeros((SLOTS, 3)), np.zeros(SLOTS)
    padded_b[:count], padded_d[:count], weights[:count] = bearings, desired, 1.0
    fields: dict[str, Any] = dict(quaternion_world=q, velocity_world=v, bearings_yaw=padded_b,
                                  desired_bearings_yaw=padded_d, slot_weights=weights,
                                  d_hat_m=np.full(SLOTS, 2.0))
    fields.update(overrides)
    return NmpcInputs(**fields)


def _as_vector(result) -> np.ndarray:
    return np.concatenate([[result.command.thrust_n], result.command.rates_body_rad_s])


def test_predicted_bearing_matches_formation_bearings_and_its_jacobian() -> None:
    beta_fn = predicted_bearing_function()
    jac_fn = beta_fn.jacobian()
    rng = np.random.default_rng(3)
    for _ in range(10):
        roll, pitch = rng.uniform(-0.5, 0.5, 2)
        q = quat_from_euler(roll, pitch, rng.uniform(-np.pi, np.pi))
        x = np.concatenate([q, rng.normal(size=3), rng.normal(size=3)])
        b0 = rng.normal(size=3)
        b0 /= np.linalg.norm(b0)
        d_hat, v_f, t = rng.uniform(1, 3), rng.normal(size=3) * 0.5, rng.uniform(0, 1.5)
        beta = np.asarray(beta_fn(x, b0, d_hat, v_f, t)).ravel()
        neighbour = b0 * d_hat + v_f * t
        expected = bearing_yaw(x[7:10], float(yaw_from_quaternion(q)), neighbour)
        assert np.allclose(beta, expected, atol=1e-6)
        jacobian = np.asarray(jac_fn(x, b0, d_hat, v_f, t, beta)[0])
        step = 1e-6
        finite_difference = np.column_stack([
            (np.asarray(beta_fn(x + step * e, b0, d_hat, v_f, t)).ravel()
             - np.asarray(beta_fn(x - step * e, b0, d_hat, v_f, t)).ravel()) / (2 * step)
            for e in np.eye(10)])
        assert np.allclose(jacobian, finite_difference, atol=1e-6)


def test_agent_drives_triangle_bearing_error_below_2deg_within_5s(nmpc: BearingNmpc) -> None:
    neighbours = np.array([[2.0, 0.0, 0.0], [1.0, 1.7, 0.3]])
    goal_position, goal_yaw = np.zeros(3), 0.2
    desired = np.array([bearing_yaw(goal_position, goal_yaw, n) for n in neighbours])
    state = np.concatenate([quat_from_euler(0.1, -0.1, -0.5), np.zeros(3), [-0.8, 0.6, -0.4]])
    simulate = rk4_step_function(nmpc.params.mass_kg, substeps=2)
    nmpc.reset()
    worst_deg = []
    for _ in range(int(5.0 / 0.02)):
        q = state[:4] / np.linalg.norm(state[:4])
        psi = float(yaw_from_quaternion(q))
        measured = np.array([bearing_yaw(state[7:10], psi, n) for n in neighbours])
        worst_deg.append(float(error_to_angle_deg(
            np.linalg.norm(measured - desired, axis=1).max())))
        result = nmpc.solve(_inputs(q, state[4:7], measured, desired))
        assert result.status == SolverStatus.OK
        state = np.asarray(simulate(state, _as_vector(result), 0.02)).ravel()
    assert worst_deg[0] > 20.0
    assert worst_deg[-1] < 2.0


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    roll=st.floats(-1.0, 1.0), pitch=st.floats(-1.0, 1.0), yaw=st.floats(-np.pi, np.pi),
    velocity=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    bearings=st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=4,
                      max_size=4),
    desired=st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=4,
                     max_size=4),
    weights=st.lists(st.floats(0, 10), min_size=4, max_size=4),
)
def test_command_is_finite_and_within_bounds(nmpc: BearingNmpc, roll: float, pitch: float,
                                             yaw: float, velocity: list, bearings: list,
                                             desired: list, weights: list) -> None:
    def unit(rows: list) -> np.ndarray:
        a = np.asarray(rows, float) + np.array([1e-3, 0.0, 0.0])
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    nmpc.reset()
    result = nmpc.solve(NmpcInputs(quat_from_euler(roll, pitch, yaw), np.asarray(velocity),
                                   unit(bearings), unit(desired), np.asarray(weights),
                                   np.full(SLOTS, 2.0)))
    u = _as_vector(result)
    assert result.command.is_finite()
    assert np.all(u >= nmpc.input_lower - 1e-12) and np.all(u <= nmpc.input_upper + 1e-12)
    assert result.predicted_positions_yaw.shape == (nmpc.structure.horizon_steps + 1, 3)


def test_unused_slots_with_arbitrary_contents_change_nothing(nmpc: BearingNmpc) -> None:
    q, v = quat_from_euler(0.2, -0.1, 0.7), np.array([0.3, -0.2, 0.1])
    bearings = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    desired = np.array([[0.8, 0.6, 0.0], [-0.6, 0.8, 0.0]])
    nmpc.reset()
    clean = nmpc.solve(_inputs(q, v, bearings, desired))
    junk = _inputs(q, v, bearings, desired)
    junk_bearings, junk_desired, junk_d_hat = (junk.bearings_yaw.copy(),
                                               junk.desired_bearings_yaw.copy(),
                                               junk.d_hat_m.copy())
    junk_bearings[2:] = [[np.nan, 5.0, -3.0], [0.0, 0.0, 0.0]]
    junk_desired[2:] = [[0.0, 0.0, 1.0], [np.inf, 1.0, 2.0]]
    junk_d_hat[2:] = [-4.0, np.nan]
    nmpc.reset()
    dirty = nmpc.solve(dataclasses.replace(junk, bearings_yaw=junk_bearings,
                                           desired_bearings_yaw=junk_desired,
                                           d_hat_m=junk_d_hat))
    assert clean.status == dirty.status == SolverStatus.OK
    assert np.array_equal(_as_vector(clean), _as_vector(dirty))


SHORT_NMPC_BUILD = """
import sys
from pathlib import Path
from agent.nmpc import BearingNmpc, NmpcConfig
from formation.vehicle import VehicleParams
from tests.conftest import REPO
config = NmpcConfig(cache_dir=Path(sys.argv[1]), horizon_steps=5, horizon_s=0.5)
build = BearingNmpc(config, VehicleParams()).build
print(build.compiled, build.cache_hit, build.build_s, build.key, flush=True)
"""


def test_cached_build_is_at_least_10x_faster_and_options_change_the_key(
        nmpc: BearingNmpc, tmp_path: Path) -> None:
    """Two processes build the same (short) problem into an empty cache at once: one
    compiles it, the other waits for it and loads it (agent/nmpc_cache.py's build lock);
    loading it again here is at least 10x faster than the compile."""
    builders = [subprocess.Popen([sys.executable, "-c", SHORT_NMPC_BUILD, str(tmp_path)],
                                 cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True) for _ in range(2)]
    outcomes = [builder.communicate(timeout=280) for builder in builders]
    assert [b.returncode for b in builders] == [0, 0], [err[-2000:] for _, err in outcomes]
    builds = sorted(out.split() for out, _ in outcomes)  # the compile ("False") first
    assert [(b[0], b[1]) for b in builds] == [("True", "False"), ("True", "True")]
    assert builds[0][3] == builds[1][3] and len(list(tmp_path.glob("nmpc*.so"))) == 1
    short = NmpcConfig(cache_dir=tmp_path, horizon_steps=5, horizon_s=0.5)
    second = BearingNmpc(short, VehicleParams())
    assert second.build.cache_hit and second.build.key == builds[0][3]
    assert second.build.build_s * 10 <= float(builds[0][2])
    shorter = build_ocp(OcpStructure(horizon_steps=10))
    source = generate_source([shorter.qp_data, shorter.objective], "nmpc")
    options = NmpcConfig().compile_options()
    assert cache_key(source, options) not in (second.build.key, nmpc.build.key)
    assert cache_key(source, dataclasses.replace(options, flags=("-O1",))) != cache_key(
        source, options)


def test_nan_measurement_falls_back_without_nan_command(nmpc: BearingNmpc) -> None:
    q, v = quat_from_euler(0.1, 0.0, 0.0), np.zeros(3)
    bearings = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    nmpc.reset()
    hover = nmpc.solve(_inputs(q, v, bearings, bearings, bearings_yaw=np.full((SLOTS, 3),
                                                                               np.nan)))
    assert hover.status == SolverStatus.INVALID_INPUT and hover.command.is_finite()
    assert hover.command.thrust_n == pytest.approx(nmpc.params.weight_n)
    ok = nmpc.solve(_inputs(q, v, bearings, bearings))
    assert ok.status == SolverStatus.OK
    bad = _inputs(q, v, bearings, bearings)
    broken = bad.bearings_yaw.copy()
    broken[0, 1] = np.nan
    shifted = nmpc.solve(dataclasses.replace(bad, bearings_yaw=broken))
    assert shifted.status == SolverStatus.INVALID_INPUT and shifted.command.is_finite()
    assert np.all(np.isfinite(shifted.predicted_positions_yaw))
    for _ in range(200):
        last = nmpc.solve(dataclasses.replace(bad, bearings_yaw=broken))
    assert last.status == SolverStatus.INVALID_INPUT
    assert last.command.thrust_n == pytest.approx(nmpc.params.weight_n)


def test_time_budget_overrun_falls_back_to_shifted_plan(cache_dir: Path) -> None:
    strict = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=0.0))
    q, v = quat_from_euler(0.1, 0.0, 0.0), np.zeros(3)
    bearings = np.array([[1.0, 0.0, 0.0]])
    first = strict.solve(_inputs(q, v, bearings, bearings))  # cold start has no budget
    second = strict.solve(_inputs(q, v, bearings, bearings))
    assert first.status == SolverStatus.OK
    assert second.status == SolverStatus.FALLBACK_SHIFTED and second.command.is_finite()


def test_rti_step_is_close_to_the_ipopt_optimum(nmpc: BearingNmpc) -> None:
    reference = IpoptReference(nmpc)
    q, v = quat_from_euler(0.3, -0.2, 1.0), np.array([0.5, 0.0, -0.2])
    bearings = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -0.6, 0.8]])
    desired = np.array([[0.8, 0.6, 0.0], [-0.6, 0.8, 0.0], [0.0, -0.8, 0.6]])
    inputs = _inputs(q, v, bearings, desired)
    nmpc.reset()
    nmpc.solve(inputs)  # cold start: converges
    parameters, psi0 = nmpc.parameters_for(inputs)
    guess = nmpc.initial_guess(parameters, psi0)
    nmpc.solve(inputs)
    optimum = reference.solve(parameters, guess)
    assert optimum.success
    assert nmpc.plan is not None
    rti = nmpc.rollout_cost(nmpc.plan.inputs, parameters)
    best = nmpc.rollout_cost(split_variables(optimum.w, 15)[1], parameters)
    assert (rti - best) / best < 1e-3
    assert math.isfinite(rti)
