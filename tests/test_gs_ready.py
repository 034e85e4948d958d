"""The ground station's automatic 'start' waits for every agent to be ready, not only alive."""

from __future__ import annotations

from dataclasses import replace

from groundstation.process import SwarmView
from protocol import messages as m

HOVERING = m.AgentStatus(0, "hover", "mpc", 1.0, 2, "ok", 0, 0, 0, {"state": 0.01}, 0.1, -1.0,
                         True, sender="agent/0", seq=0, stamp_s=1.0)


def view_of(*statuses: m.AgentStatus, alive: set[int] | None = None) -> SwarmView:
    view = SwarmView(alive={s.agent_id for s in statuses} if alive is None else alive)
    view.statuses = {s.agent_id: s for s in statuses}
    return view


def test_an_agent_hovering_in_offboard_with_its_bearings_is_ready() -> None:
    assert view_of(HOVERING, replace(HOVERING, agent_id=1, mode="flying")).ready_agents() \
        == {0, 1}


def test_alive_is_not_ready_without_bearings_offboard_or_a_status() -> None:
    no_bearings = replace(HOVERING, agent_id=1, bearing_error=-1.0)
    not_offboard = replace(HOVERING, agent_id=2, offboard=False, vehicle_mode="hold")
    landing = replace(HOVERING, agent_id=3, mode="landing")
    view = view_of(HOVERING, no_bearings, not_offboard, landing, alive={0, 1, 2, 3, 4})
    assert view.ready_agents() == {0}
    assert view_of(HOVERING, alive=set()).ready_agents() == set()  # left: its status is old
