"""The camera's detections (docs/math.md item 21): every vehicle the agent's camera sees,
with a range from its apparent size, and the ranges other cameras measured of this agent.

AgentCore owns one; the agent process (SimBearings.detected*, AgentBearings.ranges*) and
the lock-step flight (campaign/flight.py) feed it. A range is the same from both ends, so
a neighbour's camera's range of this agent serves as this agent's range of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class CameraDetections:
    """Fresh detections by target id; `max_age_s` is the measurements' freshness."""

    max_age_s: float
    seen: dict[int, tuple[np.ndarray, float, float]] = field(default_factory=dict)
    """Target -> (direction in the yaw frame, range m, stamp s) of this camera."""
    seen_by: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Observer -> (range m, stamp s) of this agent by that agent's camera."""

    def add(self, targets: list[int], directions_yaw: np.ndarray, distances_m: list[float],
            stamp_s: float) -> None:
        """This camera's detections (already in the yaw frame); non-finite ones are left
        out."""
        for target, direction, distance in zip(targets, directions_yaw, distances_m):
            if np.all(np.isfinite(direction)) and math.isfinite(distance) and distance > 0:
                self.seen[int(target)] = (np.asarray(direction, float), float(distance),
                                          stamp_s)

    def add_seen_by(self, observer: int, own_id: int,
                    ranges: dict[int, tuple[float, float]]) -> None:
        """Another camera's ranges (`fresh_ranges` of its agent): the one of `own_id` is
        kept; a non-finite or non-positive one is refused (the last one stays)."""
        mine = ranges.get(own_id)
        if mine is not None and math.isfinite(mine[0]) and mine[0] > 0:
            self.seen_by[observer] = (float(mine[0]), float(mine[1]))

    def fresh(self, now_s: float) -> dict[int, tuple[np.ndarray, float, float]]:
        """Target -> (direction in the yaw frame, range m, stamp s) of the fresh detections."""
        return {j: entry for j, entry in self.seen.items() if self._fresh(entry[2], now_s)}

    def fresh_ranges(self, now_s: float) -> dict[int, tuple[float, float]]:
        """Target -> (range m, stamp s) of this camera's fresh detections, to publish."""
        return {j: (d, t) for j, (_, d, t) in self.fresh(now_s).items()}

    def detected(self, target: int, now_s: float) -> tuple[np.ndarray, float] | None:
        """This camera's fresh detection of `target`: (direction in the yaw frame, range)."""
        entry = self.seen.get(target)
        if entry is None or not self._fresh(entry[2], now_s):
            return None
        return entry[0], entry[1]

    def range_of(self, target: int, now_s: float) -> float | None:
        """This camera's fresh range of `target`, else the one `target`'s camera measured of
        this agent, else None."""
        detected = self.detected(target, now_s)
        if detected is not None:
            return detected[1]
        by = self.seen_by.get(target)
        return by[0] if by is not None and self._fresh(by[1], now_s) else None

    def _fresh(self, stamp_s: float, now_s: float) -> bool:
        return now_s - stamp_s <= self.max_age_s
