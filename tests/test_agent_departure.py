"""A neighbour that left (liveliness) is back as soon as it sends data made after the leave,
even when the liveliness announcement of its return was lost on a lossy link."""

from __future__ import annotations

import numpy as np

from agent.core import AgentCore, AgentCoreConfig
from formation.vehicle import VehicleParams


def test_data_made_after_the_leave_brings_an_agent_back_older_data_does_not() -> None:
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(controller="rigidity"))
    core.forget_agent(2, now_s=100.0)
    core.on_neighbour_yaw(2, 0.1, stamp_s=99.95)             # in flight when it left
    core.on_neighbour_bearings(2, [0], np.array([[1.0, 0.0, 0.0]]), [99.9])
    assert 2 in core.departed
    core.on_neighbour_bearings(2, [0], np.array([[1.0, 0.0, 0.0]]), [100.2])
    assert 2 not in core.departed
    core.forget_agent(1, now_s=200.0)
    core.on_neighbour_yaw(1, 0.0, stamp_s=200.5)
    assert core.departed == set()
