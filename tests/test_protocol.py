"""protocol/: keys, message round trips, validation at decode, sequence tracking, rejections."""

from __future__ import annotations

import ast
import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from protocol import (
    KEY_TABLE,
    MAX_PAYLOAD,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    AgentBearings,
    AgentStatus,
    AgentTrajectory,
    Command,
    Congestion,
    FormationRef,
    GsHeartbeat,
    Kind,
    Message,
    MocapFrame,
    MotionRef,
    ProtocolError,
    RateLimitedLog,
    RejectCounter,
    SequenceTracker,
    SimBearings,
    Stamper,
    VehicleCommand,
    decode,
    encode,
    keys,
    parse_key,
    receive,
)
from protocol.codec import peek_header
from protocol.fields import Array

T0 = 1.7e9
REPO = Path(__file__).resolve().parent.parent


def hdr(sender: str = "agent/3", seq: int = 0, stamp_s: float = T0) -> dict:
    return {"sender": sender, "seq": seq, "stamp_s": stamp_s}


def unit(*v: float) -> np.ndarray:
    a = np.array(v, float)
    return a / np.linalg.norm(a)


SAMPLES: list[Message] = [
    AgentBearings(3, 0.3, -0.1, (1, 2), np.stack([unit(1, 0, 0), unit(0, 1, 1)]),
                  [T0 - 0.02, T0 - 0.01], **hdr()),
    AgentStatus(3, "flying", "nmpc", 4.2, 12, "Solve_Succeeded", 1, 2, 3,
                {"state": 0.01, "bearings": 0.03}, 0.12, -1.0, True, **hdr()),
    AgentTrajectory(3, np.linspace(0, 1, 30).reshape(10, 3), 0.3, **hdr()),
    SimBearings(3, (1,), unit(1, 1, 0)[None], "yaw", T0, (2,), unit(1, 0, 0, 0.1),
                [0.1, 0.2, 0.3], [1.0, 0, 0], [0, 0, 9.81], **hdr("sim")),
    SimBearings(3, (1,), unit(1, 1, 0)[None], "body", T0, (2,), unit(1, 0, 0, 0.1),
                [0.1, 0.2, 0.3], [1.0, 0, 0], [0, 0, 9.81], True, (1, 5),
                np.stack([unit(1, 1, 0), unit(1, -0.2, 0.1)]), [1.3, 4.0], **hdr("sim")),
    AgentBearings(3, 0.3, -0.1, (1,), unit(1, 0, 0)[None], [T0 - 0.02], (1, 5), [1.3, 4.0],
                  [T0 - 0.02, T0 - 0.02], np.stack([unit(1, 0, 0), unit(1, 0.5, 0)]), **hdr()),
    VehicleCommand(3, 14.7, [0.0, 0.1, -0.2], T0, T0 - 0.02, **hdr()),
    MocapFrame((0, 1), [[0, 0, 1.5], [1, 0, 1.5]], [0.0, 1.0], (2,), **hdr("sim")),
    FormationRef(2, "triangle", (0, 1, 2), ((0, 1), (1, 2), (2, 0)),
                 np.stack([unit(1, 0, 0), unit(-1, 1, 0), unit(0, -1, 0)]),
                 [[0, 0, 1.5], [1, 0, 1.5], [0, 1, 1.5]], 1.0, **hdr("gs")),
    MotionRef([0.5, 0.0, 0.0], 0.1, 0.0, **hdr("gs")),
    Command("emergency_stop", "all", **hdr("gs")),
    Command("takeoff", 3, **hdr("gs")),
    GsHeartbeat(**hdr("gs")),
]


