"""The native NMPC step (agent/nmpc_native.py) against the CasADi step and ipopt: real solves."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest

import agent.nmpc_cache as nmpc_cache
from agent.bench_mpc import draw_scenario, scenario_inputs
from agent.modes import SolverStatus
from agent.nmpc import (
    BearingNmpc,
    IpoptReference,
    NmpcConfig,
    NmpcInputs,
    NmpcResult,
    ObservedSlots,
)
from agent.nmpc_model import rk4_step_function, split_variables
from formation.quaternion import quat_from_euler

SLOTS = 4


@pytest.fixture(scope="module")
def cache_dir(shared_nmpc_cache: Path) -> Path:
    return shared_nmpc_cache


@pytest.fixture(scope="module")
def native(cache_dir: Path) -> BearingNmpc:
    nmpc = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3,
                                  tilt_limit_deg=None))  # the reference's problem
    assert nmpc.native is not None and nmpc.build.compiled
    return nmpc


@pytest.fixture(scope="module")
def reference(cache_dir: Path) -> BearingNmpc:
    """The same step through CasADi's hpipm conic (uncompiled functions: same numbers)."""
    nmpc = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3, native=False,
                                  tilt_limit_deg=None,
                                  compile=False))
    assert nmpc.native is None
    return nmpc


def _vector(result: NmpcResult) -> np.ndarray:
    return np.concatenate([[result.command.thrust_n], result.command.rates_body_rad_s])


def _qp_tolerance(nmpc: BearingNmpc, command: np.ndarray) -> float:
    """1e-4, or 5e-3 with an input bound active: HPIPM's interior point then stops up to
    ~2e-3 inside the bound (measured: -1.4978 for a -1.5 rad/s yaw-rate bound, and the
    other inputs move with it), while the native solver's bound projection lands on it."""
    on_bound = (np.abs(command - nmpc.input_lower) < 5e-3) | (np.abs(command - nmpc.input_upper)
                                                             < 5e-3)
    return 5e-3 if bool(np.any(on_bound)) else 1e-4


def _with_observed(inputs: NmpcInputs, rng: np.random.Generator) -> NmpcInputs:
    directions = rng.normal(size=(3, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    desired = directions + rng.normal(scale=0.2, size=(3, 3))
    desired /= np.linalg.norm(desired, axis=1, keepdims=True)
    observed = ObservedSlots(directions, desired, np.array([1.0, 0.0, 0.5]),
                             np.array([2.0, 2.0, 2.0]), rng.normal(scale=0.2, size=(3, 3)))
    velocities = rng.normal(scale=0.2, size=(SLOTS, 3))
    return dataclasses.replace(inputs, observed=observed, neighbour_velocities_yaw=velocities,
                               yaw_agreement_rad=float(rng.uniform(-3.5, 3.5)),
                               yaw_agreement_gain=float(rng.uniform(-0.2, 1.2)))


def test_native_step_equals_the_casadi_step_in_closed_loop(native: BearingNmpc,
                                                           reference: BearingNmpc) -> None:
    """Same parameters (to rounding), same shifted warm start, same plan to the QP tolerance."""
    simulate = rk4_step_function(native.params.mass_kg, substeps=2)
    rng = np.random.default_rng(3)
    for loop in range(3):
        scenario = draw_scenario(rng)
        native.reset()
        reference.reset()
        for _ in range(6):
            inputs = scenario_inputs(scenario, SLOTS, 2.0)
            if loop == 2:
                inputs = _with_observed(inputs, rng)
            parameters, psi0 = reference.parameters_for(inputs)
            guess = native.initial_guess(parameters, psi0)  # Python's shift of the C plan
            fast, slow = native.solve(inputs), reference.solve(inputs)
            assert native.native is not None
            used_parameters, used_guess = native.native.last_problem()
            np.testing.assert_allclose(used_parameters, parameters, rtol=0, atol=1e-12)
            np.testing.assert_allclose(used_guess, guess, rtol=0, atol=1e-9)
            assert fast.status == slow.status == SolverStatus.OK
            assert fast.iterations == slow.iterations
            gap = np.abs(_vector(fast) - _vector(slow))
            assert np.all(gap <= _qp_tolerance(native, _vector(fast))), (_vector(fast),
                                                                         _vector(slow))
            assert fast.cost == pytest.approx(slow.cost, rel=1e-5)
            np.testing.assert_allclose(fast.predicted_positions_yaw,
                                       slow.predicted_positions_yaw, atol=1e-4)
            u = _vector(fast)
            scenario.state = np.asarray(simulate(scenario.state, u, 0.02)).ravel()
            scenario.neighbours_world = (scenario.neighbours_world
                                         + scenario.formation_velocity_world * 0.02)


def test_riccati_ipm_equals_hpipm_with_active_input_bounds(native: BearingNmpc,
                                                           cache_dir: Path) -> None:
    """A cold start far from the goal saturates the rates: the barrier iterations run."""
    hpipm = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=1e3, qp_solver="hpipm",
                                   tilt_limit_deg=None))
    q, v = quat_from_euler(0.4, -0.3, 0.5), np.array([1.0, -0.5, 0.3])
    bearings = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    desired = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    inputs = NmpcInputs(q, v, bearings, desired, np.array([1.0, 1.0, 0.0, 0.0]),
                        np.full(SLOTS, 2.0))
    assert native.native is not None
    native.reset()
    native.native.profile(reset=True)
    for _ in range(3):
        a, b = native.solve(inputs), hpipm.solve(inputs)
        assert a.status == b.status == SolverStatus.OK
        np.testing.assert_allclose(_vector(a), _vector(b), atol=1e-4)
    plan = native.plan
    assert plan is not None
    at_bound = np.isclose(plan.inputs, native.input_upper, atol=1e-6) | np.isclose(
        plan.inputs, native.input_lower, atol=1e-6)
    assert at_bound.any()
    profile = native.native.profile()
    assert profile["qp_iterations"] > 2 * (native.config.cold_start_iterations + 2)


