"""The controller contract (agent/command.py): both controllers end in one thrust/rates
command, converted once per control step, clamped once before the vehicle."""

from __future__ import annotations

import numpy as np
import pytest

from agent.command import CommandBounds, CommandGate
from agent.core import ControlStep
from agent.modes import StepMode
from campaign.flight import FlightSetup, apply_command, deliver_measurements, make_cores
from campaign.solvers import NmpcPool
from formation.cascade import velocity_to_thrust_rates
from formation.spec import load_formation, resolve_formation
from formation.types import ThrustRates
from formation.vehicle import VehicleParams
from simulator.modes import CommandMode
from simulator.starts import initial_poses
from simulator.world import SimulatedSwarm

PARAMS = VehicleParams()
SPEC = load_formation(resolve_formation("fig4-3"))


def one_lockstep_tick(controller: str) -> tuple[list, SimulatedSwarm, list]:
    """The lock-step flight's first control step (campaign.flight), on its real parts."""
    setup = FlightSetup(controller=controller, seed=1)
    factory = NmpcPool(PARAMS) if controller == "mpc" else None
    cores = make_cores(SPEC, setup, PARAMS, factory)
    swarm = SimulatedSwarm(PARAMS, SPEC.n, seed=1)
    swarm.reset_hover(*initial_poses(SPEC, seed=1, perturb_m=0.5, perturb_yaw_deg=20.0))
    swarm.advance(0.02)
    deliver_measurements(cores, swarm, SPEC, setup, PARAMS, np.random.default_rng(1))
    steps = [core.step(swarm.time_s) for core in cores]
    for index, step in enumerate(steps):
        apply_command(swarm, index, step, CommandGate(PARAMS))
    return cores, swarm, steps


@pytest.mark.parametrize("controller", ["mpc", "rigidity"])
def test_both_controllers_send_thrust_and_rates_to_the_vehicle(controller: str) -> None:
    _, swarm, steps = one_lockstep_tick(controller)
    assert all(isinstance(step.thrust_rates, ThrustRates) for step in steps)
    assert all(step.mode is StepMode.FLYING for step in steps)
    # the simulator's own velocity cascade is never used for a controller's command
    assert swarm.modes == [CommandMode.THRUST_RATES] * swarm.n


def test_the_rigidity_velocity_is_converted_by_the_one_cascade_at_the_control_step() -> None:
    cores, _, steps = one_lockstep_tick("rigidity")
    for core, step in zip(cores, steps):
        assert step.velocity_yaw_rate is not None
        expected = velocity_to_thrust_rates(step.velocity_yaw_rate, core.state, PARAMS)
        assert step.thrust_rates.thrust_n == pytest.approx(expected.thrust_n)
        np.testing.assert_allclose(step.thrust_rates.rates_body_rad_s,
                                   expected.rates_body_rad_s)


def test_the_gate_reads_its_bounds_from_the_vehicle_params_only() -> None:
    params = VehicleParams(thrust_min_n=3.0, rates_xy_max_rad_s=1.0, rate_z_max_rad_s=0.5)
    gate = CommandGate(params)
    safe = gate(ThrustRates(100.0, np.array([5.0, -5.0, 5.0])))
    assert safe.thrust_n == pytest.approx(params.thrust_max_n)
    np.testing.assert_allclose(safe.rates_body_rad_s, [1.0, -1.0, 0.5])
    assert gate(ThrustRates(0.0, np.zeros(3))).thrust_n == 3.0
    assert gate.clamped == 2 and gate.replaced_nonfinite == 0
    hover = gate(ThrustRates(float("nan"), np.zeros(3)))
    assert hover.thrust_n == params.weight_n and gate.replaced_nonfinite == 1
    assert CommandBounds.of(params) == gate.bounds


def test_the_nmpc_is_bounded_by_the_same_bounds_as_the_gate() -> None:
    from agent.nmpc import NmpcConfig

    lower, upper = NmpcConfig().input_bounds(PARAMS)
    bounds = CommandBounds.of(PARAMS)
    np.testing.assert_allclose(lower, [bounds.thrust_min_n, *(-np.array(bounds.rates_max_rad_s))])
    np.testing.assert_allclose(upper, [bounds.thrust_max_n, *bounds.rates_max_rad_s])


def test_the_lockstep_vehicle_never_gets_a_non_finite_or_out_of_bounds_command() -> None:
    """campaign.flight.apply_command passes the same gate as the agent process."""
    swarm = SimulatedSwarm(PARAMS, 2, noise=False)
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [2.0, 0.0, 5.0]]), np.zeros(2))
    gate = CommandGate(PARAMS)
    bad = [ControlStep(ThrustRates(float("nan"), np.zeros(3)), None, StepMode.FLYING),
           ControlStep(ThrustRates(1e6, np.array([1e3, -1e3, np.inf])), None, StepMode.FLYING)]
    for index, step in enumerate(bad):
        apply_command(swarm, index, step, gate)
    swarm.advance(0.5)
    assert gate.replaced_nonfinite == 2 and gate.clamped == 0
    assert np.all(np.isfinite(swarm.positions_world))
    assert np.all(np.abs(swarm.rates_body) <= np.asarray(gate.bounds.rates_max_rad_s) + 1e-6)
    np.testing.assert_allclose(swarm.positions_world[:, 2], 5.0, atol=0.05)  # hover