def wire(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def repack(raw: dict) -> bytes:
    return msgpack.packb(raw, use_bin_type=True)


# ---------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips_exactly(msg):
    back = decode(encode(msg), type(msg))
    assert back == msg
    assert encode(back) == encode(msg)


@pytest.mark.parametrize("changes", [
    {"detected": (1,)}, {"detected_ranges_m": [1.3, 0.0]}, {"detected_ranges_m": [1.3, -2.0]},
    {"detected": (3, 5)}, {"detected_bearings": [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]},
    {"detected_ranges_m": [1.3, float("nan")]}])
def test_bad_detections_are_refused(changes: dict) -> None:
    """Schema 6's detections: one bearing and one positive range per detected agent, unit
    bearings, finite, never the agent itself; the same for an agent's shared ranges."""
    good = next(m for m in SAMPLES if isinstance(m, SimBearings) and m.detected)
    values = {name: getattr(good, name) for name, _ in SimBearings.field_specs()}
    with pytest.raises(ProtocolError):
        SimBearings(**{**values, **changes})
    shared = next(m for m in SAMPLES if isinstance(m, AgentBearings) and m.ranges_of)
    values = {name: getattr(shared, name) for name, _ in AgentBearings.field_specs()}
    for bad in ({"ranges_of": (3, 5)}, {"ranges_m": [1.3, 0.0]}, {"ranges_stamp_s": [T0]},
                {"ranges_directions": [[1.0, 0.0, 0.0]]},
                {"ranges_directions": [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]}):
        with pytest.raises(ProtocolError):
            AgentBearings(**{**values, **bad})


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_a_trusted_build_of_valid_values_is_the_checked_message(msg):
    """Message.trusted (the simulator's sensor frames) gives the message the checked
    constructor gives, to the byte on the wire, and read-only float64 arrays."""
    values = {name: getattr(msg, name) for name, _ in type(msg).field_specs()}
    lists = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in values.items()}
    trusted = type(msg).trusted(**lists)
    assert trusted == msg and encode(trusted) == encode(msg)
    for value in vars(trusted).values():
        if isinstance(value, np.ndarray):
            assert value.dtype == np.float64 and not value.flags.writeable


def test_a_trusted_build_is_unchecked_and_its_receiver_refuses_what_is_wrong():
    """Nothing is checked at a trusted build: a NaN bearing, a non-unit quaternion and a
    target that is also missing go on the wire, and decode refuses each; unknown and
    missing fields are still a TypeError."""
    good = {name: getattr(SAMPLES[3], name) for name, _ in SimBearings.field_specs()}
    bad: list[dict[str, Any]] = [{"bearings": np.full((1, 3), np.nan)},
                                 {"quaternion": np.array([2.0, 0, 0, 0])}, {"missing": (1,)}]
    for change in bad:
        payload = encode(SimBearings.trusted(**{**good, **change}))
        with pytest.raises(ProtocolError):
            decode(payload, SimBearings)
    with pytest.raises(TypeError, match="unknown fields"):
        SimBearings.trusted(**good, colour="red")
    with pytest.raises(TypeError, match="missing field 'agent_id'"):
        SimBearings.trusted(**{k: v for k, v in good.items() if k != "agent_id"})
    defaults = {k: v for k, v in good.items() if k not in ("quaternion", "rates_body",
                                                            "velocity_world", "accel_body",
                                                            "armed")}
    assert SimBearings.trusted(**defaults) == SimBearings(**defaults)


def test_every_message_type_has_a_sample_and_a_key():
    assert {type(m) for m in SAMPLES} == set(MESSAGE_TYPES.values())
    assert {s.schema for s in KEY_TABLE.values() if s.schema} == set(MESSAGE_TYPES.values())


def test_decoded_arrays_are_read_only_float64():
    msg = decode(encode(SAMPLES[0]), AgentBearings)
    assert msg.bearings.dtype == np.float64 and not msg.bearings.flags.writeable
    with pytest.raises(ValueError):
        msg.bearings[0, 0] = 2.0


def test_wire_format_is_a_tagged_map_with_binary_arrays():
    raw = wire(SAMPLES[0])
    assert raw["v"] == SCHEMA_VERSION and raw["type"] == "AgentBearings"
    assert raw["bearings"]["shape"] == [2, 3] and len(raw["bearings"]["data"]) == 48
    assert raw["targets"] == [1, 2]


