"""Arena autopilot (the paper's 20 Hz loop keeping the formation centred at a scale of 1 m).

Per axis, either the pilot or the autopilot commands M_d:
- a driven velocity axis is P control of the centroid to the set point, saturated;
- driven scale_rate is P control of s_F (formation.trivial.formation_scale) to scale_m;
- driven yaw_rate commands zero (the autopilot holds the formation's yaw);
- a pilot-kept axis passes the pilot's value through (the pilot's value on a driven axis is
  ignored).
Push-back: every velocity component toward a wall is scaled by clearance/push_back_distance
(clipped to [0, 1]), where clearance is the distance from the centroid plus the formation
radius (max agent distance from the centroid; rotation-invariant) to the wall moved in by
the safety margin and then by a standoff. Expansion (s_F' > 0) is scaled by the smallest
clearance the same way. Under a steady push the formation so approaches the standoff line
exponentially and stops there, standoff_m inside the margin: the agents' own settling after
the push (a few centimetres) must not raise the hold.
Motion toward a wall is also capped at the speed from which the formation, flying on for
response_lag_s and then braking at brake_m_s2, stops at that line (wall_speed_limit): a
2.5 m/s dash reversed 1.5 m later overshoots by its lag, and the linear band alone let an E3
dash graze the margin.
Hold: any agent outside the box shrunk by safety_margin_m on every side (strictly outside)
returns (zero M_d, hold=True). Only run it while flying: agents on the ground are outside.
The ground station arms the hold only once the whole formation has been inside the margin
by the standoff (`ready_to_arm`: hysteresis; until then `check_margin=False` brings it in:
only motion toward the centre is kept).

Arena TOML: see deploy/groundstation/arena-default.toml.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation.errors import ConfigError, ConfigPath
from formation.trivial import TrivialMotion, formation_scale
from groundstation.input_mapping import AXES, read_toml
from groundstation.script_input import check_fields, finite

VELOCITY_AXES = ("vx", "vy", "vz")


@dataclass(frozen=True)
class ArenaConfig:
    box_min_m: tuple[float, float, float] = (-2.0, -3.0, 0.0)
    box_max_m: tuple[float, float, float] = (2.0, 3.0, 4.0)
    safety_margin_m: float = 0.3
    push_back_distance_m: float = 1.0
    standoff_m: float = 0.2
    centre_m: tuple[float, float, float] = (0.0, 0.0, 2.0)
    scale_m: float = 1.0
    position_gain_1_s: float = 0.8
    scale_gain_1_s: float = 0.8
    max_velocity_m_s: float = 1.5
    max_scale_rate_m_s: float = 0.5
    brake_m_s2: float = 4.0
    """The formation's assumed deceleration when its motion toward a wall is cut
    (wall_speed_limit)."""
    response_lag_s: float = 0.3
    """How long the formation keeps flying a cut motion before it brakes. With 4 m/s^2 a
    conservative model of the agents' tracking of M_d: after E3's 2.5 m/s dash is reversed
    the centroid peaks at 2.9-3.1 m/s and stops 0.47-0.53 s later, about 0.8 m on, where
    the model stops from 2.5 m/s in 1.5 m."""
    drives: frozenset[str] = frozenset({"vx", "vz", "scale_rate"})
    rate_hz: float = 20.0

    @property
    def inner_min(self) -> np.ndarray:
        return np.asarray(self.box_min_m) + self.safety_margin_m

    @property
    def inner_max(self) -> np.ndarray:
        return np.asarray(self.box_max_m) - self.safety_margin_m

    @property
    def stop_min(self) -> np.ndarray:
        """Where a push toward a low wall stops (the margin moved in by the standoff)."""
        return self.inner_min + self.standoff_m

    @property
    def stop_max(self) -> np.ndarray:
        return self.inner_max - self.standoff_m


class ArenaAutopilot:
    """Pure per-step law: positions and the pilot's M_d in, the commanded M_d and hold out."""

    def __init__(self, config: ArenaConfig | None = None) -> None:
        self.config = config or ArenaConfig()

    def outside_margin(self, positions_world: np.ndarray) -> bool:
        p = np.asarray(positions_world, float).reshape(-1, 3)
        c = self.config
        return bool(np.any(p < c.inner_min) or np.any(p > c.inner_max))

    def ready_to_arm(self, positions_world: np.ndarray) -> bool:
        """Every agent inside the margin by the standoff (where a push stops): the hold arms
        there, not at the margin itself, so a formation that has just crossed the margin
        and drifts a few centimetres back out (its own convergence, mocap noise) is not
        held at once. A non-finite position is never ready."""
        p = np.asarray(positions_world, float).reshape(-1, 3)
        c = self.config
        return bool(np.all(np.isfinite(p)) and np.all(p >= c.stop_min)
                    and np.all(p <= c.stop_max))

    def update(self, positions_world: np.ndarray, pilot: TrivialMotion, *,
               check_margin: bool = True) -> tuple[TrivialMotion, bool]:
        """check_margin=False: no hold when outside (bringing a formation into the arena;
        motion toward a wall beyond the margin is still zeroed)."""
        c = self.config
        p = np.asarray(positions_world, float).reshape(-1, 3)
        if not np.all(np.isfinite(p)):
            return TrivialMotion(), True
        if check_margin and self.outside_margin(p):
            return TrivialMotion(), True
        centroid = p.mean(axis=0)
        radius = float(np.max(np.linalg.norm(p - centroid, axis=1)))
        velocity = np.array(pilot.velocity_world, float)
        for k, axis in enumerate(VELOCITY_AXES):
            if axis in c.drives:
                command = c.position_gain_1_s * (c.centre_m[k] - centroid[k])
                velocity[k] = np.clip(command, -c.max_velocity_m_s, c.max_velocity_m_s)
        yaw_rate = 0.0 if "yaw_rate" in c.drives else pilot.yaw_rate_rad_s
        scale_rate = pilot.scale_rate_m_s
        if "scale_rate" in c.drives:
            error = c.scale_m - formation_scale(p)
            scale_rate = float(np.clip(c.scale_gain_1_s * error, -c.max_scale_rate_m_s,
                                       c.max_scale_rate_m_s))
        clear_max = c.stop_max - (centroid + radius)
        clear_min = (centroid - radius) - c.stop_min
        d = max(c.push_back_distance_m, 1e-6)
        for k in range(3):
            clearance = clear_max[k] if velocity[k] > 0 else clear_min[k]
            velocity[k] *= float(np.clip(clearance / d, 0.0, 1.0))
            limit = wall_speed_limit(clearance, c.brake_m_s2, c.response_lag_s)
            velocity[k] = float(np.clip(velocity[k], -limit, limit))
        if scale_rate > 0:
            clearance = float(min(clear_max.min(), clear_min.min()))
            scale_rate *= float(np.clip(clearance / d, 0.0, 1.0))
        motion = TrivialMotion((float(velocity[0]), float(velocity[1]), float(velocity[2])),
                               float(yaw_rate), float(scale_rate))
        return motion, False


