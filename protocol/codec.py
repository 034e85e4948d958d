"""Wire encoding: one msgpack map per message, validated completely at decode.

    {"v": SCHEMA_VERSION, "type": "<class name>", "sender": str, "seq": int, "stamp_s": float,
     <field>: <value>, ...}

Arrays are {"shape": [...], "data": <bin, little-endian float64>}; id tuples are lists; edges
are lists of [i, j]. Any failure in decode raises ProtocolError and nothing else.
"""

from __future__ import annotations

from typing import Any, TypeVar, overload

import msgpack

from protocol.errors import ProtocolError
from protocol.messages import MESSAGE_TYPES, RETIRED_TYPES, SCHEMA_VERSION, Message

MAX_PAYLOAD = 64 * 1024
"""Bytes; larger payloads are rejected before unpacking (and refused by encode)."""

M = TypeVar("M", bound=Message)
_ENVELOPE = frozenset({"v", "type"})
_VERSION_HINT = {4: "schema 4 sent a vehicle's state and bearings as two messages "
                    "(VehicleStateMsg on sim/<id>/state, SimBearings); schema 5 sends one "
                    "SimBearings with the state",
                5: "schema 5 had no camera detections (SimBearings.detected*, "
                   "AgentBearings.ranges*); schema 6 adds them, empty unless in use",
                6: "schema 6 shared an agent's camera ranges without their directions; "
                   "schema 7 adds AgentBearings.ranges_directions (the relay of what a "
                   "third camera sees)"}


def encode(msg: Message) -> bytes:
    """The msgpack payload of a (validated-at-construction) message."""
    if not isinstance(msg, Message):
        raise ProtocolError(f"encode: not a message: {type(msg).__name__}")
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "type": type(msg).__name__}
    for name, spec in type(msg).field_specs():
        body[name] = spec.to_wire(getattr(msg, name))
    payload = msgpack.packb(body, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"encode: {len(payload)} bytes, above {MAX_PAYLOAD}")
    return payload


def peek_header(payload: Any) -> tuple[str, int, float] | None:
    """(sender, seq, stamp_s) of a payload whose header is well formed, else None (decode
    then says what is wrong). Unpacks only: nothing else of the message is checked."""
    try:
        raw = unpack(payload)
    except ProtocolError:
        return None
    return header_of(raw)


def header_of(raw: Any) -> tuple[str, int, float] | None:
    """peek_header's answer from an already unpacked payload (unpack)."""
    try:
        sender, seq, stamp = raw["sender"], raw["seq"], raw["stamp_s"]
    except Exception:  # noqa: BLE001 - anything malformed is decode's to report
        return None
    if (not isinstance(sender, str) or type(seq) is not int
            or not isinstance(stamp, float | int) or isinstance(stamp, bool)):
        return None
    return sender, seq, float(stamp)


def unpack(payload: Any) -> Any:
    """The msgpack object in a payload (bytes-like, at most MAX_PAYLOAD), not yet checked to
    be a message: decode_unpacked does that. Raises ProtocolError."""
    if type(payload) is not bytes and not isinstance(payload, bytes | bytearray | memoryview):
        raise ProtocolError(f"decode: payload is {type(payload).__name__}, not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"decode: {len(payload)} bytes, above {MAX_PAYLOAD}")
    try:
        return msgpack.unpackb(payload if type(payload) is bytes else bytes(payload),
                               raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:
        raise ProtocolError(f"decode: not msgpack ({type(exc).__name__})") from None


@overload
def decode(payload: Any, expected_type: type[M]) -> M: ...
@overload
def decode(payload: Any, expected_type: None = None) -> Message: ...
def decode(payload: Any, expected_type: type[Message] | None = None) -> Message:
    """The message in `payload` (bytes-like), checked to be `expected_type` if given."""
    return decode_unpacked(unpack(payload), expected_type)


@overload
def decode_unpacked(raw: Any, expected_type: type[M]) -> M: ...
@overload
def decode_unpacked(raw: Any, expected_type: None = None) -> Message: ...
def decode_unpacked(raw: Any, expected_type: type[Message] | None = None) -> Message:
    """decode() from the unpacked payload (unpack): a receiver that peeked at the header
    unpacks once."""
    try:
        return _decode(raw, expected_type)
    except ProtocolError:
        raise
    except Exception as exc:  # defensive: nothing but ProtocolError ever escapes
        raise ProtocolError(f"decode: {type(exc).__name__}: {str(exc)[:100]}") from None


def _decode(raw: Any, expected_type: type[Message] | None) -> Message:
    if not isinstance(raw, dict):
        raise ProtocolError(f"decode: top level is {type(raw).__name__}, not a map")
    version = raw.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError("decode: missing or non-integer schema version 'v'")
    if version != SCHEMA_VERSION:
        raise ProtocolError(f"decode: schema version {version}, this build speaks "
                            f"{SCHEMA_VERSION} (the sender runs another release: "
                            f"{_VERSION_HINT.get(version, 'update both')})")
    tag = raw.get("type")
    cls = MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        retired = RETIRED_TYPES.get(tag) if isinstance(tag, str) else None
        if retired:
            raise ProtocolError(f"decode: {tag} is retired: {retired}")
        raise ProtocolError(f"decode: unknown message type {str(tag)[:40]!r}")
    if expected_type is not None and cls is not expected_type:
        raise ProtocolError(f"decode: got {tag}, expected {expected_type.__name__}")
    # the arrays first, straight from the map: a hostile sample (a NaN among the values) is
    # refused before the rest of it is looked at; each field is checked once, by its spec
    # (protocol/fields.py), in decode_plan's order
    try:
        values = {name: spec.decode(raw[name], where) for name, spec, where in cls.decode_plan()}
    except KeyError:
        values = {}
    names = cls.field_names()
    if len(raw) != len(names) + 2 or len(values) != len(names):
        missing = names - raw.keys()
        if missing:
            raise ProtocolError(f"decode: {tag} lacks {sorted(missing)}")
        unknown = raw.keys() - names - _ENVELOPE
        raise ProtocolError(f"decode: {tag} has unknown fields {sorted(map(str, unknown))[:5]}")
    return cls.from_checked(values)