def test_stamper_counts_seq_and_stamps_wall_clock():
    stamper = Stamper("agent/3")
    first, second = stamper.header(), stamper.header()
    assert (first["seq"], second["seq"]) == (0, 1)
    assert abs(first["stamp_s"] - time.time()) < 1.0
    assert GsHeartbeat(**second).seq == 1


# ---------------------------------------------------------------------------- validation

def test_decode_rejects_the_wrong_expected_type():
    with pytest.raises(ProtocolError, match="expected AgentBearings"):
        decode(encode(SAMPLES[-1]), AgentBearings)


@pytest.mark.parametrize("version", [0, SCHEMA_VERSION + 1, -1, True, "1", None])
def test_decode_rejects_old_future_and_malformed_versions(version):
    raw = wire(SAMPLES[0])
    raw["v"] = version
    with pytest.raises(ProtocolError, match="version"):
        decode(repack(raw))


def test_decode_rejects_missing_and_unknown_fields():
    raw = wire(SAMPLES[0])
    del raw["yaw_rad"]
    with pytest.raises(ProtocolError, match="lacks"):
        decode(repack(raw))
    raw = wire(SAMPLES[0])
    raw["extra"] = 1
    with pytest.raises(ProtocolError, match="unknown fields"):
        decode(repack(raw))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_decode_rejects_non_finite_scalars_and_arrays(bad):
    raw = wire(SAMPLES[0])
    raw["yaw_rate_rad_s"] = bad
    with pytest.raises(ProtocolError, match="finite"):
        decode(repack(raw))
    raw = wire(SAMPLES[3])
    raw["velocity_world"]["data"] = np.array([0.0, bad, 0.0]).astype("<f8").tobytes()
    with pytest.raises(ProtocolError, match="NaN or inf"):
        decode(repack(raw))


def test_non_unit_bearings_and_quaternions_are_rejected():
    with pytest.raises(ProtocolError, match="not unit"):
        AgentBearings(3, 0.0, 0.0, (1,), [[1.0, 0.1, 0.0]], [T0], **hdr())
    with pytest.raises(ProtocolError, match="not unit"):
        SimBearings(3, (), np.zeros((0, 3)), "yaw", T0, (), [1.0, 0.1, 0, 0], [0, 0, 0],
                    [0, 0, 0], [0, 0, 0], **hdr("sim"))
    # within 1e-3 is accepted and kept as sent
    q = np.array([1.0005, 0, 0, 0])
    assert np.array_equal(SimBearings(3, (), np.zeros((0, 3)), "yaw", T0, (), q, [0] * 3,
                                      [0] * 3, [0] * 3, **hdr("sim")).quaternion, q)


def test_a_sensor_frame_carries_the_whole_state_or_none_of_it():
    """The mocap bridge sends bearings without a state (empty arrays), the simulator both;
    half a state is malformed."""
    bridge = SimBearings(3, (1,), unit(1, 1, 0)[None], "yaw", T0, (), **hdr("sim"))
    assert not bridge.has_state and decode(encode(bridge)) == bridge
    sim = decode(encode(SAMPLES[3]), SimBearings)
    assert sim.has_state and sim == SAMPLES[3]
    with pytest.raises(ProtocolError, match="state sizes"):
        SimBearings(3, (), np.zeros((0, 3)), "yaw", T0, (), unit(1, 0, 0, 0), **hdr("sim"))


def test_a_schema_4_state_message_gets_a_clear_version_error():
    """Schema 4 sent the state apart (VehicleStateMsg on sim/<id>/state): its sample is
    refused naming the change, not as an unknown type."""
    raw = {"v": 4, "type": "VehicleStateMsg", "sender": "sim", "seq": 0, "stamp_s": T0,
           "agent_id": 3}
    with pytest.raises(ProtocolError, match="schema version 4.*one SimBearings"):
        decode(msgpack.packb(raw))
    with pytest.raises(ProtocolError, match="VehicleStateMsg is retired"):
        decode(msgpack.packb(dict(raw, v=SCHEMA_VERSION)))


