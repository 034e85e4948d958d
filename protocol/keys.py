"""The Zenoh key space, one prefix per swarm, and the table of who publishes what.

    formation/<swarm>/agent/<id>/{bearings,status,trajectory,alive}
    formation/<swarm>/sim/<id>/{bearings,state,command}
    formation/<swarm>/sim/{mocap,alive}
    formation/<swarm>/gs/{formation,motion,command,heartbeat,alive}

`*/alive` keys are liveliness tokens (no payload). QoS is given as plain enums; the runtime
maps them to zenoh's CongestionControl / Priority.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from enum import StrEnum

from protocol import messages as m
from protocol.errors import ProtocolError
from protocol.fields import MAX_ID

ROOT = "formation"
_SWARM_RE = re.compile(r"[A-Za-z0-9_\-]{1,32}")
_ID_RE = re.compile(r"0|[1-9][0-9]{0,3}")


class Kind(StrEnum):
    """A key's kind: its path below the swarm prefix, with <id> removed."""

    AGENT_BEARINGS = "agent/bearings"
    AGENT_STATUS = "agent/status"
    AGENT_TRAJECTORY = "agent/trajectory"
    AGENT_ALIVE = "agent/alive"
    SIM_BEARINGS = "sim/bearings"
    SIM_COMMAND = "sim/command"
    SIM_MOCAP = "sim/mocap"
    SIM_ALIVE = "sim/alive"
    GS_FORMATION = "gs/formation"
    GS_MOTION = "gs/motion"
    GS_COMMAND = "gs/command"
    GS_HEARTBEAT = "gs/heartbeat"
    GS_ALIVE = "gs/alive"

    @property
    def per_agent(self) -> bool:
        """True if the key has an <id> segment."""
        return self in _PER_AGENT


_PER_AGENT = frozenset({Kind.AGENT_BEARINGS, Kind.AGENT_STATUS,
                        Kind.AGENT_TRAJECTORY, Kind.AGENT_ALIVE, Kind.SIM_BEARINGS,
                        Kind.SIM_COMMAND})


class Congestion(StrEnum):
    BLOCK = "block"  # never dropped: commands, references
    DROP = "drop"  # latest wins: telemetry


class Priority(StrEnum):
    """Zenoh's priorities, highest first."""

    REAL_TIME = "real_time"
    INTERACTIVE_HIGH = "interactive_high"
    INTERACTIVE_LOW = "interactive_low"
    DATA_HIGH = "data_high"
    DATA = "data"
    DATA_LOW = "data_low"
    BACKGROUND = "background"


@dataclass(frozen=True)
class QoS:
    congestion: Congestion
    priority: Priority
    express: bool = False
    """Send at once, without batching."""


@dataclass(frozen=True)
class KeySpec:
    kind: Kind
    publisher: str
    subscribers: tuple[str, ...]
    rate_hz: float | None
    """Nominal rate; None = on event (liveliness tokens, commands)."""
    schema: type[m.Message] | None
    """None for liveliness tokens."""
    qos: QoS
    note: str = ""


_CMD = QoS(Congestion.BLOCK, Priority.REAL_TIME, express=True)
_REF = QoS(Congestion.BLOCK, Priority.INTERACTIVE_HIGH)
_CTRL = QoS(Congestion.DROP, Priority.DATA_HIGH, express=True)
_TELEMETRY = QoS(Congestion.DROP, Priority.DATA)
_BULK = QoS(Congestion.DROP, Priority.DATA_LOW)
_TOKEN = QoS(Congestion.BLOCK, Priority.INTERACTIVE_HIGH)

KEY_TABLE: dict[Kind, KeySpec] = {s.kind: s for s in (
    KeySpec(Kind.AGENT_BEARINGS, "agent <id>", ("agents (neighbours)", "gs monitor"), 50.0,
            m.AgentBearings, _CTRL, "yaw, yaw rate and bearings, one per control step; "
            "each agent subscribes to its neighbours' keys only"),
    KeySpec(Kind.AGENT_STATUS, "agent <id>", ("gs monitor", "gs recorder"), 5.0,
            m.AgentStatus, _TELEMETRY),
    KeySpec(Kind.AGENT_TRAJECTORY, "agent <id>", ("gs monitor", "gs recorder"), 10.0,
            m.AgentTrajectory, _BULK),
    KeySpec(Kind.AGENT_ALIVE, "agent <id>", ("gs", "agents", "sim"), None, None, _TOKEN,
            "liveliness token"),
    KeySpec(Kind.SIM_BEARINGS, "sim", ("agent <id>",), 50.0, m.SimBearings, _CTRL,
            "the vehicle's sensor frame at the control rate: emulated onboard bearings and "
            "(from the simulator) its onboard state, for the 'zenoh' backend; each one "
            "triggers a control step"),
    KeySpec(Kind.SIM_COMMAND, "agent <id>", ("sim",), 50.0, m.VehicleCommand, _CMD,
            "thrust + rates, 'zenoh' vehicle backend; with 'mavsdk' a record of each "
            "command (latency, monitor, recorder)"),
    KeySpec(Kind.SIM_MOCAP, "sim", ("gs monitor", "gs report", "gs autopilot"), 30.0,
            m.MocapFrame, _TELEMETRY, "truth; never for agents"),
    KeySpec(Kind.SIM_ALIVE, "sim", ("agents", "gs"), None, None, _TOKEN, "liveliness token"),
    KeySpec(Kind.GS_FORMATION, "gs", ("agents", "sim"), 1.0, m.FormationRef, _REF,
            "on change, and republished at 1 Hz for late joiners"),
    KeySpec(Kind.GS_MOTION, "gs", ("agents",), 20.0, m.MotionRef, _REF),
    KeySpec(Kind.GS_COMMAND, "gs", ("agents",), None, m.Command, _CMD,
            "on event; emergency_stop included"),
    KeySpec(Kind.GS_HEARTBEAT, "gs", ("agents",), 5.0, m.GsHeartbeat, _REF,
            "agents fail safe when it stops"),
    KeySpec(Kind.GS_ALIVE, "gs", ("agents",), None, None, _TOKEN, "liveliness token"),
)}


