"""Formation sequences (the paper's experiments: three formations, one after another).

    name = "e3"
    duration_s = 90.0          # optional; default: last leg end or last timed start + 15 s

    [[formation]]
    file = "fig4-3"            # a path relative to this file, or a shipped formation name
    t_s = 0.0                  # start time (s); the first formation starts at 0

    [[formation]]
    file = "triangle"
    advance = "button"         # or start on the pilot's next_formation press

    [[leg]]                    # optional steering legs: M_d on [t_start, t_end)
    t_start = 12.0
    t_end = 14.0
    vy = 1.0                   # m/s: vx, vy, vz, scale_rate; yaw_rate_deg_s in deg/s

Every formation must load and have the same agent ids; legs must not overlap. A formation
with `advance = "button"` becomes active on the first press at or after the time the one
before it became active; timed starts must increase and are absolute (a timed start that
is reached skips a button formation still waiting for its press). `active_index` is the
scheduled index; previous_formation presses are the ground station's business.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from formation.errors import ConfigError, ConfigPath
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.trivial import TrivialMotion
from groundstation.input_mapping import read_toml
from groundstation.script_input import check_fields, finite, motion_from_table, table_list

SETTLE_AFTER_LAST_S = 15.0
"""Default time the last timed formation is flown when duration_s is not given."""


@dataclass(frozen=True)
class SequenceEntry:
    spec: FormationSpec
    path: Path
    t_s: float | None
    """Start time (s), or None for advance = "button"."""


@dataclass(frozen=True)
class SteeringLeg:
    t_start_s: float
    t_end_s: float
    motion: TrivialMotion


@dataclass(frozen=True)
class FormationSequence:
    name: str
    entries: tuple[SequenceEntry, ...]
    legs: tuple[SteeringLeg, ...]
    duration_s: float

    @property
    def formations(self) -> list[FormationSpec]:
        return [e.spec for e in self.entries]

    @property
    def agent_ids(self) -> tuple[int, ...]:
        return self.entries[0].spec.ids

    def active_index(self, t: float, button_presses: int | Sequence[float] = 0) -> int:
        """Scheduled formation index at time t.

        button_presses: the times (s) of next_formation presses, or a count of presses that
        all happened at or before t (a count does not order presses against timed starts).
        """
        if isinstance(button_presses, int):
            presses = [float("-inf")] * button_presses   # a count: usable by any formation
        else:
            presses = sorted(p for p in button_presses if p <= t)
        index, since = 0, 0.0
        for k in range(1, len(self.entries)):
            start = self.entries[k].t_s
            if start is None:   # advance on the first unused press since the last switch
                presses = [p for p in presses if p == float("-inf") or p >= since]
                if not presses:
                    continue   # still waiting; a later timed start may still come
                start = max(since, presses.pop(0))
            elif t < start:
                break
            index, since = k, start
        return index

    def motion_at(self, t: float) -> TrivialMotion:
        """The steering leg's M_d at time t, zero between legs."""
        for leg in self.legs:
            if leg.t_start_s <= t < leg.t_end_s:
                return leg.motion
        return TrivialMotion()


def _entry(table: dict, k: int, base: Path | None, path: ConfigPath) -> SequenceEntry:
    where = f"formation[{k}]."
    check_fields(table, {"file", "t_s", "advance"}, where, path)
    file = table.get("file")
    if not isinstance(file, str) or not file:
        raise ConfigError(path, where + "file", f"expected a file path or name, got {file!r}")
    relative = base / file if base is not None else Path(file)
    formation_path = relative if relative.exists() else resolve_formation(file)
    try:
        spec = load_formation(formation_path)
    except ConfigError as exc:
        raise ConfigError(path, where + "file", f"formation {file!r} does not load: {exc}") \
            from None
    advance = table.get("advance")
    if advance is not None and advance != "button":
        raise ConfigError(path, where + "advance", f"expected \"button\", got {advance!r}")
    if advance is not None and "t_s" in table:
        raise ConfigError(path, where + "t_s", "give either t_s or advance = \"button\"")
    if advance is None and "t_s" not in table and k > 0:
        raise ConfigError(path, where + "t_s", "missing (or set advance = \"button\")")
    t_s = None if advance else finite(table, "t_s", where, path, 0.0)
    return SequenceEntry(spec, formation_path, t_s)


def sequence_from_dict(data: dict, path: ConfigPath = None) -> FormationSequence:
    """Validate a parsed sequence table; errors name the file and the field."""
    check_fields(data, {"name", "duration_s", "formation", "leg"}, "", path)
    base = Path(path).parent if path is not None else None
    name = data.get("name", Path(path).stem if path else "sequence")
    if not isinstance(name, str):
        raise ConfigError(path, "name", f"expected a string, got {name!r}")
    tables = table_list(data, "formation", path)
    if not tables:
        raise ConfigError(path, "formation", "expected at least one [[formation]] table")
    entries = [_entry(table, k, base, path) for k, table in enumerate(tables)]
    if entries[0].t_s != 0.0:
        raise ConfigError(path, "formation[0].t_s", "the first formation starts at t_s = 0")
    last_t = 0.0
    for k, entry in enumerate(entries):
        if sorted(entry.spec.ids) != sorted(entries[0].spec.ids):
            raise ConfigError(path, f"formation[{k}].file", f"agent ids {entry.spec.ids} differ "
                              f"from formation[0]'s {entries[0].spec.ids}")
        if entry.t_s is not None and k > 0:
            if entry.t_s <= last_t:
                raise ConfigError(path, f"formation[{k}].t_s", f"expected a start after "
                                  f"{last_t} s, got {entry.t_s}")
            last_t = entry.t_s
    legs: list[SteeringLeg] = []
    for k, table in enumerate(table_list(data, "leg", path)):
        where = f"leg[{k}]."
        check_fields(table, {"t_start", "t_end", "vx", "vy", "vz", "yaw_rate_deg_s",
                             "scale_rate"}, where, path)
        t0, t1 = finite(table, "t_start", where, path), finite(table, "t_end", where, path)
        if t0 < 0 or t1 <= t0:
            raise ConfigError(path, where + "t_end", f"expected 0 <= t_start < t_end, got "
                              f"[{t0}, {t1}]")
        for other in legs:
            if t0 < other.t_end_s and other.t_start_s < t1:
                raise ConfigError(path, where + "t_start", f"leg [{t0}, {t1}] overlaps "
                                  f"[{other.t_start_s}, {other.t_end_s}]")
        legs.append(SteeringLeg(t0, t1, motion_from_table(table, where, path)))
    default_duration = max([last_t + SETTLE_AFTER_LAST_S] + [leg.t_end_s for leg in legs])
    duration = finite(data, "duration_s", "", path, default_duration)
    if duration <= 0:
        raise ConfigError(path, "duration_s", f"expected a positive duration, got {duration}")
    return FormationSequence(name, tuple(entries), tuple(sorted(legs, key=lambda g: g.t_start_s)),
                             duration)


def load_sequence(path: str | Path) -> FormationSequence:
    """Load a sequence TOML, loading and checking every formation it names."""
    return sequence_from_dict(read_toml(path), path)


def sequences_dir() -> Path:
    """deploy/sequences/ of this checkout."""
    return Path(__file__).resolve().parent.parent / "deploy" / "sequences"