def test_wrong_shapes_and_mismatched_lengths_are_rejected():
    raw = wire(SAMPLES[0])
    raw["bearings"] = {"shape": [3, 2], "data": raw["bearings"]["data"]}
    with pytest.raises(ProtocolError, match="shape"):
        decode(repack(raw))
    raw = wire(SAMPLES[0])
    raw["bearings"]["data"] = raw["bearings"]["data"][:-8]
    with pytest.raises(ProtocolError, match="bytes"):
        decode(repack(raw))
    with pytest.raises(ProtocolError, match="lengths differ"):
        AgentBearings(3, 0.0, 0.0, (1, 2), [[1.0, 0, 0]], [T0], **hdr())


@pytest.mark.parametrize(("field", "value"), [
    ("agent_id", 1024), ("agent_id", -1), ("agent_id", True), ("agent_id", 2**64 - 1),
    ("mode", "flip"), ("controller", "x" * 33), ("solve_ms", -1.0), ("iterations", 1.5),
    ("data_ages_s", {"state": "old"}), ("data_ages_s", {f"k{i}": 0.0 for i in range(33)}),
    ("bearing_error", -0.5), ("battery_fraction", 1.5), ("link_ok", 1),
])
def test_status_field_ranges_and_types_are_enforced(field, value):
    raw = wire(SAMPLES[1])
    raw[field] = value
    with pytest.raises(ProtocolError, match=field):
        decode(repack(raw))


def test_bounded_sizes():
    n = 65
    with pytest.raises(ProtocolError, match="at most 64"):
        AgentBearings(1000, 0.0, 0.0, tuple(range(n)), np.tile(unit(1, 0, 0), (n, 1)),
                      [T0] * n, **hdr())
    with pytest.raises(ProtocolError, match="above"):
        decode(b"\x00" * (MAX_PAYLOAD + 1))


def test_ids_and_edges_are_consistent():
    with pytest.raises(ProtocolError, match="duplicate"):
        MocapFrame((1, 1), [[0, 0, 0]] * 2, [0, 0], (), **hdr("sim"))
    with pytest.raises(ProtocolError, match="overlap"):
        SimBearings(3, (1,), [[1.0, 0, 0]], "yaw", T0, (1,), **hdr("sim"))
    with pytest.raises(ProtocolError, match="itself"):
        AgentBearings(3, 0.0, 0.0, (3,), [[1.0, 0, 0]], [T0], **hdr())
    with pytest.raises(ProtocolError, match="unknown id"):
        FormationRef(0, "f", (0, 1), ((0, 2),), [[1.0, 0, 0]], [[0, 0, 0], [1, 0, 0]], 1.0,
                     **hdr("gs"))
    with pytest.raises(ProtocolError, match="self edge"):
        FormationRef(0, "f", (0, 1), ((0, 0),), [[1.0, 0, 0]], [[0, 0, 0], [1, 0, 0]], 1.0,
                     **hdr("gs"))


def test_command_target_is_all_or_an_id():
    assert Command("land", 5, **hdr("gs")).applies_to(5)
    assert not Command("land", 5, **hdr("gs")).applies_to(4)
    assert Command("land", "all", **hdr("gs")).applies_to(4)
    for bad in ("everyone", 1024, None, 2.0):
        with pytest.raises(ProtocolError):
            Command("land", bad, **hdr("gs"))
    with pytest.raises(ProtocolError, match="command"):
        Command("selfdestruct", "all", **hdr("gs"))


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02", b"\x81\xa1v", "text", None,
                                     12, b"\x81\x01\x02", b"\xdd\xff\xff\xff\xff"])
def test_garbage_payloads_raise_protocol_error(payload):
    with pytest.raises(ProtocolError):
        decode(payload)


def test_header_is_validated():
    for bad in ({"sender": ""}, {"sender": "a b"}, {"seq": -1}, {"stamp_s": math.nan},
                {"stamp_s": -1.0}):
        with pytest.raises(ProtocolError):
            GsHeartbeat(**{**hdr(), **bad})


