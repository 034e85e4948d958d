"""The NMPC's look-ahead constraint (NmpcConfig.fov_lookahead, docs/math.md item 19): the
predicted horizontal velocity stays in the camera's cone, up to a blind speed."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.nmpc import BearingNmpc, IpoptReference, NmpcConfig, NmpcInputs
from agent.nmpc_model import merge_variables


def _backward_inputs(slots: int) -> NmpcInputs:
    """Hover facing +x; the one neighbour 2 m behind, the formation asked to fly 2 m/s back."""
    behind = np.tile([-1.0, 0.0, 0.0], (slots, 1))
    weights = np.zeros(slots)
    weights[0] = 1.0
    velocity = np.array([-2.0, 0.0, 0.0])
    return NmpcInputs(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), behind, behind.copy(),
                      weights, np.full(slots, 2.0), velocity_desired_yaw=velocity,
                      formation_velocity_yaw=velocity)


def _worst_blind_speed(states: np.ndarray, fov_deg: float) -> float:
    """The largest horizontal speed of a node whose velocity is outside the cone about its
    heading (0 when every node's is inside), computed from the plan's states directly."""
    worst = 0.0
    for x in states:
        qw, qx, qy, qz = x[0:4] / np.linalg.norm(x[0:4])
        heading = np.array([1 - 2 * (qy**2 + qz**2), 2 * (qx * qy + qw * qz)])
        velocity = x[4:6]
        speed = float(np.linalg.norm(velocity))
        if speed < 1e-9:
            continue
        angle = math.degrees(math.acos(np.clip(heading @ velocity
                                               / (np.linalg.norm(heading) * speed), -1, 1)))
        if angle > fov_deg / 2:
            worst = max(worst, speed)
    return worst


def test_lookahead_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="fov_blind_speed_m_s"):
        NmpcConfig(fov_lookahead=True, fov_blind_speed_m_s=0.0)
    with pytest.raises(ValueError, match="fov_lookahead_penalty"):
        NmpcConfig(fov_lookahead=True, fov_lookahead_penalty=math.nan)
    with pytest.raises(ValueError, match="below 360"):
        NmpcConfig(fov_lookahead=True, fov_deg=360.0)
    with pytest.raises(ValueError, match="riccati"):
        NmpcConfig(fov_lookahead=True, qp_solver="hpipm")
    assert NmpcConfig().soft_parameters["lookahead_penalty"] == 0.0  # off by default
    assert NmpcConfig(fov_lookahead=True).soft_constraints


def test_native_lookahead_step_is_ipopts_optimum_and_flies_where_it_looks() -> None:
    """Asked to fly 2 m/s straight back, the free plan does (blind, outside a 120 deg
    camera). With the look-ahead the converged native step (Riccati IPM) = ipopt on the
    explicit-slack problem, its look-ahead margin is kept at every node, and no node flies
    faster outside the cone than the blind speed allows straight back (the 1.5 s horizon is
    too short to turn round: it backs off at v_b / (1 + cos 60 deg) = 0.33 m/s)."""
    config = NmpcConfig(fov_lookahead=True, fov_deg=120.0, cold_start_iterations=30,
                        time_budget_ms=1e4)
    inputs = _backward_inputs(config.slots)
    free = BearingNmpc(replace(config, fov_lookahead=False))
    free.solve(inputs)
    assert free.plan is not None
    assert _worst_blind_speed(free.plan.states, 120.0) > 1.0

    nmpc = BearingNmpc(config)
    parameters, psi0 = nmpc.parameters_for(inputs)
    guess = nmpc.initial_guess(parameters, psi0)
    assert nmpc.solve(inputs).status.value == "ok"
    assert nmpc.plan is not None
    w = merge_variables(nmpc.plan.states, nmpc.plan.inputs)
    optimum = IpoptReference(nmpc).solve(parameters, guess)
    assert optimum.success
    cost = nmpc.trajectory_cost(w, parameters)
    assert cost == pytest.approx(nmpc.trajectory_cost(optimum.w, parameters), rel=1e-7)
    assert np.max(np.abs(w - optimum.w)) < 1e-4  # the body rates' flat directions
    assert nmpc.lookahead_margin(w, parameters) > -1e-6
    free_w = merge_variables(free.plan.states, free.plan.inputs)
    assert nmpc.lookahead_margin(free_w, parameters) < -1.0
    back_limit = config.fov_blind_speed_m_s / (1 + math.cos(math.radians(60.0)))
    assert _worst_blind_speed(nmpc.plan.states, 120.0) <= back_limit + 1e-3
    free_parameters, _ = free.parameters_for(inputs)
    assert math.isinf(free.lookahead_margin(w, free_parameters))  # off: no entry in use
