"""The contact trace's sightings (campaign.studies.collision_ablation.contact_sightings): which
camera saw which side of a contact in the last TRACE_BEFORE_S, and how long before the contact
each last did, on a scripted three-vehicle flight whose views are known by construction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from campaign.studies.collision_ablation import TRACE_BEFORE_S, contact_sightings
from formation.spec import FormationSpec

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])  # w, x, y, z: every camera looks along world +x


def scripted_flight(times: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Vehicle 1 sits 2 m ahead of 0 (inside 0's cone) until t = 1 s, then 2 m behind it
    (outside); vehicle 2 sits 3 m behind both (it sees them, they never see it) from 1.5 s,
    and far away before."""
    trace = []
    for t in times:
        p1 = [2.0, 0.0, 1.0] if t < 1.0 else [-2.0, 0.0, 1.0]
        p2 = [-5.0, 0.0, 1.0] if t >= 1.5 else [-50.0, 0.0, 1.0]
        trace.append((float(t), np.array([[0.0, 0.0, 1.0], p1, p2]), np.zeros((3, 3))))
    return trace


def test_sightings_count_the_window_and_date_the_last_view_of_each_camera() -> None:
    spec = FormationSpec((0, 1, 2), np.zeros((3, 3)), np.zeros(3), np.array([[0, 1]]), "s")
    times = np.round(np.arange(0.0, 2.0 + 1e-9, 1 / 30), 6)
    trace = scripted_flight(times)
    quaternions = [np.tile(LEVEL, (3, 1)) for _ in times]
    sightings = contact_sightings(spec, (2.0, 0, 1), times, trace, quaternions, 120.0)
    assert json.loads(json.dumps(sightings)) == sightings  # plain numbers: the study's JSON
    window = int(np.sum(times >= 2.0 - TRACE_BEFORE_S))
    assert sightings["steps"] == window
    assert sightings["a_sees_b"] == 0 and sightings["b_sees_a"] == window  # 1 behind 0 sees it
    assert sightings["third_sees_both"] == window  # 2, behind both, has both in its cone
    last_ahead = float(times[times < 1.0][-1])
    assert sightings["a_saw_b_s_before"] == pytest.approx(2.0 - last_ahead)
    assert sightings["b_saw_a_s_before"] == pytest.approx(0.0)
    assert sightings["third_saw_both_s_before"] == pytest.approx(0.0)
    early = contact_sightings(spec, (0.5, 0, 1), times, trace, quaternions, 120.0)
    assert early["b_saw_a_s_before"] is None and early["third_saw_both_s_before"] is None
    assert early["a_saw_b_s_before"] == pytest.approx(0.0)