# ---------------------------------------------------------------------------- keys

def test_keys_are_built_and_parsed_for_every_kind():
    for kind in Kind:
        agent_id = 7 if kind.per_agent else None
        k = keys.key("swarm1", kind, agent_id)
        assert k.startswith("formation/swarm1/")
        assert parse_key(k) == (kind, agent_id)
        assert parse_key(k, swarm="swarm1") == (kind, agent_id)


def test_named_key_builders_follow_the_spec():
    assert keys.agent_bearings("s", 3) == "formation/s/agent/3/bearings"
    assert keys.agent_alive("s", 3) == "formation/s/agent/3/alive"
    assert keys.sim_command("s", 0) == "formation/s/sim/0/command"
    assert keys.sim_mocap("s") == "formation/s/sim/mocap"
    assert keys.gs_heartbeat("s") == "formation/s/gs/heartbeat"
    assert keys.expr("s", Kind.AGENT_BEARINGS) == "formation/s/agent/*/bearings"
    assert keys.expr("s", Kind.GS_COMMAND) == "formation/s/gs/command"
    assert keys.agent_expr("s", 3) == "formation/s/agent/3/**"
    assert keys.swarm_expr("s") == "formation/s/**"


@pytest.mark.parametrize("bad", [
    "formation/s/agent/yaw", "formation/s/gs/3/command", "formation/s/agent/1024/yaw",
    "formation/s/agent/03/yaw", "formation/s/agent/*/yaw", "other/s/sim/mocap",
    "formation/s/agent/3/foo", "formation/a*b/sim/mocap", "", "formation/s/sim/mocap/x/y",
])
def test_bad_keys_are_rejected(bad):
    with pytest.raises(ProtocolError):
        parse_key(bad)


def test_key_builders_reject_bad_swarms_and_ids():
    for swarm, agent_id in (("a/b", 1), ("*", 1), ("", 1), ("s", -1), ("s", 1024), ("s", True)):
        with pytest.raises(ProtocolError):
            keys.agent_bearings(swarm, agent_id)
    with pytest.raises(ProtocolError):
        parse_key("formation/s/sim/mocap", swarm="other")
    with pytest.raises(ProtocolError):
        keys.key("s", Kind.SIM_MOCAP, 3)


def test_key_table_qos_blocks_commands_and_drops_telemetry():
    assert set(KEY_TABLE) == set(Kind)
    for kind in (Kind.GS_COMMAND, Kind.SIM_COMMAND):
        assert KEY_TABLE[kind].qos.congestion is Congestion.BLOCK
        assert KEY_TABLE[kind].qos.priority.value == "real_time"
    for kind in (Kind.AGENT_STATUS, Kind.AGENT_TRAJECTORY, Kind.SIM_MOCAP, Kind.SIM_BEARINGS):
        assert KEY_TABLE[kind].qos.congestion is Congestion.DROP
    assert all((s.schema is None) == s.kind.value.endswith("alive") for s in KEY_TABLE.values())
    assert "agent" not in " ".join(KEY_TABLE[Kind.SIM_MOCAP].subscribers)


def doc_row(spec: keys.KeySpec) -> str:
    group, leaf = spec.kind.value.split("/")
    key = f"{group}/<id>/{leaf}" if spec.kind.per_agent else spec.kind.value
    rate = "event" if spec.rate_hz is None else f"{spec.rate_hz:g} Hz"
    qos = f"{spec.qos.congestion.value.upper()}, {spec.qos.priority.value}"
    qos += ", express" if spec.qos.express else ""
    schema = spec.schema.__name__ if spec.schema else "liveliness token"
    return (f"| `{key}` | {spec.publisher} | {', '.join(spec.subscribers)} | {rate} | {schema} "
            f"| {qos} | {spec.note} |")


def test_docs_key_table_matches_the_code_table():
    text = (REPO / "docs" / "protocol.md").read_text()
    for spec in KEY_TABLE.values():
        assert doc_row(spec) in text
    for name in MESSAGE_TYPES:
        assert f"`{name}`" in text


