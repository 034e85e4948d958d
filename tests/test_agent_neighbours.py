"""Neighbour-only traffic over real Zenoh sessions: an agent subscribes to the
agent/<j>/bearings keys of the agents it measures or is measured by, nothing else, and
re-declares them when the formation changes."""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.process import AgentLoopConfig, AgentProcess
from formation.vehicle import VehicleParams
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from tests.test_reliability_input import FakeVehicle
from transport.bus import Bus
from transport.session import open_bus
from transport.zenoh_config import config_from_settings, open_session, peer_settings

pytestmark = pytest.mark.serial

PARAMS = VehicleParams()
POSITIONS = np.array([[0.0, 0.0, 2.0], [2.0, 0.0, 2.0], [0.0, 2.0, 2.0], [2.0, 2.0, 2.0]])


def formation(version: int, edges: list[tuple[int, int]]) -> m.FormationRef:
    bearings = [(POSITIONS[j] - POSITIONS[i]) / np.linalg.norm(POSITIONS[j] - POSITIONS[i])
                for i, j in edges]
    return m.FormationRef(version=version, name=f"square-{version}", ids=(0, 1, 2, 3),
                          edges=tuple(edges), desired_bearings=np.array(bearings),
                          desired_positions=POSITIONS, scale=1.0, sender="gs", seq=version,
                          stamp_s=time.time())


def publish_until(process: AgentProcess, neighbours: dict[int, Bus], wanted: set[int],
                  timeout_s: float = 15.0) -> set[int]:
    """Every neighbour bus publishes its AgentBearings at 50 Hz, and the agent steps (its
    step handles the polled neighbour subscriptions), until it holds a yaw from each of
    `wanted`; returns the agents whose yaw it holds."""
    publishers = {j: bus.publisher(keys.agent_bearings(bus.swarm, j), m.AgentBearings)
                  for j, bus in neighbours.items()}
    deadline = time.monotonic() + timeout_s
    seen: set[int] = set()
    while time.monotonic() < deadline and not wanted <= seen:
        for j, publisher in publishers.items():
            publisher.put(agent_id=j, yaw_rad=0.1 * j, yaw_rate_rad_s=0.0, targets=(),
                          bearings=np.zeros((0, 3)), measured_stamp_s=np.zeros(0))
        time.sleep(0.02)
        process.tick(time.time())
        seen = {int(k.split("/")[1]) for k in process.core.data_ages(time.time())
                if k.startswith("yaw/")}
    for publisher in publishers.values():
        publisher.undeclare()
    return seen


def test_an_agent_receives_only_its_neighbours_and_follows_a_formation_change() -> None:
    swarm, port = f"n-{uuid.uuid4().hex[:8]}", free_port()
    agent_bus = Bus(open_session(config_from_settings(
        peer_settings([f"tcp/127.0.0.1:{port}"], []))), swarm, "agent/0")
    others = open_bus(swarm, "others", connect=[f"tcp/127.0.0.1:{port}"])
    neighbours = {j: Bus(others.session, swarm, f"agent/{j}") for j in (1, 2, 3)}
    try:
        core = AgentCore(0, PARAMS, AgentCoreConfig(controller="rigidity"))
        process = AgentProcess(core, agent_bus, FakeVehicle(), AgentLoopConfig())
        # agent 0 measures 1 and is measured by 2; agent 3 is nobody 0 deals with
        process._on_formation(formation(1, [(0, 1), (2, 0), (1, 2), (3, 1), (2, 3)]), "f")
        process.tick(time.time())
        assert process.subscribed_neighbours == {1, 2}
        assert publish_until(process, neighbours, {1, 2}) == {1, 2}
        received = agent_bus.received
        # the formation changes: 0 now deals with 3 only
        process._on_formation(formation(2, [(0, 3), (1, 2), (2, 1), (3, 1)]), "f")
        process.tick(time.time())
        assert process.subscribed_neighbours == {3}
        for j in (1, 2):
            process.core.forget_agent(j, time.time())
        assert 3 in publish_until(process, neighbours, {3})
        held = {int(k.split("/")[1]) for k in process.core.data_ages(time.time())
                if k.startswith("yaw/")}
        assert held == {3}  # nothing from 1 or 2 arrived after their subscriptions went
        assert agent_bus.received > received and agent_bus.rejects.total == 0
    finally:
        others.close()
        agent_bus.close()
