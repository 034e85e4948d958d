"""The collision-avoidance switches shared by `formation fly / montecarlo / agent` (no CasADi
import: the rigidity agent does not load the NMPC)."""

from __future__ import annotations

import math

DEFAULT_MIN_DISTANCE_M = 0.6
"""NmpcConfig.min_distance_m's default: d_min, centre to centre."""
COLLISION_AVOIDANCE_HELP = (
    "on: the NMPC keeps --min-distance from every neighbour's predicted position at each "
    "node (soft constraint, L1-penalised slack; docs/math.md); off (default): the paper's "
    "problem.")
MIN_DISTANCE_HELP = "Collision avoidance's minimum centre distance d_min (m)."


def parse_collision_flags(switch: str, min_distance_m: float) -> tuple[bool, float]:
    """(on, d_min) from --collision-avoidance on|off and --min-distance; raises ValueError."""
    if switch not in ("on", "off"):
        raise ValueError(f"--collision-avoidance must be on or off, got {switch!r}")
    if not (math.isfinite(min_distance_m) and min_distance_m > 0):
        raise ValueError(f"--min-distance must be > 0, got {min_distance_m!r}")
    return switch == "on", float(min_distance_m)