def test_protocol_imports_only_msgpack_numpy_and_the_stdlib():
    allowed = {"msgpack", "numpy", "protocol"} | set(sys.stdlib_module_names)
    for path in (REPO / "protocol").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert name.split(".")[0] in allowed, f"{path.name} imports {name}"


# ---------------------------------------------------------------------------- receivers

def yaw(seq: int, stamp_s: float, sender: str = "agent/3") -> GsHeartbeat:
    return GsHeartbeat(sender=sender, seq=seq, stamp_s=stamp_s)


def test_sequence_tracker_rejects_replayed_and_out_of_order_seq():
    tracker = SequenceTracker()
    assert tracker.accept("k", yaw(0, T0))
    assert tracker.accept("k", yaw(2, T0 + 0.02))
    assert not tracker.accept("k", yaw(2, T0 + 0.02))  # replay
    assert not tracker.accept("k", yaw(1, T0 + 0.01))  # out of order
    assert tracker.accept("k", yaw(3, T0 + 0.03))
    assert (tracker.accepted, tracker.rejected) == (3, 2)
    with pytest.raises(ProtocolError, match="replayed"):
        tracker.check("k", yaw(3, T0 + 0.03))


def test_sequence_tracker_keeps_streams_apart():
    tracker = SequenceTracker()
    assert tracker.accept("k", yaw(5, T0))
    assert tracker.accept("k", yaw(0, T0, sender="agent/4"))
    assert tracker.accept("other", yaw(0, T0))


def test_sender_restart_is_accepted_only_with_a_newer_stamp():
    tracker = SequenceTracker(restart_after_s=1.0)
    assert tracker.accept("k", yaw(100, T0))
    assert not tracker.accept("k", yaw(0, T0 + 0.5))  # too soon: replay
    assert tracker.accept("k", yaw(0, T0 + 2.0))  # restart
    assert tracker.restarts == 1
    assert not tracker.accept("k", yaw(101, T0 + 0.1))  # delayed pre-restart message
    assert tracker.accept("k", yaw(1, T0 + 2.02))