def test_native_step_is_close_to_the_ipopt_optimum(native: BearingNmpc) -> None:
    ipopt = IpoptReference(native)
    simulate = rk4_step_function(native.params.mass_kg, substeps=2)
    scenario = draw_scenario(np.random.default_rng(11))
    native.reset()
    worst = 0.0
    for step in range(8):
        inputs = scenario_inputs(scenario, SLOTS, 2.0)
        parameters, psi0 = native.parameters_for(inputs)
        guess = native.initial_guess(parameters, psi0)
        result = native.solve(inputs)
        plan = native.plan
        assert result.status == SolverStatus.OK and plan is not None
        if step > 0:
            optimum = ipopt.solve(parameters, guess)
            assert optimum.success
            best = native.rollout_cost(split_variables(optimum.w, 15)[1], parameters)
            worst = max(worst, (native.rollout_cost(plan.inputs, parameters) - best) / best)
        scenario.state = np.asarray(simulate(scenario.state, _vector(result), 0.02)).ravel()
    assert worst < 1e-3


def test_invalid_inputs_and_fallbacks_match_the_python_step(native: BearingNmpc,
                                                            reference: BearingNmpc) -> None:
    q, v = quat_from_euler(0.1, 0.0, 0.3), np.zeros(3)
    bearings = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    good = NmpcInputs(q, v, bearings, bearings, np.array([1.0, 1.0, 0.0, 0.0]),
                      np.full(SLOTS, 2.0))
    unused_nan = bearings.copy()
    unused_nan[3] = np.nan  # a slot with weight 0: its contents are ignored
    sequence = [
        good, dataclasses.replace(good, quaternion_world=np.array([np.nan, 0, 0, 1.0])),
        dataclasses.replace(good, bearings_yaw=unused_nan),
        dataclasses.replace(good, bearings_yaw=np.zeros((2, 3))),  # wrong shape
        dataclasses.replace(good, slot_weights=np.array([1.0, -1.0, 0.0, 0.0])),
        dataclasses.replace(good, d_hat_m=np.array([2.0, 0.0, 2.0, 2.0])),
        dataclasses.replace(good, observed=ObservedSlots(
            np.zeros((1, 3)), np.zeros((1, 3)), np.array([1.0]), np.array([np.inf]))),
        dataclasses.replace(good, yaw_agreement_rad=np.nan),
        dataclasses.replace(good, yaw_agreement_rad=0.4, yaw_agreement_gain=np.inf),
        dataclasses.replace(good, yaw_agreement_rad=0.4, yaw_agreement_gain=0.5),
        good,
    ] + [dataclasses.replace(good, velocity_world=np.full(3, np.inf))] * 80
    native.reset()
    reference.reset()
    for inputs in sequence:
        fast, slow = native.solve(inputs), reference.solve(inputs)
        assert fast.status == slow.status
        assert fast.command.is_finite()
        np.testing.assert_allclose(_vector(fast), _vector(slow), atol=1e-4)
    assert fast.status == SolverStatus.INVALID_INPUT and native.plan is None
    assert fast.command.thrust_n == pytest.approx(native.params.weight_n)


