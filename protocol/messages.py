"""Message schemas: one frozen dataclass per message, validated when built and when decoded.

Every message carries a header: `sender` ("agent/3", "sim", "gs"), `seq` (monotonic per sender
and key, >= 0) and `stamp_s` (sender's wall clock, time.time(), s). Header fields are
keyword-only: `GsHeartbeat(sender="gs", seq=7, stamp_s=time.time())`, or with a
Stamper: `GsHeartbeat(**stamper.header())`. The wire also carries SCHEMA_VERSION.

Frames and units: world ENU (m, m/s), body FLU (rad/s, m/s^2), yaw frame = world rotated by the
agent's yaw; quaternions [qw, qx, qy, qz] Hamilton, body -> world; angles in rad.
Arrays are read-only float64 numpy arrays; id lists are tuples of int.
"""

from __future__ import annotations

import itertools
import math
import re
import time
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar

import numpy as np

from protocol.errors import ProtocolError
from protocol.fields import ID, Array, Bool, Edges, Float, FloatMap, Ids, Int, Spec, Str

SCHEMA_VERSION = 7
"""2: AgentStatus carries the vehicle's mode, offboard state and counters (and the agent
loop's slipped time). 3: AgentBearings carries the agent's yaw and yaw rate (AgentYaw and the
agent/<id>/yaw key are gone: one message per agent per tick for its neighbours); AgentStatus
carries the received-sample count, the timer-fallback ticks and the control step's CPU time.
4: AgentStatus carries the solver's own summed time (solve_s), apart from the control step.
5: one sensor frame per vehicle per period: SimBearings carries the vehicle's onboard state
(VehicleStateMsg and the sim/<id>/state key are gone)."""
RETIRED_TYPES = {"VehicleStateMsg": "schema 5 carries the vehicle's state in SimBearings "
                                    "on sim/<id>/bearings"}
"""Message types of earlier schema versions -> what replaced them (for a clear error)."""
MAX_AGENTS = 64
"""At most this many bearings per message, agents per formation or mocap frame."""
MAX_TRAJECTORY = 256
MAX_EDGES = 1024
MAX_STATUS_AGES = 32
"""AgentStatus.data_ages_s's most entries (the agent publishes its first this many)."""

MODES = frozenset({"idle", "takeoff", "hover", "flying", "hold", "landing", "landed",
                   "emergency", "failsafe", "manual"})
OFFBOARD_EXITS = frozenset({"", "watchdog", "autopilot_hold", "land", "autopilot"})
COMMANDS = frozenset({"takeoff", "start", "hold", "land", "emergency_stop"})
BEARING_FRAMES = frozenset({"yaw", "body"})

STAMP = Float(0.0, 1e10)
POSITION = 1e5  # m
VELOCITY = 1e3  # m/s
RATE = 1e3  # rad/s
ACCEL = 1e4  # m/s^2
YAW = Float(-2 * math.pi, 2 * math.pi)
YAW_RATE = Float(-RATE, RATE)
COUNT = Int(0, 2**63 - 1)

_SENDER_RE = re.compile(r"[A-Za-z0-9_.\-/]{1,32}")


class _Sender(Str):
    def check(self, value: Any, where: str) -> str:
        if type(value) is str and value in _SENDERS_SEEN:
            return value
        value = super().check(value, where)
        if not _SENDER_RE.fullmatch(value):
            raise ProtocolError(f"{where}: {value!r} is not a sender name ([A-Za-z0-9_./-])")
        if len(_SENDERS_SEEN) >= _SENDERS_KEPT:  # a flood of made-up names: start over
            _SENDERS_SEEN.clear()
        _SENDERS_SEEN.add(value)
        return value


_SENDERS_SEEN: set[str] = set()
"""Sender names already checked (every sample of a stream carries the same one)."""
_SENDERS_KEPT = 1024


class _Target(Spec):
    """'all' or an agent id."""

    def check(self, value: Any, where: str) -> str | int:
        if isinstance(value, str):
            if value == "all":
                return "all"
            raise ProtocolError(f"{where}: expected 'all' or an agent id")
        return ID.check(value, where)


def _f(spec: Spec, **kwargs: Any) -> Any:
    return field(metadata={"spec": spec}, **kwargs)