def test_reject_counter_counts_every_rejection_and_logs_once_a_second(caplog):
    now = [0.0]
    counter = RejectCounter(logging.getLogger("test.protocol"), clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.protocol"):
        for _ in range(10):
            counter.reject("k", "bad")
        counter.reject("other", "bad")
        now[0] = 1.5
        counter.reject("k", "bad")
    assert counter.count("k") == 11 and counter.count("other") == 1 and counter.total == 12
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert "9 more suppressed" in lines[-1]


def test_rate_limited_log_reports_whether_it_logged():
    now = [0.0]
    log = RateLimitedLog(logging.getLogger("test.protocol"), interval_s=1.0, clock=lambda: now[0])
    assert log.log("k", "x") and not log.log("k", "x")
    now[0] = 1.0
    assert log.log("k", "x")


def test_receive_decodes_tracks_and_counts():
    tracker, rejects = SequenceTracker(), RejectCounter()
    k = keys.agent_bearings("s", 3)
    assert receive(encode(yaw(0, T0)), GsHeartbeat, key=k, tracker=tracker, rejects=rejects)
    assert receive(encode(yaw(0, T0)), GsHeartbeat, key=k, tracker=tracker, rejects=rejects) is None
    assert receive(b"junk", GsHeartbeat, key=k, tracker=tracker, rejects=rejects) is None
    assert receive(encode(yaw(1, T0, "agent/4")), GsHeartbeat, key=k, rejects=rejects,
                   sender="agent/3") is None
    assert rejects.count(k) == 3


def test_a_replayed_header_is_rejected_before_its_body_is_decoded():
    tracker, rejects = SequenceTracker(), RejectCounter()
    k = keys.agent_bearings("s", 3)
    assert receive(encode(yaw(5, T0)), GsHeartbeat, key=k, tracker=tracker, rejects=rejects)
    # a bad body under a fresh header: decode rejects it, and the tracker does not keep it
    bad = wire(yaw(6, T0 + 0.02))
    bad["extra"] = 1
    assert receive(repack(bad), GsHeartbeat, key=k, tracker=tracker, rejects=rejects) is None
    assert tracker.accepted == 1 and tracker.rejected == 0
    # the same bad body under a replayed header: rejected as a replay (peek_header), once
    bad["seq"] = 5
    assert receive(repack(bad), GsHeartbeat, key=k, tracker=tracker, rejects=rejects) is None
    assert tracker.rejected == 1 and rejects.count(k) == 2
    assert receive(encode(yaw(6, T0 + 0.02)), GsHeartbeat, key=k, tracker=tracker,
                   rejects=rejects)
    assert peek_header(b"junk") is None and peek_header(encode(yaw(7, T0))) == ("agent/3", 7, T0)


def test_bench_protocol_prints_every_message_and_every_kind_of_rejection(tmp_path) -> None:
    from typer.testing import CliRunner

    from launcher.cli import app

    out = tmp_path / "protocol.json"
    result = CliRunner().invoke(app, ["bench", "protocol", "--count", "20", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert {r["message"] for r in figures["messages"]} >= {"AgentBearings", "VehicleCommand",
                                                           "SimBearings"}
    assert all(r["receive_us"] > 0 and r["build_us"] > 0 for r in figures["messages"])
    kinds = {r["kind"] for r in figures["rejects"]}
    assert {"not msgpack", "NaN in an array", "replayed header"} <= kinds
    assert "rejecting a malformed AgentBearings" in result.output


def _array_map(shape: list, values: list[float]) -> dict:
    return {"shape": shape, "data": np.array(values, "<f8").tobytes()}


@pytest.mark.parametrize("raw, error", [
    (_array_map([1, 3], [0.6, 0.8, float("nan")]), "NaN or inf"),
    (_array_map([1, 3], [0.6, 0.8, float("inf")]), "NaN or inf"),
    (_array_map([2, 3], [0.6, 0.8, 0.0, 0.6, 0.8, 0.1]), "not unit"),
    (_array_map([True, 3], [0.6, 0.8, 0.0]), "expected an integer"),
    (_array_map([3, 1], [0.6, 0.8, 0.0]), "shape"),
    (_array_map([2, 3], [0.6, 0.8, 0.0]), "bytes of float64"),
    (_array_map([65, 3], [1.0, 0.0, 0.0] * 65), "rows, at most 64"),
])
def test_small_array_fast_path_refuses_what_the_long_way_refuses(raw, error):
    """Array.decode's one pass for a well-formed small array never accepts what its long
    way (from_wire, then the value checks) refuses: the long way runs and says why."""
    spec = dict(AgentBearings.field_specs())["bearings"]
    assert isinstance(spec, Array)
    with pytest.raises(ProtocolError, match=error):
        spec.decode(raw, "AgentBearings.bearings")
    with pytest.raises(ProtocolError, match=error):
        spec._check_values(spec.from_wire(raw, "w"), "w")  # the long way, for comparison


def test_small_array_fast_path_gives_the_long_ways_read_only_array():
    spec = dict(AgentBearings.field_specs())["bearings"]
    assert isinstance(spec, Array)
    raw = _array_map([2, 3], [0.6, 0.8, 0.0, 0.0, 0.0, 1.0])
    fast = spec.decode(raw, "w")
    slow = spec._check_values(spec.from_wire(raw, "w"), "w")
    assert fast.shape == slow.shape == (2, 3) and np.array_equal(fast, slow)
    assert not fast.flags.writeable
    stamps = dict(AgentBearings.field_specs())["measured_stamp_s"]
    with pytest.raises(ProtocolError, match="below"):
        stamps.decode(_array_map([2], [1.0, -1.0]), "w")
    with pytest.raises(ProtocolError, match="magnitude"):
        dict(VehicleCommand.field_specs())["rates_body"].check(np.array([0.0, 0.0, 2e3]), "w")
