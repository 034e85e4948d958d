"""Vehicle simulation: dynamics (1)-(5), mixer, motors, rate loop, cascade, SimulatedSwarm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation.quaternion import (
    euler_from_quaternion,
    quat_derivative_body_rates,
    quat_normalize,
    quat_to_rotation,
    rot_z,
)
from formation.types import ThrustRates, VelocityYawRate
from formation.vehicle import GRAVITY_M_S2, VehicleParams
from simulator.mixer import (
    InverseMixer,
    mixer_matrix,
    rotor_speeds_to_wrench,
)
from simulator.physics import QuadrotorPhysics
from simulator.world import SimulatedSwarm

PARAMS = VehicleParams()


def hovering(n: int = 1, *, z_m: float = 2.0, **kwargs) -> SimulatedSwarm:
    swarm = SimulatedSwarm(PARAMS, n, **kwargs)
    swarm.reset_hover(np.c_[np.arange(n, dtype=float), np.zeros(n), np.full(n, z_m)],
                      np.linspace(-1.0, 1.0, n))
    return swarm


def test_derivative_matches_equations_1_to_5_written_out():
    rng = np.random.default_rng(3)
    n = 6
    state = rng.normal(size=(n, 17))
    state[:, 6:10] = quat_normalize(state[:, 6:10])
    state[:, 13:] = rng.uniform(400.0, 1150.0, (n, 4))
    omega_cmd = rng.uniform(400.0, 1150.0, (n, 4))
    physics = QuadrotorPhysics(PARAMS, n)
    physics.state[:] = state
    physics.set_rotor_commands(omega_cmd)

    wrench = rotor_speeds_to_wrench(PARAMS, state[:, 13:])
    inertia = np.array(PARAMS.inertia_kg_m2)
    w = state[:, 10:13]
    expected = np.concatenate([
        state[:, 3:6],
        wrench[:, :1] / PARAMS.mass_kg * quat_to_rotation(state[:, 6:10])[:, :, 2]
        - [0.0, 0.0, GRAVITY_M_S2],
        quat_derivative_body_rates(state[:, 6:10], w),
        (wrench[:, 1:] - np.cross(w, inertia * w)) / inertia,
        PARAMS.motor_gain_1_s * (omega_cmd - state[:, 13:]),
    ], axis=1)
    np.testing.assert_allclose(physics.derivative(), expected, rtol=1e-12, atol=1e-9)


def test_mixer_has_x_geometry_and_inverse_round_trips():
    gamma = mixer_matrix(PARAMS)
    d = PARAMS.arm_length_m / math.sqrt(2.0)
    # rotor 3 (front-left) alone: positive roll torque, negative pitch torque, CW -> +yaw
    np.testing.assert_allclose(gamma[:, 2] / PARAMS.thrust_coeff,
                               [1.0, d, -d, PARAMS.drag_coeff / PARAMS.thrust_coeff])
    speeds = np.random.default_rng(0).uniform(450.0, 1100.0, (200, 4))
    wrench = rotor_speeds_to_wrench(PARAMS, speeds)
    for prioritize in (True, False):
        back = InverseMixer(PARAMS, prioritize=prioritize)(wrench)
        np.testing.assert_allclose(back, speeds, rtol=1e-9)


def test_inverse_mixer_clips_and_keeps_roll_pitch_before_yaw():
    mix = InverseMixer(PARAMS)
    lo, hi = PARAMS.rotor_speed_min_rad_s, PARAMS.rotor_speed_max_rad_s
    wild = np.random.default_rng(1).normal(0.0, 1.0, (500, 4)) * [20.0, 2.0, 2.0, 0.5]
    speeds = mix(wild)
    assert speeds.min() >= lo and speeds.max() <= hi
    # hover thrust + roll torque that fits + a yaw torque that does not: roll is kept.
    roll = 0.3
    achieved = rotor_speeds_to_wrench(PARAMS, mix(np.array([PARAMS.weight_n, roll, 0.0, 1.0])))
    assert achieved[1] == pytest.approx(roll, rel=1e-9)
    assert 0.0 < achieved[3] < 1.0


def test_motor_reaches_63_percent_after_one_time_constant():
    physics = QuadrotorPhysics(PARAMS, 1)
    physics.state[0, 6] = 1.0
    physics.state[0, 13:] = 600.0
    physics.set_rotor_commands(np.full((1, 4), 1000.0))
    tau_s = 1.0 / PARAMS.motor_gain_1_s
    for _ in range(round(tau_s / 1e-3)):
        physics.step(1e-3)
    np.testing.assert_allclose(physics.state[0, 13:], 600.0 + 400.0 * (1 - math.exp(-1)),
                               rtol=1e-6)


def test_hover_at_hover_thrust_stays_within_1mm_for_10s():
    swarm = hovering(3, noise=False)
    start = swarm.positions_world
    for i in range(3):
        swarm.command_thrust_rates(i, ThrustRates(PARAMS.weight_n, np.zeros(3)))
    swarm.advance(10.0)
    assert swarm.time_s == pytest.approx(10.0)
    assert np.abs(swarm.positions_world - start).max() < 1e-3


def test_quaternion_norm_stays_one_over_60s_of_random_rate_commands():
    swarm = hovering(3, z_m=1e5, physics_dt_s=5e-3, seed=4)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(300):
        for i in range(3):
            rates = rng.uniform(-3.0, 3.0, 3) * [1.0, 1.0, 0.5]
            swarm.command_thrust_rates(i, ThrustRates(PARAMS.weight_n, rates))
        swarm.advance(0.2)
        worst = max(worst, np.abs(np.linalg.norm(swarm.quaternions, axis=1) - 1.0).max())
    assert swarm.time_s == pytest.approx(60.0)
    assert worst < 1e-9
    assert not swarm.crashed().any()


@pytest.mark.parametrize("axis", [0, 1])
def test_body_rate_step_reaches_90_percent_within_100ms(axis):
    swarm = hovering(noise=False)
    step = np.zeros(3)
    step[axis] = 2.0
    swarm.command_thrust_rates(0, ThrustRates(PARAMS.weight_n, step))
    t_90 = None
    for _ in range(150):
        swarm.advance(1e-3)
        if t_90 is None and swarm.rates_body[0, axis] >= 0.9 * step[axis]:
            t_90 = swarm.time_s
    assert t_90 is not None and t_90 <= 0.100
    assert swarm.rates_body[0, axis] == pytest.approx(step[axis], rel=0.05)


def test_body_rate_loop_is_stable_with_noise_on():
    swarm = hovering(2, z_m=1e3, seed=2)
    for i in range(2):
        swarm.command_thrust_rates(i, ThrustRates(PARAMS.weight_n, np.array([0.5, -0.5, 0.3])))
    samples = []
    for _ in range(100):
        swarm.advance(0.01)
        samples.append(swarm.rates_body)
    tail = np.array(samples[50:])
    np.testing.assert_allclose(tail.mean(axis=0), [[0.5, -0.5, 0.3]] * 2, atol=0.05)
    assert tail.std(axis=0).max() < 0.1


def run_noisy(seed: int) -> np.ndarray:
    swarm = hovering(3, seed=seed)
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(np.array([0.5, 0.0, 0.0]), 0.2))
    swarm.command_thrust_rates(1, ThrustRates(10.0, np.array([0.1, 0.0, 0.0])))
    swarm.advance(1.0)
    sensed = swarm.sensed_state(2)
    return np.concatenate([swarm.positions_world.ravel(), swarm.quaternions.ravel(),
                           sensed.velocity_world_m_s])


def test_same_seed_is_bit_identical_and_other_seeds_differ():
    a, b, c = run_noisy(7), run_noisy(7), run_noisy(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("physics_dt_s", [1e-3, 5e-3])
def test_velocity_loop_converges_to_commanded_velocity_and_yaw_rate(physics_dt_s):
    swarm = hovering(noise=False, physics_dt_s=physics_dt_s)
    v_yaw = np.array([1.0, -0.5, 0.3])
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(v_yaw, 0.5))
    swarm.advance(4.0)
    yaw_before = swarm.yaws_rad[0]
    measured_yaw_frame = rot_z(yaw_before).T @ swarm.velocities_world[0]
    np.testing.assert_allclose(measured_yaw_frame, v_yaw, atol=0.05)
    swarm.advance(0.2)
    yaw_rate = (swarm.yaws_rad[0] - yaw_before) / 0.2
    assert yaw_rate == pytest.approx(0.5, abs=0.02)


def test_velocity_loop_respects_tilt_limit_and_noisy_hover_at_5ms_is_stable():
    swarm = hovering(noise=False)
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(np.array([20.0, 0.0, 0.0]), 0.0))
    worst = 0.0
    for _ in range(100):
        swarm.advance(0.01)
        roll, pitch, _ = euler_from_quaternion(swarm.quaternions[0])
        worst = max(worst, math.acos(math.cos(roll) * math.cos(pitch)))
    assert worst < PARAMS.tilt_max_rad + math.radians(3.0)

    noisy = hovering(5, physics_dt_s=5e-3, seed=3)
    start = noisy.positions_world
    noisy.advance(5.0)
    assert np.abs(noisy.positions_world - start).max() < 0.3
    assert not noisy.crashed().any()


def test_failsafe_hold_levels_descends_slowly_and_lands():
    swarm = hovering(2, z_m=1.5, noise=False)
    swarm.command_thrust_rates(0, ThrustRates(PARAMS.weight_n, np.array([1.0, 0.5, 0.0])))
    swarm.advance(0.3)  # vehicle 0 tilted and moving
    for i in range(2):
        swarm.command_failsafe_hold(i)
    swarm.advance(2.0)
    v = swarm.velocities_world
    assert np.all((-0.5 <= v[:, 2]) & (v[:, 2] <= -0.3))
    assert np.abs(v[:, :2]).max() < 0.1
    swarm.advance(5.0)
    assert np.all(swarm.landed()) and np.all(swarm.positions_world[:, 2] == 0.0)
    assert not swarm.crashed().any()
    roll, pitch, _ = euler_from_quaternion(swarm.quaternions)
    assert np.abs(roll).max() < 0.05 and np.abs(pitch).max() < 0.05
    np.testing.assert_allclose(swarm.rotor_speeds_rad_s, PARAMS.rotor_speed_min_rad_s)


def test_falling_or_non_finite_vehicles_are_crashed_and_others_fly_on():
    swarm = hovering(3, z_m=3.0, noise=False)
    swarm.command_thrust_rates(0, ThrustRates(0.0, np.zeros(3)))
    swarm.command_thrust_rates(1, ThrustRates(float("nan"), np.zeros(3)))
    swarm.advance(2.0)
    assert swarm.crashed().tolist() == [True, True, False]
    assert np.isfinite(swarm.positions_world).all()
    assert swarm.positions_world[0, 2] == 0.0
    assert swarm.positions_world[2, 2] == pytest.approx(3.0, abs=1e-3)


def test_sensed_state_is_true_state_without_noise_and_noisy_with():
    quiet = hovering(noise=False)
    quiet.command_thrust_rates(0, ThrustRates(PARAMS.weight_n, np.zeros(3)))
    quiet.advance(0.1)
    s = quiet.sensed_state(0)
    np.testing.assert_array_equal(s.quaternion, quiet.quaternions[0])
    np.testing.assert_array_equal(s.velocity_world_m_s, quiet.velocities_world[0])
    np.testing.assert_allclose(s.accel_body_m_s2, [0.0, 0.0, GRAVITY_M_S2], atol=1e-9)
    assert s.stamp_s == pytest.approx(0.1)

    noisy = hovering(seed=1)
    reads = np.array([noisy.sensed_state(0).rates_body_rad_s for _ in range(2000)])
    assert reads.std(axis=0) == pytest.approx([PARAMS.noise_gyro_rad_s] * 3, rel=0.1)
    # reading the sensors does not change the simulated trajectory
    twin = hovering(seed=1)
    noisy.advance(0.5)
    twin.advance(0.5)
    assert np.array_equal(noisy.positions_world, twin.positions_world)


def test_sensed_states_batch_is_the_same_as_one_vehicle_at_a_time():
    """The simulator senses every vehicle in one batch; the lock-step campaigns' recorded
    results need the same numbers (and the same draw stream) as reading them one by one."""
    for shape in ("gaussian", "uniform"):
        one, batch = (SimulatedSwarm(VehicleParams(), 5, physics_dt_s=5e-3, seed=4,
                                     noise_shape=shape) for _ in range(2))
        starts = np.random.default_rng(2).normal(size=(5, 3)) + [0.0, 0.0, 2.0]
        starts[0, 2] = 0.0  # one resting on the ground: gravity's reaction
        for swarm in (one, batch):
            swarm.reset_hover(starts, np.linspace(-1.0, 1.0, 5))
        for _ in range(5):
            one.advance(0.02)
            batch.advance(0.02)
            singles = [one.sensed_state(i) for i in range(5)]
            for a, b in zip(singles, batch.sensed_states(), strict=True):
                for name in ("quaternion", "rates_body_rad_s", "velocity_world_m_s",
                             "accel_body_m_s2"):
                    assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert not np.array_equal(singles[1].rates_body_rad_s, one.rates_body[1])  # noisy
