"""The NMPC's distance estimate d_hat (DHatMode.DESIRED): the edge's desired distance at the
formation's measured scale is every edge's true distance once the bearings are right."""

from __future__ import annotations

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.messages_io import scale_from_message
from agent.reference import reference_from_spec
from formation.spec import load_formation, resolve_formation
from formation.trivial import TrivialMotion, formation_scale
from formation.vehicle import VehicleParams
from protocol import messages as m
from protocol.codec import decode, encode


@pytest.mark.parametrize("factor", [0.45, 1.0, 2.5])
def test_at_the_measured_scale_d_hat_is_each_edges_true_distance(factor: float) -> None:
    spec = load_formation(resolve_formation("fig4-4"))
    reference = reference_from_spec(spec)
    flown = spec.positions.mean(axis=0) + factor * (spec.positions - spec.positions.mean(axis=0))
    for index, agent_id in enumerate(spec.ids):
        core = AgentCore(agent_id, VehicleParams(), AgentCoreConfig(controller="rigidity"))
        core.set_reference(reference)
        core.set_motion(TrivialMotion(), float(formation_scale(flown)))
        for j in spec.out_neighbours(index):
            true = float(np.linalg.norm(flown[j] - flown[index]))
            assert core._d_hat(reference, spec.ids[j]) == pytest.approx(true, rel=1e-12)
        core.set_motion(TrivialMotion())  # no measurement: the desired distance
        for j in spec.out_neighbours(index):
            assert core._d_hat(reference, spec.ids[j]) == pytest.approx(
                float(np.linalg.norm(spec.positions[j] - spec.positions[index])), rel=1e-12)


def test_a_motion_message_without_a_scale_means_unknown() -> None:
    sent = m.MotionRef(np.zeros(3), 0.0, 0.0, 2.2, sender="gs", seq=0, stamp_s=1.0)
    assert scale_from_message(decode(encode(sent), m.MotionRef)) == pytest.approx(2.2)
    older = m.MotionRef(np.zeros(3), 0.0, 0.0, sender="gs", seq=0, stamp_s=1.0)
    assert scale_from_message(decode(encode(older), m.MotionRef)) is None


def test_a_still_formation_gives_every_agent_the_zero_velocity_the_algebra_gives() -> None:
    """TrivialMotion.is_still: the agent skips (12) and returns the same zeros."""
    from formation.trivial import agent_velocity_world

    assert TrivialMotion().is_still
    for moving in (TrivialMotion((0.0, 1e-9, 0.0)), TrivialMotion(yaw_rate_rad_s=0.1),
                   TrivialMotion(scale_rate_m_s=-0.2)):
        assert not moving.is_still
    offset = np.array([1.3, -0.4, 0.2])
    assert np.array_equal(agent_velocity_world(TrivialMotion(), offset, 2.0), np.zeros(3))
    spec = load_formation(resolve_formation("fig4-4"))
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(controller="rigidity"))
    core.set_reference(reference_from_spec(spec))
    assert np.array_equal(core.trivial_velocity_yaw(offset), np.zeros(3))
    core.set_motion(TrivialMotion(yaw_rate_rad_s=0.5))
    assert not np.array_equal(core.trivial_velocity_yaw(offset), np.zeros(3))
