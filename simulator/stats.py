"""SimStats: what `formation sim --stats-out FILE` writes at exit (keys in docs/runtime.md)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np


def percentile(values: list[float], q: float) -> float | None:
    """The q-th percentile, or None for no values."""
    return float(np.percentile(values, q)) if values else None


@dataclass(frozen=True)
class SimStats:
    commands_received: int = 0
    """Commands applied (zenoh) or MAVLink setpoints received (mavsdk)."""
    failsafes: int = 0
    """Vehicles put in failsafe hold after their commands stopped."""
    rejected_messages: int = 0
    latency_ms_p50: float | None = None
    """Bearing stamp at the simulator -> command built on it arriving at the vehicle."""
    latency_ms_p99: float | None = None
    mavsdk_latency_ms_p50: float | None = None
    """Command built by the agent -> its SET_ATTITUDE_TARGET received here (mavlink)."""
    mavsdk_latency_ms_p99: float | None = None
    crashed: tuple[int, ...] = ()
    """Ids of the vehicles that crashed."""
    collisions: tuple[tuple[float, int, int], ...] = ()
    """(simulated time s, id, id) of every vehicle-vehicle contact (simulator/world.py)."""
    closest_approach: tuple[float, int, int, float] | None = None
    """(simulated time s, id, id, distance m) of the closest two vehicles came."""
    overruns: int = 0
    """Real-time loop ticks that ended after their period (transport.realtime)."""
    slipped_s: float = 0.0
    """Simulated time dropped because the physics fell behind the wall clock."""

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "crashed": list(self.crashed),
                           "collisions": [list(c) for c in self.collisions]})

    @classmethod
    def from_json(cls, text: str) -> SimStats:
        """Known keys only (a newer file's extra keys are ignored)."""
        raw = json.loads(text)
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in raw.items() if k in known}
        if "crashed" in values:
            values["crashed"] = tuple(int(i) for i in values["crashed"])
        if "collisions" in values:
            values["collisions"] = tuple((float(t), int(a), int(b))
                                         for t, a, b in values["collisions"])
        values["closest_approach"] = approach_from_json(values.get("closest_approach"))
        return cls(**values)


def approach_from_json(raw: Any) -> tuple[float, int, int, float] | None:
    """A closest approach read back from JSON: (time s, id, id, distance m) or None."""
    if raw is None:
        return None
    t, a, b, d = raw
    return float(t), int(a), int(b), float(d)
