"""The mavsdk latency: MAVLink setpoints matched to the agents' command records by stamp."""

from __future__ import annotations

from simulator.setpoint_match import (
    MATCH_WINDOW_MS,
    CommandRecord,
    Setpoint,
    SetpointMatcher,
)


def record(stamp_ms: int) -> CommandRecord:
    return CommandRecord(stamp_ms, built_s=stamp_ms / 1e3, source_bearing_s=0.0)


def test_a_setpoint_matches_the_record_it_was_sent_for_in_either_order() -> None:
    matcher = SetpointMatcher()
    assert matcher.on_record(0, record(1000)) is None
    match = matcher.on_setpoint(0, Setpoint(1002, received_s=1.01))
    assert match is not None and match.record.stamp_ms == 1000 and match.received_s == 1.01
    assert matcher.on_setpoint(1, Setpoint(2001, received_s=2.0)) is None  # record later
    match = matcher.on_record(1, record(2000))
    assert match is not None and match.received_s == 2.0


def test_equal_rates_do_not_matter_only_stamps_do() -> None:
    """Two identical commands 20 ms apart, and MAVSDK re-sending the last one every 50 ms:
    each command matches its own first transmission, re-sends match nothing."""
    matcher = SetpointMatcher()
    for stamp in (1000, 1020):
        matcher.on_record(0, record(stamp))
    first, second = matcher.on_setpoint(0, Setpoint(1001, 1.0)), \
        matcher.on_setpoint(0, Setpoint(1021, 1.1))
    assert first is not None and first.record.stamp_ms == 1000
    assert second is not None and second.record.stamp_ms == 1020
    assert matcher.on_setpoint(0, Setpoint(1071, 1.2)) is None  # a re-send
    assert matcher.on_setpoint(0, Setpoint(1020 + MATCH_WINDOW_MS, 1.3)) is None


def test_stamps_wrap_like_time_boot_ms() -> None:
    matcher = SetpointMatcher()
    matcher.on_record(0, record(2**32 - 3))
    assert matcher.on_setpoint(0, Setpoint(2, 1.0)) is not None
