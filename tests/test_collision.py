"""Vehicle-vehicle contact (simulator/world.py) and the NMPC's soft separation constraint."""

from __future__ import annotations

import numpy as np

from formation.types import VelocityYawRate
from formation.vehicle import VehicleParams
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
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 5.0, 5.0]]),
                      np.zeros(3))
    assert swarm.contacts() == []


def test_sim_stats_carry_collisions_through_json() -> None:
    stats = SimStats(crashed=(2,), collisions=((1.25, 1, 3),))
    assert SimStats.from_json(stats.to_json()).collisions == ((1.25, 1, 3),)
