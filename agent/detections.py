"""The camera's detections (docs/math.md item 21): every vehicle the agent's camera sees,
with a range from its apparent size, and what the other cameras detect.

AgentCore owns one; the agent process (SimBearings.detected*, AgentBearings.ranges*) and
the lock-step flight (campaign/flight.py) feed it. A range is the same from both ends, so
a neighbour's camera's range of this agent serves as this agent's range of it. And a camera
that sees this agent and another vehicle places that vehicle relative to this one (the
relay, `relayed_offsets`), though neither of the two sees the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from formation.quaternion import rot_z

RANGE_SIGMA = 0.1
"""The relative standard deviation assumed of a detection's range (the emulated detector's,
simulator.sensors.DETECTION_RANGE_NOISE; an onboard detector states its own)."""


def guard_distance(distance_m: float, sigma_m: float) -> float:
    """A relayed vehicle's distance to guard: two standard deviations short of the estimate
    (an overestimate lets a pair close), never below half of it."""
    return max(distance_m - 2.0 * sigma_m, 0.5 * distance_m)


@dataclass
class CameraDetections:
    """Fresh detections by target id; `max_age_s` is the measurements' freshness."""

    max_age_s: float
    seen: dict[int, tuple[np.ndarray, float, float]] = field(default_factory=dict)
    """Target -> (direction in the yaw frame, range m, stamp s) of this camera."""
    seen_by: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Observer -> (range m, stamp s) of this agent by that agent's camera."""
    relayed: dict[int, dict[int, tuple[np.ndarray, float, float]]] = field(default_factory=dict)
    """Observer k -> its camera's fresh detections as it published them: target ->
    (direction in k's yaw frame, range m, stamp s)."""

    def add(self, targets: list[int], directions_yaw: np.ndarray, distances_m: list[float],
            stamp_s: float) -> None:
        """This camera's detections (already in the yaw frame); non-finite ones are left
        out."""
        for target, direction, distance in zip(targets, directions_yaw, distances_m):
            if np.all(np.isfinite(direction)) and math.isfinite(distance) and distance > 0:
                self.seen[int(target)] = (np.asarray(direction, float), float(distance),
                                          stamp_s)

    def add_observer(self, observer: int, own_id: int,
                     seen: dict[int, tuple[np.ndarray, float, float]]) -> None:
        """Another camera's detections (`fresh` of its agent): its range of `own_id` is kept
        as this agent's range of it, and all of them for the relay. A non-finite or
        non-positive range is refused (for its range: the last one stays)."""
        valid = {int(j): (np.asarray(d, float), float(r), float(t))
                 for j, (d, r, t) in seen.items()
                 if math.isfinite(r) and r > 0 and np.all(np.isfinite(d))}
        if own_id in valid:
            self.seen_by[observer] = valid[own_id][1:]
        self.relayed[observer] = valid

    def relayed_offsets(self, own_id: int, relative_yaw: dict[int, float], now_s: float
                        ) -> dict[int, tuple[np.ndarray, float]]:
        """Target -> its position minus this agent's, in this agent's yaw frame, from an
        observer k whose camera sees both (fresh): Rz(psi_k - psi_i) (d_kj b_kj - d_ki b_ki),
        with b the directions in k's yaw frame and psi_k - psi_i from `relative_yaw`, and the
        standard deviation of its length from the two ranges' errors,
        RANGE_SIGMA sqrt(r_ki^2 + r_kj^2). The first observer that places a target is kept."""
        out: dict[int, tuple[np.ndarray, float]] = {}
        for k, seen in self.relayed.items():
            mine = seen.get(own_id)
            turn = relative_yaw.get(k)
            if mine is None or turn is None or not self._fresh(mine[2], now_s):
                continue
            me_from_k = mine[0] * mine[1]
            for j, (direction, distance, stamp) in seen.items():
                if j == own_id or not self._fresh(stamp, now_s):
                    continue
                sigma = RANGE_SIGMA * math.hypot(mine[1], distance)
                out.setdefault(j, (rot_z(turn) @ (direction * distance - me_from_k), sigma))
        return out

    def fresh(self, now_s: float) -> dict[int, tuple[np.ndarray, float, float]]:
        """Target -> (direction in the yaw frame, range m, stamp s) of the fresh detections."""
        return {j: entry for j, entry in self.seen.items() if self._fresh(entry[2], now_s)}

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