def wall_speed_limit(clearance_m: float, brake_m_s2: float, lag_s: float) -> float:
    """The fastest a formation may fly toward a wall clearance_m away and still stop short
    of it: flying on for lag_s and then braking at brake_m_s2 covers v lag + v^2 / (2 a)
    <= clearance, so v = a (sqrt(lag^2 + 2 clearance / a) - lag); 0 at or past the line."""
    if clearance_m <= 0.0:
        return 0.0
    return brake_m_s2 * (float(np.sqrt(lag_s ** 2 + 2.0 * clearance_m / brake_m_s2)) - lag_s)


def _vector3(table: dict, key: str, where: str, path: ConfigPath,
             default: tuple[float, float, float]) -> tuple[float, float, float]:
    value = table.get(key, list(default))
    if not (isinstance(value, list) and len(value) == 3 and all(
            isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x)
            for x in value)):
        raise ConfigError(path, where + key, f"expected a list of 3 finite numbers, got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _table(data: dict, key: str, allowed: set[str], path: ConfigPath) -> dict:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise ConfigError(path, key, "expected a table")
    check_fields(table, allowed, key + ".", path)
    return table


def _positive(table: dict, key: str, where: str, path: ConfigPath, default: float,
              allow_zero: bool = False) -> float:
    value = finite(table, key, where, path, default)
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(path, where + key, f"expected a positive number, got {value}")
    return value


def arena_from_dict(data: dict, path: ConfigPath = None) -> ArenaConfig:
    """Validate a parsed arena table; errors name the file and the field."""
    d = ArenaConfig()
    check_fields(data, {"rate_hz", "drives", "box", "set_point", "gains", "limits"}, "", path)
    box = _table(data, "box", {"min", "max", "safety_margin_m", "push_back_distance_m",
                                 "standoff_m"}, path)
    point = _table(data, "set_point", {"centre", "scale_m"}, path)
    gains = _table(data, "gains", {"position_1_s", "scale_1_s"}, path)
    limits = _table(data, "limits", {"velocity_m_s", "scale_rate_m_s", "brake_m_s2",
                                       "response_lag_s"}, path)
    lo = _vector3(box, "min", "box.", path, d.box_min_m)
    hi = _vector3(box, "max", "box.", path, d.box_max_m)
    margin = _positive(box, "safety_margin_m", "box.", path, d.safety_margin_m, True)
    standoff = _positive(box, "standoff_m", "box.", path, d.standoff_m, True)
    if any(h - l <= 2 * (margin + standoff) for l, h in zip(lo, hi)):
        raise ConfigError(path, "box.max", f"box {lo}..{hi} is not larger than twice the "
                          f"safety margin plus the standoff ({margin} + {standoff} m) on "
                          "every axis")
    centre = _vector3(point, "centre", "set_point.", path, d.centre_m)
    if any(not (l + margin < x < h - margin) for l, x, h in zip(lo, centre, hi)):
        raise ConfigError(path, "set_point.centre", f"{centre} is not inside the box minus "
                          "the safety margin")
    drives = data.get("drives", sorted(d.drives))
    if not isinstance(drives, list) or any(a not in AXES for a in drives):
        raise ConfigError(path, "drives", f"expected a list of axes from {', '.join(AXES)}, "
                          f"got {drives!r}")
    return ArenaConfig(
        box_min_m=lo, box_max_m=hi, safety_margin_m=margin,
        push_back_distance_m=_positive(box, "push_back_distance_m", "box.", path,
                                       d.push_back_distance_m),
        standoff_m=standoff,
        centre_m=centre,
        scale_m=_positive(point, "scale_m", "set_point.", path, d.scale_m),
        position_gain_1_s=_positive(gains, "position_1_s", "gains.", path, d.position_gain_1_s),
        scale_gain_1_s=_positive(gains, "scale_1_s", "gains.", path, d.scale_gain_1_s),
        max_velocity_m_s=_positive(limits, "velocity_m_s", "limits.", path, d.max_velocity_m_s),
        max_scale_rate_m_s=_positive(limits, "scale_rate_m_s", "limits.", path,
                                     d.max_scale_rate_m_s),
        brake_m_s2=_positive(limits, "brake_m_s2", "limits.", path, d.brake_m_s2),
        response_lag_s=_positive(limits, "response_lag_s", "limits.", path,
                                 d.response_lag_s, True),
        drives=frozenset(drives),
        rate_hz=_positive(data, "rate_hz", "", path, d.rate_hz),
    )


def load_arena(path: str | Path) -> ArenaConfig:
    """Load and validate an arena TOML file."""
    return arena_from_dict(read_toml(path), path)


def default_arena_path() -> Path:
    return Path(__file__).resolve().parent.parent / "deploy" / "groundstation" \
        / "arena-default.toml"
