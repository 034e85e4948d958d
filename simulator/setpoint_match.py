"""The mavsdk path's latency: each MAVLink setpoint matched to the agent's record of it.

A mavsdk agent publishes a record of every command on sim/<id>/command (VehicleCommand with
setpoint_stamp_ms); the command itself reaches the endpoint as SET_ATTITUDE_TARGET. MAVSDK
stamps that message's time_boot_ms with the companion computer's CLOCK_MONOTONIC in ms, and
the backend reads the same clock just before the call (agent/vehicle_mavsdk.py), so the first
transmission of a command has time_boot_ms in [stamp, stamp + MATCH_WINDOW_MS). MAVSDK's
re-sends of the same setpoint (every 50 ms) carry later stamps and match nothing. Either side
may arrive first (the record crosses Zenoh, the setpoint the MAVLink link).
"""

from __future__ import annotations

from dataclasses import dataclass

MATCH_WINDOW_MS = 15
"""Below the 20 ms control period: a setpoint cannot match the next command's record."""
KEEP = 20
"""Unmatched records and setpoints kept per vehicle."""
_WRAP = 2**32  # time_boot_ms is a uint32


@dataclass(frozen=True)
class CommandRecord:
    stamp_ms: int
    """VehicleCommand.setpoint_stamp_ms."""
    built_s: float
    source_bearing_s: float


@dataclass(frozen=True)
class Setpoint:
    time_boot_ms: int
    received_s: float
    """time.time() at receipt."""


@dataclass(frozen=True)
class Match:
    record: CommandRecord
    received_s: float


def matches(record: CommandRecord, setpoint: Setpoint) -> bool:
    return (setpoint.time_boot_ms - record.stamp_ms) % _WRAP < MATCH_WINDOW_MS


class SetpointMatcher:
    """Pairs records and setpoints of every vehicle (index); each is used at most once."""

    def __init__(self) -> None:
        self._records: dict[int, list[CommandRecord]] = {}
        self._setpoints: dict[int, list[Setpoint]] = {}

    def on_record(self, index: int, record: CommandRecord) -> Match | None:
        setpoints = self._setpoints.setdefault(index, [])
        for k, setpoint in enumerate(setpoints):
            if matches(record, setpoint):
                del setpoints[:k + 1]
                return Match(record, setpoint.received_s)
        _keep_last(self._records.setdefault(index, []), record)
        return None

    def on_setpoint(self, index: int, setpoint: Setpoint) -> Match | None:
        records = self._records.setdefault(index, [])
        for k in range(len(records) - 1, -1, -1):
            if matches(records[k], setpoint):
                record = records[k]
                del records[:k + 1]
                return Match(record, setpoint.received_s)
        _keep_last(self._setpoints.setdefault(index, []), setpoint)
        return None


def _keep_last(items: list, item: object) -> None:
    items.append(item)
    del items[:-KEEP]