def test_native_time_budget_keeps_the_late_plan_as_warm_start(cache_dir: Path) -> None:
    strict = BearingNmpc(NmpcConfig(cache_dir=cache_dir, time_budget_ms=0.0))
    q, v = quat_from_euler(0.1, 0.0, 0.0), np.zeros(3)
    bearings = np.tile([1.0, 0.0, 0.0], (SLOTS, 1))
    inputs = NmpcInputs(q, v, bearings, bearings, np.array([1.0, 0, 0, 0]), np.full(SLOTS, 2.0))
    assert strict.solve(inputs).status == SolverStatus.OK  # a cold start has no budget
    late = strict.solve(inputs)
    assert late.status == SolverStatus.FALLBACK_SHIFTED and late.command.is_finite()
    assert late.iterations == strict.config.sqp_iterations
    assert strict.plan is not None and strict.plan.age_s == 0.0


def test_without_a_compiler_the_nmpc_flies_uncompiled_logged_once(
        cache_dir: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
        ) -> None:
    monkeypatch.setenv("CC", str(cache_dir / "no-such-compiler"))
    monkeypatch.setattr(nmpc_cache, "_warned_no_compiler", False)
    with caplog.at_level(logging.WARNING):
        first = BearingNmpc(NmpcConfig(cache_dir=cache_dir / "empty"))
        second = BearingNmpc(NmpcConfig(cache_dir=cache_dir / "empty"))
    assert first.native is None and not first.build.compiled and second.native is None
    assert sum("no C compiler" in r.getMessage() for r in caplog.records) == 1
    assert sum("without its tilt bound" in r.getMessage() for r in caplog.records) == 1
    assert first.config.tilt_limit_deg is None  # the bound needs the native step
    bearings = np.tile([1.0, 0.0, 0.0], (SLOTS, 1))
    result = first.solve(NmpcInputs(np.array([1.0, 0, 0, 0]), np.zeros(3), bearings, bearings,
                                    np.array([1.0, 0, 0, 0]), np.full(SLOTS, 2.0)))
    assert result.status == SolverStatus.OK and result.command.is_finite()


def test_saturated_plan_is_inside_the_bounds_exactly(native: BearingNmpc) -> None:
    """The barrier iterations end within their tolerance of a bound: projected back onto it
    (a draw of tests/test_nmpc.py's hypothesis test that once ended 1e-11 outside)."""
    def unit(rows: list[list[float]]) -> np.ndarray:
        a = np.asarray(rows, float) + np.array([1e-3, 0.0, 0.0])
        return np.asarray(a / np.linalg.norm(a, axis=1, keepdims=True))

    native.reset()
    result = native.solve(NmpcInputs(
        quat_from_euler(0.0, 0.5, 0.0), np.zeros(3),
        unit([[0, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0.25, 1]]), unit([[0, 0, 0]] * 4),
        np.array([0.0, 1.0, 4.0, 1.0]), np.full(SLOTS, 2.0)))
    plan = native.plan
    assert result.status == SolverStatus.OK and plan is not None
    assert np.isclose(plan.inputs, native.input_upper, atol=1e-9).any()
    assert np.all(plan.inputs >= native.input_lower - 1e-12)
    assert np.all(plan.inputs <= native.input_upper + 1e-12)
