"""Scripted pilot input from a TOML file: timed M_d values and button events.

    [[step]]                 # from t on, M_d is this (unset components are zero)
    t = 2.0                  # s since the script start; steps strictly increasing in t
    vy = 1.0                 # m/s: vx, vy, vz, scale_rate
    yaw_rate_deg_s = 10.0    # deg/s

    [[event]]
    t = 5.0
    name = "next_formation"  # one of input_mapping.ACTIONS

M_d is piecewise constant (zero before the first step); each event fires once, on the first
`sample(t)` with t >= its time (events at the same time fire in file order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from formation.errors import ConfigError, ConfigPath
from formation.trivial import TrivialMotion
from groundstation.input_mapping import ACTIONS, InputSample, order_events, read_toml

STEP_FIELDS = ("vx", "vy", "vz", "yaw_rate_deg_s", "scale_rate")


def finite(table: dict, key: str, where: str, path: ConfigPath,
           default: float | None = None) -> float:
    """A finite number from a TOML table; ConfigError naming the field otherwise."""
    if key not in table:
        if default is None:
            raise ConfigError(path, where + key, "missing")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(path, where + key, f"expected a finite number, got {value!r}")
    return float(value)


def motion_from_table(table: dict, where: str, path: ConfigPath) -> TrivialMotion:
    """TrivialMotion from vx, vy, vz (m/s), yaw_rate_deg_s (deg/s), scale_rate (m/s)."""
    v = [finite(table, k, where, path, 0.0) for k in ("vx", "vy", "vz")]
    return TrivialMotion(
        velocity_world=(v[0], v[1], v[2]),
        yaw_rate_rad_s=math.radians(finite(table, "yaw_rate_deg_s", where, path, 0.0)),
        scale_rate_m_s=finite(table, "scale_rate", where, path, 0.0),
    )


def check_fields(table: dict, allowed: set[str], where: str, path: ConfigPath) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(path, where + sorted(unknown)[0], "unknown field")


def table_list(data: dict, key: str, path: ConfigPath) -> list[dict]:
    items = data.get(key, [])
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise ConfigError(path, key, f"expected [[{key}]] tables")
    return items


@dataclass(frozen=True)
class ScriptStep:
    t_s: float
    motion: TrivialMotion


@dataclass(frozen=True)
class ScriptEvent:
    t_s: float
    name: str


class ScriptInput:
    """Replays a script; `sample(t)` is the pilot input at script time t (s)."""

    def __init__(self, steps: list[ScriptStep], events: list[ScriptEvent]) -> None:
        self.steps = steps
        self.events = sorted(events, key=lambda e: e.t_s)
        self._next_event = 0

    @property
    def duration_s(self) -> float:
        times = [s.t_s for s in self.steps] + [e.t_s for e in self.events]
        return max(times, default=0.0)

    def motion_at(self, t: float) -> TrivialMotion:
        motion = TrivialMotion()
        for step in self.steps:
            if step.t_s > t:
                break
            motion = step.motion
        return motion

    def sample(self, t: float) -> InputSample:
        fired = []
        while self._next_event < len(self.events) and self.events[self._next_event].t_s <= t:
            fired.append(self.events[self._next_event].name)
            self._next_event += 1
        return InputSample(self.motion_at(t), order_events(fired), connected=True)

    def reset(self) -> None:
        self._next_event = 0


def script_from_dict(data: dict, path: ConfigPath = None) -> ScriptInput:
    check_fields(data, {"name", "step", "event"}, "", path)
    steps: list[ScriptStep] = []
    for k, table in enumerate(table_list(data, "step", path)):
        where = f"step[{k}]."
        check_fields(table, {"t", *STEP_FIELDS}, where, path)
        t = finite(table, "t", where, path)
        if t < 0 or (steps and t <= steps[-1].t_s):
            raise ConfigError(path, where + "t", f"expected t >= 0 and after the previous step, "
                              f"got {t}")
        steps.append(ScriptStep(t, motion_from_table(table, where, path)))
    events: list[ScriptEvent] = []
    for k, table in enumerate(table_list(data, "event", path)):
        where = f"event[{k}]."
        check_fields(table, {"t", "name"}, where, path)
        t = finite(table, "t", where, path)
        if t < 0:
            raise ConfigError(path, where + "t", f"expected t >= 0, got {t}")
        name = table.get("name")
        if name not in ACTIONS:
            raise ConfigError(path, where + "name",
                              f"expected one of {', '.join(ACTIONS)}, got {name!r}")
        events.append(ScriptEvent(t, name))
    return ScriptInput(steps, events)


def load_script(path: str | Path) -> ScriptInput:
    """Load and validate a scripted input TOML file."""
    return script_from_dict(read_toml(path), path)
