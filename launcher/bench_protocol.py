"""`formation bench protocol`: what a message costs a process, in this process.

Per message type an agent or the simulator sends or receives every control step: building
it (the field checks), encoding it, and receiving it (protocol.receive: unpack, header and
sequence check, decode, validation). Then what rejecting hostile input costs the receiver,
per kind of malformed sample, as a ratio to receiving a valid one measured in the same run
(issue #15's goal: <= 20 us per rejected sample).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from protocol import messages as m
from protocol.codec import encode
from protocol.messages import SCHEMA_VERSION, Message, Stamper
from protocol.receive import RejectCounter, SequenceTracker, receive

REJECT_GOAL_US = 20.0
STAMP = 1.7e9
_QUIET = logging.getLogger("bench.protocol")
_QUIET.addHandler(logging.NullHandler())
_QUIET.propagate = False  # the rejections are the point here, not news


def _samples() -> dict[str, Callable[[Stamper], Message]]:
    bearings = np.tile([0.6, 0.8, 0.0], (3, 1))
    frame: dict[str, Any] = {
        "agent_id": 1, "targets": (0, 2, 3), "bearings": bearings, "frame": "yaw",
        "measured_stamp_s": STAMP, "missing": (), "quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
        "rates_body": np.zeros(3), "velocity_world": np.zeros(3), "accel_body": np.zeros(3),
        "armed": True}
    return {
        "AgentBearings": lambda s: m.AgentBearings(
            agent_id=1, yaw_rad=0.1, yaw_rate_rad_s=0.0, targets=(0, 2, 3), bearings=bearings,
            measured_stamp_s=np.full(3, STAMP), **s.header()),
        "VehicleCommand": lambda s: m.VehicleCommand(
            agent_id=1, thrust_n=10.0, rates_body=np.zeros(3), built_stamp_s=STAMP,
            source_bearing_stamp_s=STAMP, **s.header()),
        "SimBearings": lambda s: m.SimBearings(**frame, **s.header()),  # checked when built
        "SimBearings, trusted": lambda s: m.SimBearings.trusted(  # the simulator's build
            **frame, **s.header()),
        "SimBearings, no state": lambda s: m.SimBearings(  # the mocap bridge's
            agent_id=1, targets=(0, 2, 3), bearings=bearings, frame="yaw",
            measured_stamp_s=STAMP, missing=(), **s.header()),
        "MotionRef": lambda s: m.MotionRef(
            velocity_world=np.zeros(3), yaw_rate_rad_s=0.0, scale_rate_m_s=0.0, scale_m=2.0,
            **s.header()),
    }


def _per_call_us(call: Callable[[], Any], count: int) -> float:
    start = time.perf_counter()
    for _ in range(count):
        call()
    return 1e6 * (time.perf_counter() - start) / count


def _receive_us(payloads: list[bytes], message_type: type[Message]) -> float:
    """Mean cost of receive() over payloads (a fresh tracker: each is new, or each a replay
    of the first when they share a header)."""
    tracker, rejects = SequenceTracker(), RejectCounter(_QUIET)
    it = iter(payloads)
    return _per_call_us(lambda: receive(next(it), message_type, key="k", tracker=tracker,
                                        rejects=rejects), len(payloads))


def _malformed(valid: bytes, count: int) -> dict[str, list[bytes]]:
    raw = msgpack.unpackb(valid, raw=False)
    nan = dict(raw, bearings={"shape": [3, 3], "data": np.full(9, np.nan).tobytes()})
    return {
        "not msgpack": [b"\xc1" * 64] * count,
        "other schema version": [msgpack.packb(dict(raw, v=SCHEMA_VERSION + 1))] * count,
        "unknown type": [msgpack.packb(dict(raw, type="Nope"))] * count,
        "NaN in an array": [msgpack.packb(dict(nan, seq=k)) for k in range(count)],
        "oversized (> 64 KiB)": [b"\x00" * (65 * 1024)] * count,
        "replayed header": [valid] * count,
    }


def _message_costs(name: str, make: Callable[[Stamper], Message], count: int
                   ) -> dict[str, Any]:
    stamper = Stamper("agent/1")
    msg = make(stamper)
    payloads = [encode(make(stamper)) for _ in range(count)]
    return {"message": name, "bytes": len(payloads[0]),
            "build_us": _per_call_us(lambda: make(stamper), count),
            "encode_us": _per_call_us(lambda: encode(msg), count),
            "receive_us": _receive_us(payloads, type(msg))}


def bench_protocol(
    count: int = typer.Option(3000, help="Samples per figure."),
    json_file: Path | None = typer.Option(None, "--json", help="Write the figures here."),
) -> None:
    """Build, encode and receive cost (us) of each per-step message; the cost of rejecting
    each kind of malformed sample, and its ratio to receiving a valid one (same run)."""
    console = Console()
    rows = [_message_costs(name, make, count) for name, make in _samples().items()]
    table = Table(title="messages (us per sample, this process)")
    for column in ("message", "bytes", "build", "encode", "receive"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(r["message"], str(r["bytes"]), f"{r['build_us']:.1f}",
                      f"{r['encode_us']:.1f}", f"{r['receive_us']:.1f}")
    console.print(table)
    valid = encode(_samples()["AgentBearings"](Stamper("agent/1")))
    baseline = next(r["receive_us"] for r in rows if r["message"] == "AgentBearings")
    rejects: list[dict[str, Any]] = []
    for kind, payloads in _malformed(valid, count).items():
        # the replay: the first is accepted (new), every later copy rejected
        cost = _receive_us(payloads, m.AgentBearings)
        rejects.append({"kind": kind, "reject_us": cost, "ratio_to_valid": cost / baseline})
    table = Table(title=f"rejecting a malformed AgentBearings (goal <= {REJECT_GOAL_US:.0f} us)")
    for column in ("kind", "us per sample", "x receiving a valid one", "goal"):
        table.add_column(column, justify="right")
    for r in rejects:
        table.add_row(r["kind"], f"{r['reject_us']:.1f}", f"{r['ratio_to_valid']:.2f}",
                      "met" if r["reject_us"] <= REJECT_GOAL_US else "missed")
    console.print(table)
    if json_file:
        json_file.write_text(json.dumps({"messages": rows, "rejects": rejects}, indent=1))
