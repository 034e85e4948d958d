"""The authors' velocity-mode loop (simulator/authors_loop.py, `--inner-loop authors`).

Its laws against independent, hand-computed cases; its saturations; a hover stays a hover;
in the simulator the two helper versions differ as they say. Lock-step and short."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation.quaternion import (
    quat_from_euler,
    quat_multiply,
    quat_to_rotation,
    rot_z,
    yaw_from_quaternion,
)
from formation.types import VelocityYawRate
from formation.vehicle import VehicleParams
from simulator.authors_loop import (
    MOMENT_LIMIT_NM,
    AuthorsVelocityLoop,
    attitude_command,
    attitude_moments,
    flat_rotation,
    saturate_thrust,
)
from simulator.world import SimulatedSwarm

PARAMS = VehicleParams()


def test_attitude_moment_of_a_roll_error_by_hand() -> None:
    """Level, heading 0, desired roll a: q_err = (cos a/2, sin a/2, 0, 0), so the moment is
    k_a sin(a/2) about x less k_o times the body rate (k_a = 2, k_o = 0.1)."""
    a = 0.4
    q_des = np.array([[math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]])
    identity = np.array([[1.0, 0.0, 0.0, 0.0]])
    rates = np.array([[0.3, -0.2, 0.1]])
    moment = attitude_moments(q_des, identity, rates)[0]
    assert moment == pytest.approx([2.0 * math.sin(a / 2) - 0.03, 0.02, -0.01])
    # the shortest way round: -q_des is the same attitude and gives the same moment
    assert attitude_moments(-q_des, identity, rates)[0] == pytest.approx(moment)


def test_attitude_error_is_written_in_the_world_frame() -> None:
    """Heading 90 deg, desired = a roll about the body x axis: q_d (x) q* turns about the
    world's R e_x = e_y, and that vector is the body moment (theirs; a body-frame error would
    give the moment about body x)."""
    a = 0.4
    q = quat_from_euler(0.0, 0.0, math.pi / 2)[None]
    q_des = quat_multiply(q, np.array([[math.cos(a / 2), math.sin(a / 2), 0.0, 0.0]]))
    moment = attitude_moments(q_des, q, np.zeros((1, 3)))[0]
    assert moment == pytest.approx([0.0, 2.0 * math.sin(a / 2), 0.0], abs=1e-12)


def test_desired_attitude_points_the_thrust_axis_with_the_784aa3c_helpers() -> None:
    rng = np.random.default_rng(0)
    z_des = rng.normal(size=(50, 3)) * [1.0, 1.0, 0.3] + [0.0, 0.0, 1.5]
    heading = rng.uniform(-math.pi, math.pi, 50)
    q_des = attitude_command(z_des, heading, "784aa3c")
    body_z = quat_to_rotation(q_des)[:, :, 2]
    assert body_z == pytest.approx(z_des / np.linalg.norm(z_des, axis=1, keepdims=True))
    assert np.allclose(np.cos(yaw_from_quaternion(q_des) - heading), 1.0)  # ZYX yaw kept


def test_with_the_4f4d891_helpers_the_thrust_axis_turns_by_twice_the_heading() -> None:
    """z_d = Rz(-psi) (0, s, c): then k has no x part, theta = 0, and q_d's body z is
    Rz(psi) k = Rz(2 psi) z_d exactly (the active Rzmat where a passive one was meant)."""
    psi = 0.5
    k = np.array([0.0, 0.3, 0.95]) / math.hypot(0.3, 0.95)
    z_des = rot_z(-psi) @ k
    q_des = attitude_command(z_des[None], np.array([psi]), "4f4d891")
    assert quat_to_rotation(q_des)[0, :, 2] == pytest.approx(rot_z(2 * psi) @ z_des)
    # heading 0 and a pure pitch or a pure roll: both helper versions agree
    for z0 in ([[0.3, 0.0, 0.9]], [[0.0, -0.3, 0.9]]):
        assert attitude_command(np.array(z0), np.zeros(1), "4f4d891") == pytest.approx(
            attitude_command(np.array(z0), np.zeros(1), "784aa3c"))
    # heading 0, pitch and roll together: 4f4d891 takes the roll from cos(2 theta) l_z
    both = np.array([[0.6, -0.3, 0.7]])
    assert quat_to_rotation(attitude_command(both, np.zeros(1), "4f4d891"))[0, :, 2] \
        != pytest.approx(both[0] / np.linalg.norm(both), abs=1e-3)


def test_saturate_thrust_as_written() -> None:
    m, g, f_max = PARAMS.mass_kg, 9.81, PARAMS.thrust_max_n
    below = np.array([[3.0, -2.0, 1.0]])
    assert saturate_thrust(below, f_max, m) == pytest.approx(m * (below + [0, 0, g]))
    for a in (np.array([[20.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 30.0]]),
              np.array([[8.0, 6.0, -15.0]])):
        force = saturate_thrust(a, f_max, m)
        scaled = force / m - [0.0, 0.0, g]  # the direction of a_des is kept
        assert np.cross(scaled, a) == pytest.approx(np.zeros((1, 3)), abs=1e-9)
        assert float(np.sum(scaled * a)) > 0.0
    # Their b uses sin(theta) where the law of cosines has cos(theta): horizontal a_des
    # gets a_max = f_max / m - g, straight up sqrt(f_max^2 - (m g)^2) / m.
    horizontal = saturate_thrust(np.array([[20.0, 0.0, 0.0]]), f_max, m)[0]
    assert horizontal[0] == pytest.approx(f_max - m * g)
    up = saturate_thrust(np.array([[0.0, 0.0, 30.0]]), f_max, m)[0]
    assert up[2] == pytest.approx(math.sqrt(f_max**2 - (m * g) ** 2) + m * g)


def test_the_loop_saturates_thrust_and_moments() -> None:
    rng = np.random.default_rng(1)
    n = 200
    loop = AuthorsVelocityLoop(PARAMS)
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    thrust, moments = loop(rng.normal(scale=20.0, size=(n, 3)), rng.normal(scale=5.0, size=n),
                           rng.normal(scale=10.0, size=(n, 3)), quats,
                           rng.normal(scale=20.0, size=(n, 3)))
    assert np.all((thrust >= PARAMS.thrust_min_n) & (thrust <= PARAMS.thrust_max_n))
    assert thrust.min() == PARAMS.thrust_min_n and thrust.max() == PARAMS.thrust_max_n
    assert np.abs(moments).max() == MOMENT_LIMIT_NM
    # the yaw moment: 0.1 (m_z + k_a (r_sp - w_z)), level and at rest
    level = quat_from_euler(0.0, 0.0, 0.3)[None]
    _, m_yaw = loop(np.zeros((1, 3)), np.array([0.2]), np.zeros((1, 3)), level,
                    np.array([[0.0, 0.0, 0.05]]))
    assert m_yaw[0] == pytest.approx([0.0, 0.0, 0.1 * (-0.1 * 0.05 + 2.0 * 0.15)], abs=1e-12)
    with pytest.raises(ValueError, match="helpers"):
        AuthorsVelocityLoop(PARAMS, "latest")


def _fly(loop: str, yaw_rad: float, command: np.ndarray, seconds: float) -> SimulatedSwarm:
    swarm = SimulatedSwarm(PARAMS, 1, physics_dt_s=5e-3, noise=False, velocity_loop=loop)
    swarm.reset_hover(np.array([[0.0, 0.0, 10.0]]), np.array([yaw_rad]))
    swarm.command_velocity_yaw_rate(0, VelocityYawRate(command, 0.0))
    swarm.advance(seconds)
    return swarm


@pytest.mark.parametrize("loop", ["authors", "authors-784aa3c"])
def test_a_hover_stays_a_hover(loop: str) -> None:
    swarm = _fly(loop, 0.7, np.zeros(3), 3.0)
    assert np.linalg.norm(swarm.positions_world[0] - [0.0, 0.0, 10.0]) < 1e-6
    assert np.linalg.norm(swarm.rates_body[0]) < 1e-9
    assert float(swarm.yaws_rad[0]) == pytest.approx(0.7)


def test_in_the_simulator_the_4f4d891_helpers_turn_the_acceleration() -> None:
    """1 m/s forward at heading 30 deg, noise off. The first push (0.1 s) leaves the
    heading by the world-frame moment's turn, 30 deg, with the 784aa3c helpers (to 60 deg),
    by that and the thrust axis's 2 x 30 deg with 4f4d891's (to 120 deg); both settle on the
    commanded speed; at heading 0 they fly the same."""
    psi = math.radians(30.0)
    forward = np.array([1.0, 0.0, 0.0])
    early = {loop: _fly(loop, psi, forward, 0.1).velocities_world[0]
             for loop in ("authors", "authors-784aa3c")}
    angles = {loop: math.degrees(math.atan2(v[1], v[0])) for loop, v in early.items()}
    assert angles["authors-784aa3c"] == pytest.approx(60.0, abs=10.0)
    assert angles["authors"] == pytest.approx(120.0, abs=10.0)
    settled = _fly("authors-784aa3c", psi, forward, 4.0)
    assert settled.velocities_world[0, :2] == pytest.approx(
        [math.cos(psi), math.sin(psi)], abs=0.05)
    spiralled = _fly("authors", psi, forward, 4.0)  # the same speed, on its drifted heading
    assert float(np.linalg.norm(spiralled.velocities_world[0])) == pytest.approx(1.0, abs=0.05)
    level = [_fly(loop, 0.0, forward, 0.5).positions_world[0]
             for loop in ("authors", "authors-784aa3c")]
    assert level[0] == pytest.approx(level[1], abs=1e-9)


def test_thrust_rate_commands_go_through_their_rate_mode() -> None:
    """Under the authors' loop a thrust-and-rates vehicle (the NMPC's) flies their mode 5:
    the rotors get the mixer of (thrust, 0.5 (omega_d - omega)) clipped, by hand here."""
    from formation.types import ThrustRates
    from simulator.mixer import InverseMixer

    command = ThrustRates(10.5, np.array([0.05, -0.02, 0.3]))
    swarm = SimulatedSwarm(PARAMS, 2, physics_dt_s=5e-3, seed=4, noise=False,
                           velocity_loop="authors")
    swarm.reset_hover(np.array([[0.0, 0.0, 10.0], [2.0, 0.0, 10.0]]), np.zeros(2))
    for i in range(2):
        swarm.command_thrust_rates(i, command)
    swarm.advance(5e-3)  # one inner-loop tick at rest: omega = 0
    moments = np.clip(0.5 * command.rates_body_rad_s, -MOMENT_LIMIT_NM, MOMENT_LIMIT_NM)
    expected = InverseMixer(PARAMS)(np.array([[10.5, *moments]]))[0]
    assert moments[2] == MOMENT_LIMIT_NM  # the yaw moment saturates
    assert np.allclose(swarm._physics.rotor_commands_rad_s[0], expected, rtol=1e-12)
    runs = []
    for loop in ("project", "authors"):
        other = SimulatedSwarm(PARAMS, 2, physics_dt_s=5e-3, seed=4, velocity_loop=loop)
        other.reset_hover(np.array([[0.0, 0.0, 10.0], [2.0, 0.0, 10.0]]), np.zeros(2))
        for i in range(2):
            other.command_thrust_rates(i, command)
        other.advance(0.5)
        runs.append(other.rates_body)
    assert not np.allclose(runs[0], runs[1], atol=1e-3)  # not the shipped rate loop
    with pytest.raises(ValueError):
        SimulatedSwarm(PARAMS, 1, velocity_loop="authors-approx")


def test_flat_frame_uses_the_flatter_body_axis() -> None:
    """build_flat_rotation: heading 0.4 with the nose 80 deg up (body x nearly vertical):
    the frame comes from body y, and is still the heading's."""
    for pitch in (0.3, math.radians(80.0)):
        flat, heading = flat_rotation(quat_to_rotation(quat_from_euler(0.0, pitch, 0.4))[None])
        assert heading[0] == pytest.approx(0.4)
        assert flat[0] == pytest.approx(rot_z(0.4))