def _a(spec: Array) -> Any:
    return field(metadata={"spec": spec}, repr=False)


def _empty(spec: Array) -> Any:
    """An optional 1-d array field, empty by default."""
    return field(metadata={"spec": spec}, repr=False, default_factory=_empty_values)


def _empty_values() -> np.ndarray:
    return EMPTY_VALUES


EMPTY_VALUES = np.zeros(0)
EMPTY_VALUES.setflags(write=False)


NO_ROWS = np.zeros((0, 3))
"""An empty (None, 3) array field's default (no detections)."""
NO_ROWS.setflags(write=False)


def _no_rows() -> np.ndarray:
    return NO_ROWS


def _rows(spec: Array) -> Any:
    return field(metadata={"spec": spec}, repr=False, default_factory=_no_rows)


_M = TypeVar("_M", bound="Message")
MESSAGE_TYPES: dict[str, type[Message]] = {}
"""Type tag (the class name) -> class."""


@dataclass(frozen=True, eq=False)
class Message:
    """Base of every message: the header, and validation in __post_init__."""

    # field() itself, not _f(): type checkers see kw_only only on a direct field() call
    sender: str = field(metadata={"spec": _Sender(32, min_len=1)}, kw_only=True)
    seq: int = field(metadata={"spec": COUNT}, kw_only=True)
    stamp_s: float = field(metadata={"spec": STAMP}, kw_only=True)

    schema_version: ClassVar[int] = SCHEMA_VERSION
    _specs: ClassVar[tuple[tuple[str, Spec], ...]] = ()
    _names: ClassVar[frozenset[str]] = frozenset()
    _plan: ClassVar[tuple[tuple[str, Spec, str], ...]] = ()
    _check_plan: ClassVar[tuple[tuple[str, Spec, str], ...]] = ()
    _defaults: ClassVar[dict[str, tuple[Any, Any]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        MESSAGE_TYPES[cls.__name__] = cls

    @classmethod
    def field_specs(cls) -> tuple[tuple[str, Spec], ...]:
        """(name, validator) of every field, header first, in wire order."""
        if not cls.__dict__.get("_specs"):
            cls._specs = tuple((f.name, f.metadata["spec"]) for f in fields(cls))
        return cls._specs

    @classmethod
    def field_names(cls) -> frozenset[str]:
        """The names of field_specs()."""
        if not cls.__dict__.get("_names"):
            cls._names = frozenset(name for name, _ in cls.field_specs())
        return cls._names

    @classmethod
    def decode_plan(cls) -> tuple[tuple[str, Spec, str], ...]:
        """(name, validator, where) of every field in the order the decoder checks them:
        the arrays first (the bulk of a sample, and where a hostile one hides a NaN), so a
        malformed one is refused before the rest is decoded."""
        if not cls.__dict__.get("_plan"):
            specs = cls.field_specs()
            ordered = sorted(specs, key=lambda item: not isinstance(item[1], Array))
            cls._plan = tuple((name, spec, f"{cls.__name__}.{name}") for name, spec in ordered)
        return cls._plan

    @classmethod
    def from_checked(cls, values: dict[str, Any]) -> Message:
        """The message of field values that their specs have already checked (the decoder:
        each field checked once); the cross-field checks run here."""
        msg = cls.__new__(cls)
        msg.__dict__.update(values)  # frozen: what __init__ does through object.__setattr__
        msg._validate()
        return msg

    @classmethod
    def trusted(cls: type[_M], **values: Any) -> _M:
        """The message built without its field and cross-field checks, for a sender that
        makes every value itself and whose receivers check every field anyway (decode):
        the simulator's sensor frames, the hottest message it builds. The values are only
        normalised (Spec.adopt: read-only float64 arrays, tuples, plain scalars); defaults
        are filled; an unknown or missing field is a TypeError, as for the constructor. An
        invalid value is not refused here: it goes on the wire, and each receiver counts
        and drops it (tests/test_protocol.py)."""
        unknown = values.keys() - cls.field_names()
        if unknown:
            raise TypeError(f"{cls.__name__}.trusted: unknown fields {sorted(unknown)}")
        msg = cls.__new__(cls)
        out = msg.__dict__  # frozen: what __init__ does through object.__setattr__
        for name, spec in cls.field_specs():
            out[name] = spec.adopt(values[name] if name in values else cls._default(name))
        return msg

    @classmethod
    def _default(cls, name: str) -> Any:
        """The dataclass default of a field (TypeError when it has none)."""
        if "_defaults" not in cls.__dict__:  # once per class: trusted builds are hot
            cls._defaults = {f.name: (f.default, f.default_factory) for f in fields(cls)
                             if f.default is not MISSING or f.default_factory is not MISSING}
        if name not in cls._defaults:
            raise TypeError(f"{cls.__name__}.trusted: missing field {name!r}")
        default, factory = cls._defaults[name]
        return default if default is not MISSING else factory()

    @classmethod
    def check_plan(cls) -> tuple[tuple[str, Spec, str], ...]:
        """(name, validator, where) of every field in field order: what __post_init__
        checks (the `where` strings made once per class, not per message)."""
        if not cls.__dict__.get("_check_plan"):
            cls._check_plan = tuple((name, spec, f"{cls.__name__}.{name}")
                                    for name, spec in cls.field_specs())
        return cls._check_plan

    def __post_init__(self) -> None:
        values = self.__dict__
        for name, spec, where in type(self).check_plan():
            values[name] = spec.check(values[name], where)  # frozen: as object.__setattr__
        self._validate()

    def _validate(self) -> None:
        """Cross-field checks (lengths agree, ids disjoint...)."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    __hash__ = None  # type: ignore[assignment]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and bool(np.array_equal(a, b))
    return bool(a == b)


def _lengths(msg: Message, *names: str) -> None:
    sizes = {n: len(getattr(msg, n)) for n in names}
    if len(set(sizes.values())) > 1:
        raise ProtocolError(f"{type(msg).__name__}: lengths differ {sizes}")


def _disjoint(msg: Message, a: str, b: str) -> None:
    if set(getattr(msg, a)) & set(getattr(msg, b)):
        raise ProtocolError(f"{type(msg).__name__}: {a} and {b} overlap")


class Stamper:
    """Publisher side: the header for the next message of one sender on one key."""

    def __init__(self, sender: str, clock: Any = time.time) -> None:
        self.sender = _Sender(32, min_len=1).check(sender, "Stamper.sender")
        self._seq = itertools.count()
        self._clock = clock

    def header(self) -> dict[str, Any]:
        return {"sender": self.sender, "seq": next(self._seq), "stamp_s": float(self._clock())}


# ---------------------------------------------------------------------------- agent/<id>/...

@dataclass(frozen=True, eq=False)
class AgentBearings(Message):
    """agent/<id>/bearings: what agent_id's neighbours need from it, once per control step.

    yaw_rad (ENU, wrapped; |yaw| <= 2 pi) and yaw_rate_rad_s are the agent's own yaw and yaw
    rate (relative yaw by exchanged yaws); row k of `bearings` (unit, agent_id's yaw frame)
    points to targets[k] and was measured at measured_stamp_s[k] (the stamp of the sensor
    message it came from): relative yaw from mutual bearings, the observed-bearing slots, the
    rigidity baseline. Published only once the agent has a state (it has no yaw before).
    """

    agent_id: int = _f(ID)
    yaw_rad: float = _f(YAW)
    yaw_rate_rad_s: float = _f(YAW_RATE)
    targets: tuple[int, ...] = _f(Ids(MAX_AGENTS))
    bearings: np.ndarray = _a(Array((None, 3), unit=True, max_rows=MAX_AGENTS))
    measured_stamp_s: np.ndarray = _a(Array((None,), limit=1e10, lo=0.0, max_rows=MAX_AGENTS))
    ranges_of: tuple[int, ...] = _f(Ids(MAX_AGENTS), default=())
    """Schema 6: the agents its camera detects (SimBearings.detected), with ranges_m[k] (m,
    > 0) measured at ranges_stamp_s[k]; a range is the same from both ends, so the detected
    agent may use it as its own d_hat (docs/math.md item 21). Schema 7: and the direction to
    each, ranges_directions[k] (unit, agent_id's yaw frame), so that a vehicle this camera
    sees with the receiver is placed relative to it (the relay). Empty without detections."""
    ranges_m: np.ndarray = _empty(Array((None,), limit=POSITION, max_rows=MAX_AGENTS))
    ranges_stamp_s: np.ndarray = _empty(Array((None,), limit=1e10, lo=0.0, max_rows=MAX_AGENTS))
    ranges_directions: np.ndarray = _rows(Array((None, 3), unit=True, max_rows=MAX_AGENTS))

    def _validate(self) -> None:
        _lengths(self, "targets", "bearings", "measured_stamp_s")
        if self.ranges_of or len(self.ranges_m) or len(self.ranges_stamp_s) \
                or len(self.ranges_directions):
            _lengths(self, "ranges_of", "ranges_m", "ranges_stamp_s", "ranges_directions")
            _positive(self, "ranges_m")
        if self.agent_id in self.targets or self.agent_id in self.ranges_of:
            raise ProtocolError("AgentBearings: an agent cannot measure itself")


@dataclass(frozen=True, eq=False)
class AgentStatus(Message):
    """agent/<id>/status: mode, controller health and link state.

    bearing_error and battery_fraction are -1.0 when unknown (never NaN). data_ages_s maps a
    stream name ("state", "bearing/2", "yaw/2", "shape", "plan/2", ...) to the age of its
    newest sample (s); a stream never received is left out.

    The vehicle (agent.vehicle.VehicleStatus): vehicle_mode is the autopilot's own mode
    ('offboard', 'hold', 'posctl', ...); offboard whether the agent's setpoints fly it, and if
    not, offboard_exit why ('watchdog', 'autopilot_hold', 'land', 'autopilot'); then the
    backend's counters, and the agent's CommandGate's (replaced_nonfinite, clamped); its
    real-time loop's deadline_misses (overruns) and loop_slipped_s (lag dropped). mode is
    'manual' when a pilot (or anything but the agent) has the vehicle, never 'flying' when the
    agent's setpoints do not fly it.
    """

    agent_id: int = _f(ID)
    mode: str = _f(Str(16, MODES))
    controller: str = _f(Str(32))
    solve_ms: float = _f(Float(0.0, 1e6))
    iterations: int = _f(COUNT)
    solver_status: str = _f(Str(64))
    deadline_misses: int = _f(COUNT)
    rejected_messages: int = _f(COUNT)
    dropped_messages: int = _f(COUNT)
    data_ages_s: dict[str, float] = _f(FloatMap(Float(-1e9, 1e9), MAX_STATUS_AGES))
    bearing_error: float = _f(Float(0.0, 1e6, unknown=-1.0))
    battery_fraction: float = _f(Float(0.0, 1.0, unknown=-1.0))
    link_ok: bool = _f(Bool())
    vehicle_mode: str = _f(Str(16), default="")
    offboard: bool = _f(Bool(), default=True)
    offboard_exit: str = _f(Str(16, OFFBOARD_EXITS), default="")
    vehicle_sends: int = _f(COUNT, default=0)
    replaced_nonfinite: int = _f(COUNT, default=0)
    clamped: int = _f(COUNT, default=0)
    watchdog_trips: int = _f(COUNT, default=0)
    link_losses: int = _f(COUNT, default=0)
    offboard_resumes: int = _f(COUNT, default=0)
    loop_slipped_s: float = _f(Float(0.0, 1e9), default=0.0)
    received_samples: int = _f(COUNT, default=0)
    """Samples this agent's bus accepted (decoded and valid), since it started."""
    timer_ticks: int = _f(COUNT, default=0)
    """Control steps run by the timer fallback (no new own bearing within 1.5 periods)."""
    control_cpu_s: float = _f(Float(0.0, 1e9), default=0.0)
    """CPU time (thread time) of the control steps (AgentCore.step: the solver and the
    Python around it), since the agent started; the process's other CPU is I/O."""
    solve_s: float = _f(Float(0.0, 1e9), default=0.0)
    """The solver's CPU time (thread time around BearingNmpc.solve), summed over the control
    steps since the agent started; control_cpu_s minus this is the Python around the
    solve."""


@dataclass(frozen=True, eq=False)
class AgentTrajectory(Message):
    """agent/<id>/trajectory: the NMPC's predicted positions (N,3) in the agent's yaw frame
    at the solve (m, relative to the agent), and the yaw (rad) the frame was taken at."""

    agent_id: int = _f(ID)
    positions_yaw: np.ndarray = _a(Array((None, 3), limit=POSITION, max_rows=MAX_TRAJECTORY))
    yaw_rad: float = _f(YAW)


# ---------------------------------------------------------------------------- sim/...

NO_STATE = EMPTY_VALUES
"""SimBearings' state fields when the sender has no onboard state (the mocap bridge)."""
_state = _empty


def _positive(msg: Message, name: str) -> None:
    values = getattr(msg, name)
    if len(values) and float(values.min()) <= 0.0:  # empty (not in use): nothing to look at
        raise ProtocolError(f"{type(msg).__name__}: {name} must be > 0")


@dataclass(frozen=True, eq=False)
class SimBearings(Message):
    """sim/<id>/bearings: one vehicle's sensor frame, once per control period: its emulated
    onboard bearings and, from the simulator, its onboard state (schema 5: one message per
    vehicle, it was two with sim/<id>/state).

    Bearings: all measured at measured_stamp_s. Row k (unit, in `frame`: 'yaw' or 'body')
    points to targets[k]; `missing` lists targets the sensor did not see this time
    (occluded, out of view).

    State (what the vehicle's onboard sensors report; no position: an agent never sees its
    world position, truth is on sim/mocap for the monitor only): quaternion (4,) [qw, qx,
    qy, qz] unit, body->world; rates_body (3,) rad/s FLU; velocity_world (3,) m/s ENU;
    accel_body (3,) specific force, m/s^2 FLU; armed False once the vehicle has crashed
    (the simulator's rotors stay at minimum, as PX4 disarms on a crash). All four arrays are
    empty (`has_state` False) from a sender without the onboard state: the mocap bridge (a
    real vehicle's state comes from its autopilot).
    """

    agent_id: int = _f(ID)
    targets: tuple[int, ...] = _f(Ids(MAX_AGENTS))
    bearings: np.ndarray = _a(Array((None, 3), unit=True, max_rows=MAX_AGENTS))
    frame: str = _f(Str(8, BEARING_FRAMES))
    measured_stamp_s: float = _f(STAMP)
    missing: tuple[int, ...] = _f(Ids(MAX_AGENTS))
    quaternion: np.ndarray = _state(Array((None,), unit=True, max_rows=4))
    rates_body: np.ndarray = _state(Array((None,), limit=RATE, max_rows=3))
    velocity_world: np.ndarray = _state(Array((None,), limit=VELOCITY, max_rows=3))
    accel_body: np.ndarray = _state(Array((None,), limit=ACCEL, max_rows=3))
    armed: bool = _f(Bool(), default=True)
    detected: tuple[int, ...] = _f(Ids(MAX_AGENTS), default=())
    """Schema 6: every vehicle its camera sees (any agent, not only `targets`), with
    detected_bearings[k] (unit, body frame) and detected_ranges_m[k] (m, > 0, from the
    vehicle's apparent size), measured at measured_stamp_s; empty unless the simulator
    runs with --camera-detections on (docs/math.md item 21)."""
    detected_bearings: np.ndarray = _rows(Array((None, 3), unit=True, max_rows=MAX_AGENTS))
    detected_ranges_m: np.ndarray = _empty(Array((None,), limit=POSITION, max_rows=MAX_AGENTS))

    @property
    def has_state(self) -> bool:
        return len(self.quaternion) == 4

    def _validate(self) -> None:
        _lengths(self, "targets", "bearings")
        if self.detected or len(self.detected_bearings) or len(self.detected_ranges_m):
            _lengths(self, "detected", "detected_bearings", "detected_ranges_m")
            _positive(self, "detected_ranges_m")
        _disjoint(self, "targets", "missing")
        if self.agent_id in self.targets or self.agent_id in self.missing \
                or self.agent_id in self.detected:
            raise ProtocolError("SimBearings: an agent cannot measure itself")
        sizes = (len(self.quaternion), len(self.rates_body), len(self.velocity_world),
                 len(self.accel_body))
        if sizes not in ((0, 0, 0, 0), (4, 3, 3, 3)):
            raise ProtocolError(f"SimBearings: state sizes {sizes}: all four empty, or "
                                "quaternion 4 and the others 3")


@dataclass(frozen=True, eq=False)
class VehicleCommand(Message):
    """sim/<id>/command: collective thrust (N, >= 0) and body rates (rad/s, FLU) for the rate
    loop. built_stamp_s: when the command was computed; source_bearing_stamp_s: stamp of the
    newest bearing it used (0.0 if none), for end-to-end latency."""

    agent_id: int = _f(ID)
    thrust_n: float = _f(Float(0.0, 1e4))
    rates_body: np.ndarray = _a(Array((3,), limit=RATE))
    built_stamp_s: float = _f(STAMP)
    source_bearing_stamp_s: float = _f(STAMP)
    setpoint_stamp_ms: int = _f(Int(0, 2**32 - 1), default=0)
    """A mavsdk agent's record of a command: the stamp its MAVLink setpoint carries from
    (time_boot_ms, simulator/setpoint_match.py); 0 on the zenoh path."""


@dataclass(frozen=True, eq=False)
class MocapFrame(Message):
    """sim/mocap: truth for monitor, report and autopilot (never agents): positions (n,3) m
    ENU and yaws (n,) rad of the visible vehicles `ids`; `missing` ids were not seen."""

    ids: tuple[int, ...] = _f(Ids(MAX_AGENTS))
    positions: np.ndarray = _a(Array((None, 3), limit=POSITION, max_rows=MAX_AGENTS))
    yaws: np.ndarray = _a(Array((None,), limit=2 * math.pi, max_rows=MAX_AGENTS))
    missing: tuple[int, ...] = _f(Ids(MAX_AGENTS))

    def _validate(self) -> None:
        _lengths(self, "ids", "positions", "yaws")
        _disjoint(self, "ids", "missing")
        if len(self.ids) + len(self.missing) > MAX_AGENTS:
            raise ProtocolError(f"MocapFrame: more than {MAX_AGENTS} vehicles")


# ---------------------------------------------------------------------------- gs/...

@dataclass(frozen=True, eq=False)
class FormationRef(Message):
    """gs/formation: the desired formation. `version` (>= 0) is the formation's revision, not
    the schema version. edges are directed (i, j) *ids* (i measures j); desired_bearings
    (E,3) unit, yaw frame of i; desired_positions (n,3) m ENU, row k for ids[k], already
    scaled; scale (> 0) is the factor applied."""

    version: int = _f(COUNT)
    name: str = _f(Str(64))
    ids: tuple[int, ...] = _f(Ids(MAX_AGENTS))
    edges: tuple[tuple[int, int], ...] = _f(Edges(MAX_EDGES))
    desired_bearings: np.ndarray = _a(Array((None, 3), unit=True, max_rows=MAX_EDGES))
    desired_positions: np.ndarray = _a(Array((None, 3), limit=POSITION, max_rows=MAX_AGENTS))
    scale: float = _f(Float(1e-6, 1e3))

    def _validate(self) -> None:
        _lengths(self, "ids", "desired_positions")
        _lengths(self, "edges", "desired_bearings")
        known = set(self.ids)
        for i, j in self.edges:
            if i not in known or j not in known:
                raise ProtocolError(f"FormationRef: edge ({i}, {j}) names an unknown id")


@dataclass(frozen=True, eq=False)
class MotionRef(Message):
    """gs/motion: the formation's trivial motion: centroid velocity (m/s, ENU), yaw rate
    (rad/s) and scale rate (m/s); and scale_m, the formation's scale now (mean pairwise
    distance, formation.trivial.formation_scale) as the ground station measures it from the
    mocap, -1 when it has no fresh mocap frame (the agents' distance estimate d_hat)."""

    velocity_world: np.ndarray = _a(Array((3,), limit=VELOCITY))
    yaw_rate_rad_s: float = _f(YAW_RATE)
    scale_rate_m_s: float = _f(Float(-VELOCITY, VELOCITY))
    scale_m: float = _f(Float(1e-3, 1e3, unknown=-1.0), default=-1.0)


@dataclass(frozen=True, eq=False)
class Command(Message):
    """gs/command: a mode command for 'all' agents or one agent id."""

    command: str = _f(Str(16, COMMANDS))
    target: str | int = _f(_Target())

    def applies_to(self, agent_id: int) -> bool:
        return self.target == "all" or self.target == agent_id


@dataclass(frozen=True, eq=False)
class GsHeartbeat(Message):
    """gs/heartbeat: the ground station is alive and its link is up (header only)."""
