"""Neighbours' published NMPC plans (agent/<id>/trajectory) brought to the solve time: the
velocity the collision-avoidance constraint predicts each neighbour with (docs/math.md
item 17 (c)).

A plan is the neighbour's predicted positions at its NMPC's nodes, relative to itself at
its solve, in its yaw frame at that solve. At age a (now minus the plan's arrival) the
neighbour is taken to fly the plan's mean velocity over [a, a + window]: (P(a + w) - P(a)) /
w, P interpolated linearly between nodes and held past the plan's end, turned to the world
by the yaw the plan was published at. The plan says where the neighbour *means* to go,
which (15) (the neighbour still, without a commanded motion) does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from formation.quaternion import rot_z

PLAN_WINDOW_S = 0.3
"""The span of the plan, from the solve time on, whose mean velocity is taken."""
MAX_PLAN_AGE_S = 0.5
"""A plan older than this (five of the agent's 10 Hz publications) is not used."""


@dataclass(frozen=True)
class NeighbourPlan:
    positions_yaw: np.ndarray
    """(N + 1, 3) predicted positions relative to the neighbour at its solve, its yaw frame."""
    yaw_rad: float
    received_s: float


def plan_velocity_world(plan: NeighbourPlan, now_s: float, interval_s: float,
                        window_s: float = PLAN_WINDOW_S) -> np.ndarray:
    """The plan's mean world velocity over [a, a + window_s], a = now_s - plan.received_s."""
    positions = np.asarray(plan.positions_yaw, float)
    times = np.arange(len(positions)) * interval_s
    age = max(now_s - plan.received_s, 0.0)

    def at(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, positions[:, c]) for c in range(3)])

    velocity_yaw = (at(age + window_s) - at(age)) / window_s
    return rot_z(plan.yaw_rad) @ velocity_yaw


class NeighbourPlans:
    """The latest plan of every neighbour; a malformed plan is dropped and counted."""

    def __init__(self, interval_s: float, max_age_s: float = MAX_PLAN_AGE_S) -> None:
        self.interval_s = interval_s
        self.max_age_s = max_age_s
        self._plans: dict[int, NeighbourPlan] = {}
        self.dropped = 0

    def __bool__(self) -> bool:
        return bool(self._plans)

    def received_s(self) -> dict[int, float]:
        """When each neighbour's latest plan arrived (fresh or not), by id."""
        return {j: plan.received_s for j, plan in self._plans.items()}

    def add(self, agent_id: int, positions_yaw: np.ndarray, yaw_rad: float,
            received_s: float) -> None:
        positions = np.asarray(positions_yaw, float)
        if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) < 2 \
                or not np.all(np.isfinite(positions)) or not math.isfinite(yaw_rad):
            self.dropped += 1
            return
        self._plans[agent_id] = NeighbourPlan(positions, float(yaw_rad), float(received_s))

    def velocity_world(self, agent_id: int, now_s: float) -> np.ndarray | None:
        """The neighbour's planned world velocity now, or None (no fresh plan)."""
        plan = self._plans.get(agent_id)
        if plan is None or now_s - plan.received_s > self.max_age_s:
            return None
        return plan_velocity_world(plan, now_s, self.interval_s)
