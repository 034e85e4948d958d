"""Property tests: every decoder returns a valid message or raises ProtocolError, never else."""

from __future__ import annotations

import math

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import (
    MAX_PAYLOAD,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    AgentBearings,
    GsHeartbeat,
    Message,
    ProtocolError,
    SequenceTracker,
    decode,
    encode,
)
from tests.test_protocol import SAMPLES

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TYPES = [None, *MESSAGE_TYPES.values()]
samples = st.sampled_from(SAMPLES)
expected = st.sampled_from(TYPES)


def decodes_or_rejects(payload: object, expected_type: type[Message] | None) -> Message | None:
    """The property: a valid message of the expected type, or ProtocolError; nothing else."""
    try:
        msg = decode(payload, expected_type)
    except ProtocolError:
        return None
    assert isinstance(msg, Message)
    assert expected_type is None or type(msg) is expected_type
    assert decode(encode(msg)) == msg  # what was accepted is valid and re-encodes
    return msg


def rejects(payload: bytes) -> None:
    try:
        decode(payload)
    except ProtocolError:
        return
    raise AssertionError("accepted an invalid payload")


wire_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=80)
    | st.binary(max_size=80),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner,
                                                                  max_size=6),
    max_leaves=20,
)


def wire(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


@FUZZ
@given(st.binary(max_size=512), expected)
def test_random_bytes(payload, expected_type):
    decodes_or_rejects(payload, expected_type)


@FUZZ
@given(samples, st.data())
def test_truncated_payloads(msg, data):
    payload = encode(msg)
    cut = data.draw(st.integers(0, len(payload) - 1))
    decodes_or_rejects(payload[:cut], type(msg))


@FUZZ
@given(samples, st.data())
def test_byte_flips(msg, data):
    payload = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
    decodes_or_rejects(bytes(payload), data.draw(expected))


@settings(max_examples=20, deadline=None)
@given(samples, st.integers(1, 4 * MAX_PAYLOAD))
def test_oversized_payloads(msg, extra):
    rejects(encode(msg) + b"\x00" * extra)  # oversized, or trailing bytes after the map
    raw = wire(msg)
    raw["sender"] = "x" * (32 + min(extra, MAX_PAYLOAD))
    rejects(msgpack.packb(raw, use_bin_type=True))
    raw["sender"] = "agent/3"
    raw["pad"] = b"\x00" * extra
    rejects(msgpack.packb(raw, use_bin_type=True))


@FUZZ
@given(samples, st.data(), wire_values, expected)
def test_wrong_types_in_any_field(msg, data, value, expected_type):
    raw = wire(msg)
    field = data.draw(st.sampled_from(sorted(raw)))
    if isinstance(raw[field], dict) and data.draw(st.booleans()):  # an array's shape or data
        raw[field][data.draw(st.sampled_from(["shape", "data", "other"]))] = value
    else:
        raw[field] = value
    decodes_or_rejects(msgpack.packb(raw, use_bin_type=True), expected_type)


@FUZZ
@given(samples, st.data(), wire_values)
def test_nested_garbage_and_extra_fields(msg, data, value):
    raw = wire(msg)
    raw[data.draw(st.text(max_size=10))] = value
    payload = msgpack.packb(raw, use_bin_type=True)
    decodes_or_rejects(payload, None)
    nested = msgpack.packb(data.draw(wire_values), use_bin_type=True)
    decodes_or_rejects(nested, None)


def array_fields(msg: Message) -> list[str]:
    return [k for k, v in wire(msg).items() if isinstance(v, dict) and "data" in v
            and len(v["data"]) > 0]


with_arrays = st.sampled_from([m for m in SAMPLES if array_fields(m)])


@FUZZ
@given(with_arrays, st.data(), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nan_or_inf_anywhere_is_rejected(msg, data, bad):
    raw = wire(msg)
    name = data.draw(st.sampled_from(array_fields(msg)))
    arr = np.frombuffer(raw[name]["data"], "<f8").copy()
    arr[data.draw(st.integers(0, arr.size - 1))] = bad
    raw[name]["data"] = arr.tobytes()
    rejects(msgpack.packb(raw, use_bin_type=True))


@FUZZ
@given(samples, st.data(), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nan_or_inf_in_scalars_is_rejected(msg, data, bad):
    raw = wire(msg)
    floats = [k for k, v in raw.items() if isinstance(v, float)]
    raw[data.draw(st.sampled_from(floats))] = bad
    rejects(msgpack.packb(raw, use_bin_type=True))


@FUZZ
@given(st.sampled_from([m for m in SAMPLES if "bearings" in array_fields(m)
                        or "quaternion" in array_fields(m)]),
       st.data(), st.floats(0.0, 10.0).filter(lambda f: abs(f - 1.0) > 2e-3))
def test_non_unit_bearings_and_quaternions_are_rejected(msg, data, factor):
    raw = wire(msg)
    name = "bearings" if "bearings" in raw else "quaternion"
    arr = np.frombuffer(raw[name]["data"], "<f8").reshape(raw[name]["shape"]).copy()
    arr.reshape(-1, arr.shape[-1])[data.draw(st.integers(0, arr.size // arr.shape[-1] - 1))] *= (
        factor)
    raw[name]["data"] = arr.tobytes()
    rejects(msgpack.packb(raw, use_bin_type=True))


@FUZZ
@given(samples, st.integers(-(2**63), 2**64 - 1).filter(lambda v: v != SCHEMA_VERSION))
def test_old_and_future_versions_are_rejected(msg, version):
    raw = wire(msg)
    raw["v"] = version
    rejects(msgpack.packb(raw, use_bin_type=True))


@FUZZ
@given(samples, st.integers(-(2**63), 2**64 - 1))
def test_any_int_in_the_seq_field(msg, seq):
    raw = wire(msg)
    raw["seq"] = seq
    got = decodes_or_rejects(msgpack.packb(raw, use_bin_type=True), type(msg))
    assert (got is not None) == (0 <= seq < 2**63)


unit_rows = st.lists(st.tuples(*[st.floats(-1, 1)] * 3).filter(
    lambda v: np.linalg.norm(v) > 0.1), max_size=8)


@FUZZ
@given(unit_rows, st.floats(-2 * math.pi, 2 * math.pi), st.floats(-10, 10),
       st.integers(0, 2**63 - 1), st.floats(0, 1e10))
def test_generated_valid_messages_round_trip(rows, yaw, rate, seq, stamp):
    header = {"sender": "agent/1000", "seq": seq, "stamp_s": stamp}
    bearings = np.array([np.array(r) / np.linalg.norm(r) for r in rows]).reshape(-1, 3)
    msg = AgentBearings(1000, yaw, rate, tuple(range(len(rows))), bearings,
                        [stamp] * len(rows), **header)
    assert decode(encode(msg), AgentBearings) == msg


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["k1", "k2"]), st.sampled_from(["agent/1", "gs"]),
                          st.integers(0, 20), st.floats(0.0, 5.0)), max_size=40))
def test_sequence_tracker_never_accepts_a_replay(events):
    tracker = SequenceTracker(restart_after_s=1.0)
    last: dict[tuple[str, str], tuple[int, float]] = {}
    for key, sender, seq, stamp in events:
        msg = GsHeartbeat(sender=sender, seq=seq, stamp_s=1e9 + stamp)
        ok = tracker.accept(key, msg)
        prev = last.get((key, sender))
        if ok:
            if prev is not None and seq <= prev[0]:
                assert msg.stamp_s > prev[1] + 1.0  # only a restart may go back
            last[(key, sender)] = (seq, msg.stamp_s)
        else:
            assert prev is not None
        try:
            tracker.check(key, msg)
        except ProtocolError:
            pass
    assert tracker.accepted + tracker.rejected == 2 * len(events)