def check_swarm(swarm: str) -> str:
    """A swarm name is 1-32 of [A-Za-z0-9_-] (no key-expression characters)."""
    if not isinstance(swarm, str) or not _SWARM_RE.fullmatch(swarm):
        raise ProtocolError(f"bad swarm name {str(swarm)[:40]!r}")
    return swarm


def _check_id(agent_id: int) -> int:
    if isinstance(agent_id, bool) or not isinstance(agent_id, int) or not 0 <= agent_id <= MAX_ID:
        raise ProtocolError(f"bad agent id {agent_id!r} (0..{MAX_ID})")
    return agent_id


def _kind(kind: Kind | str) -> Kind:
    try:
        return Kind(kind)
    except ValueError:
        raise ProtocolError(f"unknown key kind {str(kind)[:40]!r}") from None


def key(swarm: str, kind: Kind, agent_id: int | None = None) -> str:
    """The key of `kind`; agent_id is required exactly for per-agent kinds."""
    kind = _kind(kind)
    group, leaf = kind.value.split("/")
    base = f"{ROOT}/{check_swarm(swarm)}/{group}"
    if kind.per_agent:
        if agent_id is None:
            raise ProtocolError(f"{kind} needs an agent id")
        return f"{base}/{_check_id(agent_id)}/{leaf}"
    if agent_id is not None:
        raise ProtocolError(f"{kind} takes no agent id")
    return f"{base}/{leaf}"


def expr(swarm: str, kind: Kind) -> str:
    """Key expression for `kind` over every agent id (e.g. formation/s/agent/*/bearings)."""
    kind = _kind(kind)
    group, leaf = kind.value.split("/")
    mid = "/*" if kind.per_agent else ""
    return f"{ROOT}/{check_swarm(swarm)}/{group}{mid}/{leaf}"


def agent_expr(swarm: str, agent_id: int) -> str:
    """Every key of one agent: formation/<swarm>/agent/<id>/**."""
    return f"{ROOT}/{check_swarm(swarm)}/agent/{_check_id(agent_id)}/**"


def swarm_expr(swarm: str) -> str:
    """Every key of a swarm: formation/<swarm>/**."""
    return f"{ROOT}/{check_swarm(swarm)}/**"


def parse_key(key_str: str, swarm: str | None = None) -> tuple[Kind, int | None]:
    """(kind, agent id or None) of a concrete key; if swarm is given the key must be in it."""
    parts = key_str.split("/") if isinstance(key_str, str) else []
    if len(parts) not in (4, 5) or parts[0] != ROOT:
        raise ProtocolError(f"not a formation key: {str(key_str)[:80]!r}")
    check_swarm(parts[1])
    if swarm is not None and parts[1] != swarm:
        raise ProtocolError(f"key {key_str!r} is not in swarm {swarm!r}")
    agent_id: int | None = None
    if len(parts) == 5:
        if not _ID_RE.fullmatch(parts[3]):
            raise ProtocolError(f"bad agent id in key {key_str!r}")
        agent_id = _check_id(int(parts[3]))
    try:
        kind = Kind(f"{parts[2]}/{parts[-1]}")
    except ValueError:
        raise ProtocolError(f"unknown key kind in {key_str!r}") from None
    if kind.per_agent != (agent_id is not None):
        raise ProtocolError(f"key {key_str!r}: {kind} {'needs' if kind.per_agent else 'takes no'}"
                            " agent id")
    return kind, agent_id


@functools.lru_cache(maxsize=1024)
def agent_id_in_key(key_str: str, swarm: str | None = None) -> int:
    """The agent id of a per-agent key (parse_key); a key without one is a ProtocolError.
    Cached: a receiver asks it of the same few keys at every sample."""
    kind, agent_id = parse_key(key_str, swarm)
    if agent_id is None:
        raise ProtocolError(f"key {key_str!r}: {kind} has no agent id")
    return agent_id


def agent_bearings(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.AGENT_BEARINGS, agent_id)


def agent_status(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.AGENT_STATUS, agent_id)


def agent_trajectory(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.AGENT_TRAJECTORY, agent_id)


def agent_alive(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.AGENT_ALIVE, agent_id)


def sim_bearings(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.SIM_BEARINGS, agent_id)


def sim_command(swarm: str, agent_id: int) -> str:
    return key(swarm, Kind.SIM_COMMAND, agent_id)


def sim_mocap(swarm: str) -> str:
    return key(swarm, Kind.SIM_MOCAP)


def sim_alive(swarm: str) -> str:
    return key(swarm, Kind.SIM_ALIVE)


def gs_formation(swarm: str) -> str:
    return key(swarm, Kind.GS_FORMATION)


def gs_motion(swarm: str) -> str:
    return key(swarm, Kind.GS_MOTION)


def gs_command(swarm: str) -> str:
    return key(swarm, Kind.GS_COMMAND)


def gs_heartbeat(swarm: str) -> str:
    return key(swarm, Kind.GS_HEARTBEAT)


def gs_alive(swarm: str) -> str:
    return key(swarm, Kind.GS_ALIVE)


def schema_for(kind: Kind) -> type[m.Message] | None:
    """The message class published on `kind` (None for liveliness tokens)."""
    return KEY_TABLE[_kind(kind)].schema


def qos_for(kind: Kind) -> QoS:
    return KEY_TABLE[_kind(kind)].qos
