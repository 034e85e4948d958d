"""Pilot input mapping: stick axes and buttons -> a desired trivial motion M_d and events.

Mapping TOML (see deploy/groundstation/joystick-default.toml):

    name = "generic gamepad"
    [axes.vy]              # one table per mapped axis: vx, vy, vz, yaw_rate, scale_rate
    index = 0              # SDL axis index
    invert = true          # optional, default false
    deadband = 0.08        # optional, fraction of full stick in [0, 1), default 0.05
    expo = 0.3             # optional, in [0, 1]: 0 linear, 1 cubic; default 0
    limit = 2.5            # optional, full stick: m/s (vx, vy, vz, scale_rate), deg/s (yaw_rate)
    [buttons]              # optional, SDL button index per action
    takeoff = 0
    emergency_stop = 8

Unmapped axes command zero; unmapped actions never fire. Axis processing is pure:
clip to [-1, 1], invert, dead-band (rescaled so the output is continuous), expo, scale.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from formation.errors import ConfigError, ConfigPath
from formation.trivial import TrivialMotion

AXES = ("vx", "vy", "vz", "yaw_rate", "scale_rate")
"""Names of the five M_d components a pilot input can drive."""
ACTIONS = ("takeoff", "start", "hold", "land", "next_formation", "previous_formation",
           "emergency_stop")
"""Button actions; 'emergency_stop' takes priority over everything."""
EMERGENCY_STOP = "emergency_stop"

DEFAULT_LIMITS = {"vx": 2.5, "vy": 2.5, "vz": 2.5, "yaw_rate": 45.0, "scale_rate": 0.5}
"""Full-stick values: m/s for vx, vy, vz, scale_rate; deg/s for yaw_rate."""
DEFAULT_DEADBAND = 0.05
_AXIS_KEYS = {"index", "invert", "deadband", "expo", "limit"}


@dataclass(frozen=True)
class AxisMapping:
    index: int
    invert: bool = False
    deadband: float = DEFAULT_DEADBAND
    expo: float = 0.0
    limit: float = 1.0
    """Full-stick output: m/s, or deg/s for yaw_rate."""


@dataclass(frozen=True)
class InputMapping:
    axes: Mapping[str, AxisMapping]
    buttons: Mapping[str, int] = field(default_factory=dict)
    """Action name -> button index."""
    name: str = "mapping"

    def actions_for_button(self, button: int) -> list[str]:
        return [action for action, index in self.buttons.items() if index == button]


@dataclass(frozen=True)
class InputSample:
    """One reading of a pilot input: M_d, the actions fired since the last reading, liveness."""

    motion: TrivialMotion = field(default_factory=TrivialMotion)
    events: list[str] = field(default_factory=list)
    """Action names in firing order, 'emergency_stop' always first when present."""
    connected: bool = True


def shape_axis(raw: float, axis: AxisMapping) -> float:
    """Dead-band, then expo, then scale to the axis limit (raw is the stick in [-1, 1])."""
    x = max(-1.0, min(1.0, float(raw) if math.isfinite(raw) else 0.0))
    if axis.invert:
        x = -x
    magnitude = max(0.0, abs(x) - axis.deadband) / (1.0 - axis.deadband)
    magnitude = (1.0 - axis.expo) * magnitude + axis.expo * magnitude**3
    return math.copysign(magnitude, x) * axis.limit


def motion_from_values(values: Mapping[str, float]) -> TrivialMotion:
    """TrivialMotion from axis values in mapping units (m/s, deg/s for yaw_rate)."""
    return TrivialMotion(
        velocity_world=(float(values.get("vx", 0.0)), float(values.get("vy", 0.0)),
                        float(values.get("vz", 0.0))),
        yaw_rate_rad_s=math.radians(float(values.get("yaw_rate", 0.0))),
        scale_rate_m_s=float(values.get("scale_rate", 0.0)),
    )


def axes_to_motion(mapping: InputMapping, raw_axes: Sequence[float]) -> TrivialMotion:
    """Pure: raw stick values (index -> [-1, 1]) to M_d; missing indices read as zero."""
    values = {
        name: shape_axis(raw_axes[axis.index] if axis.index < len(raw_axes) else 0.0, axis)
        for name, axis in mapping.axes.items()
    }
    return motion_from_values(values)


def order_events(events: Iterable[str]) -> list[str]:
    """Emergency stop first (once), the rest in firing order."""
    events = list(events)
    rest = [e for e in events if e != EMERGENCY_STOP]
    return ([EMERGENCY_STOP] if EMERGENCY_STOP in events else []) + rest


def _number(table: dict, key: str, where: str, path: ConfigPath, default: float, lo: float,
            hi: float, hi_open: bool = False) -> float:
    value = table.get(key, default)
    ok = (not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
          and lo <= value and (value < hi if hi_open else value <= hi))
    if not ok:
        bound = f"[{lo}, {hi})" if hi_open else f"[{lo}, {hi}]"
        raise ConfigError(path, where + key, f"expected a number in {bound}, got {value!r}")
    return float(value)


def _index(value: object, where: str, path: ConfigPath) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(path, where, f"expected a non-negative integer, got {value!r}")
    return value


def mapping_from_dict(data: dict, path: ConfigPath = None) -> InputMapping:
    """Validate a parsed mapping table; errors name the file and the field."""
    name = data.get("name", Path(path).stem if path else "mapping")
    if not isinstance(name, str):
        raise ConfigError(path, "name", f"expected a string, got {name!r}")
    unknown = set(data) - {"name", "axes", "buttons"}
    if unknown:
        raise ConfigError(path, sorted(unknown)[0], "unknown field")
    raw_axes = data.get("axes", {})
    if not isinstance(raw_axes, dict):
        raise ConfigError(path, "axes", "expected a table of [axes.<name>] tables")
    axes: dict[str, AxisMapping] = {}
    for axis_name, table in raw_axes.items():
        where = f"axes.{axis_name}"
        if axis_name not in AXES:
            raise ConfigError(path, where, f"unknown axis; expected one of {', '.join(AXES)}")
        if not isinstance(table, dict):
            raise ConfigError(path, where, "expected a table")
        extra = set(table) - _AXIS_KEYS
        if extra:
            raise ConfigError(path, f"{where}.{sorted(extra)[0]}", "unknown field")
        if "index" not in table:
            raise ConfigError(path, where + ".index", "missing")
        invert = table.get("invert", False)
        if not isinstance(invert, bool):
            raise ConfigError(path, where + ".invert", f"expected true or false, got {invert!r}")
        w = where + "."
        axes[axis_name] = AxisMapping(
            index=_index(table["index"], w + "index", path),
            invert=invert,
            deadband=_number(table, "deadband", w, path, DEFAULT_DEADBAND, 0.0, 1.0, True),
            expo=_number(table, "expo", w, path, 0.0, 0.0, 1.0),
            limit=_number(table, "limit", w, path, DEFAULT_LIMITS[axis_name], 0.0, 1e6),
        )
    raw_buttons = data.get("buttons", {})
    if not isinstance(raw_buttons, dict):
        raise ConfigError(path, "buttons", "expected a table of action = button index")
    buttons: dict[str, int] = {}
    for action, value in raw_buttons.items():
        where = f"buttons.{action}"
        if action not in ACTIONS:
            raise ConfigError(path, where, f"unknown action; expected one of {', '.join(ACTIONS)}")
        index = _index(value, where, path)
        if index in buttons.values():
            other = next(a for a, i in buttons.items() if i == index)
            raise ConfigError(path, where, f"button {index} is already mapped to {other!r}")
        buttons[action] = index
    return InputMapping(axes=axes, buttons=buttons, name=name)


def read_toml(path: str | Path) -> dict:
    """Parse a TOML file, raising ConfigError for a missing or malformed file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, "<file>", "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", f"not valid TOML: {exc}") from None


def load_mapping(path: str | Path) -> InputMapping:
    """Load and validate an input mapping TOML file."""
    return mapping_from_dict(read_toml(path), path)


def default_mapping_path() -> Path:
    """deploy/groundstation/joystick-default.toml of this checkout."""
    return Path(__file__).resolve().parent.parent / "deploy" / "groundstation" \
        / "joystick-default.toml"
