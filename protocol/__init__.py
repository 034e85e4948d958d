"""protocol: the Zenoh key space and msgpack message schemas, validated at decode.

Depends on msgpack, numpy and the standard library only. See docs/protocol.md.
"""

from protocol.codec import MAX_PAYLOAD, decode, encode
from protocol.errors import ProtocolError
from protocol.fields import MAX_ID, UNIT_TOL
from protocol.keys import KEY_TABLE, Congestion, KeySpec, Kind, Priority, QoS, parse_key
from protocol.messages import (
    BEARING_FRAMES,
    COMMANDS,
    MAX_AGENTS,
    MESSAGE_TYPES,
    MODES,
    SCHEMA_VERSION,
    AgentBearings,
    AgentStatus,
    AgentTrajectory,
    Command,
    FormationRef,
    GsHeartbeat,
    Message,
    MocapFrame,
    MotionRef,
    SimBearings,
    Stamper,
    VehicleCommand,
)
from protocol.receive import RateLimitedLog, RejectCounter, SequenceTracker, receive

__all__ = [
    "BEARING_FRAMES", "COMMANDS", "KEY_TABLE", "MAX_AGENTS", "MAX_ID", "MAX_PAYLOAD",
    "MESSAGE_TYPES", "MODES", "SCHEMA_VERSION", "UNIT_TOL",
    "AgentBearings", "AgentStatus", "AgentTrajectory", "Command", "Congestion",
    "FormationRef", "GsHeartbeat", "KeySpec", "Kind", "Message", "MocapFrame", "MotionRef",
    "Priority", "ProtocolError", "QoS", "RateLimitedLog", "RejectCounter", "SequenceTracker",
    "SimBearings", "Stamper", "VehicleCommand",
    "decode", "encode", "parse_key", "receive",
]
