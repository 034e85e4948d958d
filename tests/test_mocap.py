"""The mocap bridge as a real process, checked with a real Zenoh subscriber: the motioncapture
package's own mock source, a replayed recording (tests/fixtures/mocap_replay.csv) and the
px4 source against the simulator's PX4-compatible MAVLink endpoint."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from formation.bearings import bearing_yaw, edge_bearings
from formation.quaternion import quat_from_euler, yaw_from_quaternion
from formation.spec import load_formation, resolve_formation
from protocol import keys
from protocol import messages as m
from tests.conftest import REPO, free_port
from transport.session import open_bus

pytestmark = pytest.mark.serial

FORMATION = "triangle"
FIXTURE = REPO / "tests" / "fixtures" / "mocap_replay.csv"
FORMATION_BIN = str(REPO / ".venv" / "bin" / "formation")


@dataclass
class Collected:
    bearings: dict[int, list[m.SimBearings]] = field(default_factory=dict)
    mocap: list[m.MocapFrame] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_bearings(self, msg: m.SimBearings, _key: str) -> None:
        with self.lock:
            self.bearings.setdefault(msg.agent_id, []).append(msg)

    def on_mocap(self, msg: m.MocapFrame, _key: str) -> None:
        with self.lock:
            self.mocap.append(msg)


@dataclass
class Listener:
    endpoint: str
    collected: dict[str, Collected]

    def watch(self, bus, swarm: str) -> Collected:
        c = self.collected.setdefault(swarm, Collected())
        bus.subscribe(keys.expr(swarm, keys.Kind.SIM_BEARINGS), m.SimBearings, c.on_bearings)
        bus.subscribe(keys.sim_mocap(swarm), m.MocapFrame, c.on_mocap)
        return c


@pytest.fixture
def listener() -> Iterator[tuple[Listener, list]]:
    """A real Zenoh peer in the test that the processes dial; buses per swarm."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    buses: list = []
    yield Listener(endpoint, {}), buses
    for bus in buses:
        bus.close()


def subscribe(listener: Listener, buses: list, swarm: str) -> Collected:
    listen = [listener.endpoint] if not buses else ["tcp/127.0.0.1:0"]
    bus = open_bus(swarm, "test", connect=[listener.endpoint] if buses else [], listen=listen)
    buses.append(bus)
    return listener.watch(bus, swarm)


def start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([FORMATION_BIN, *args], cwd=REPO, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def wait_until(predicate, timeout_s: float, what: str, log: Path | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            tail = log.read_text()[-2000:] if log and log.exists() else ""
            raise AssertionError(f"{what} not within {timeout_s} s\n{tail}")
        time.sleep(0.05)


def bridge_args(swarm: str, endpoint: str, *extra: str) -> list[str]:
    return ["mocap", "--formation", FORMATION, "--swarm", swarm, "--zenoh-connect", endpoint,
            "--status-interval", "1", "--log-level", "INFO", *extra]


def test_mock_source_bearings_match_formation_bearings_and_flag_missing(listener, tmp_path):
    lis, buses = listener
    got = subscribe(lis, buses, "mock")
    poses = {0: ([0.0, 0.0, 1.5], 30.0), 1: ([2.0, 0.5, 1.2], -60.0)}  # cf2 never seen
    bodies = ";".join(
        f"cf{i}(" + ",".join(f"{v:.6f}" for v in [*p, *quat_from_euler(0, 0, np.radians(y))])
        + ")" for i, (p, y) in poses.items())
    log = tmp_path / "mocap.log"
    proc = start(bridge_args("mock", lis.endpoint, "--source", "motioncapture-mock",
                             "--mock-bodies", bodies), log)
    try:
        wait_until(lambda: len(got.mocap) >= 40 and len(got.bearings.get(2, [])) >= 40, 30,
                   "40 frames", log)
    finally:
        stop(proc)
    positions = np.array([poses[0][0], poses[1][0]])
    yaws = np.radians([poses[0][1], poses[1][1]])
    expected = edge_bearings(positions, yaws, np.array([[0, 1], [1, 0]]))
    with got.lock:
        b0, b1, b2 = got.bearings[0][-1], got.bearings[1][-1], got.bearings[2][-1]
        frame = got.mocap[-1]
        stamps = [msg.stamp_s for msg in got.mocap]
    assert b0.targets == (1,) and b0.missing == (2,) and b0.frame == "yaw"
    assert b1.targets == (0,) and b1.missing == (2,)
    assert b2.targets == () and b2.missing == (0,)  # its own body is unseen
    np.testing.assert_allclose(b0.bearings[0], expected[0], atol=1e-5)
    np.testing.assert_allclose(b1.bearings[0], expected[1], atol=1e-5)
    assert b0.sender == "sim" and frame.ids == (0, 1) and frame.missing == (2,)
    np.testing.assert_allclose(frame.positions, positions, atol=1e-5)
    np.testing.assert_allclose(frame.yaws, yaws, atol=1e-5)
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert 35.0 < rate < 65.0, f"sim/mocap at {rate:.1f} Hz, the default is 50 (the agents' rate)"
    status = [line for line in log.read_text().splitlines() if line.startswith("mocap: ")]
    assert "'cf2': " in status[-1].split("missing=")[1] and "stale={}" in status[-1]
    assert proc.returncode == 0, log.read_text()[-4000:]


def read_fixture() -> dict[str, tuple[np.ndarray, float]]:
    rows = [r for r in csv.DictReader(line for line in FIXTURE.read_text().splitlines()
                                      if not line.startswith("#"))]
    poses = {}
    for r in rows:
        q = np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
        poses[r["body"]] = (np.array([float(r[k]) for k in ("x", "y", "z")]),
                            float(yaw_from_quaternion(q)))
    return poses


def test_replayed_recording_flags_missing_and_stale(listener, tmp_path):
    lis, buses = listener
    got = subscribe(lis, buses, "replay")
    log, stats = tmp_path / "mocap.log", tmp_path / "stats.json"
    proc = start(bridge_args("replay", lis.endpoint, "--source", "replay", "--replay",
                             str(FIXTURE), "--replay-loop", "--stale-after", "0.3",
                             "--stats-out", str(stats)), log)

    def seen() -> bool:
        with got.lock:
            kinds = [f.missing for f in got.mocap]
        return {(), (0, 1, 2)} <= set(kinds) and kinds.count((2,)) >= 10

    try:
        wait_until(seen, 30, "all-seen, stale and cf2-missing frames", log)
    finally:
        stop(proc)
    poses = read_fixture()
    spec = load_formation(resolve_formation(FORMATION))
    with got.lock:
        full = [b for b in got.bearings[0] if not b.missing]
        partial = [b for b in got.bearings[0] if b.missing == (2,)]
        stale = [b for b in got.bearings[1] if set(b.missing) == {0, 2}]
    assert full and partial and stale
    for target, bearing in zip(full[-1].targets, full[-1].bearings, strict=True):
        p0, yaw0 = poses["cf0"]
        np.testing.assert_allclose(bearing, bearing_yaw(p0, yaw0, poses[f"cf{target}"][0]),
                                   atol=1e-5)
    assert set(full[-1].targets) == set(spec.out_neighbours(0))
    counters = json.loads(stats.read_text())
    # cf0 is missing only in the ticks before the first frame arrives
    assert counters["missing"]["cf2"] > 5 * counters["missing"].get("cf0", 0)
    assert all(counters["stale"][f"cf{i}"] > 0 for i in range(3))
    text = log.read_text()
    assert "body cf2 (agent 2): missing" in text and "body cf0 (agent 0): stale" in text


def test_px4_source_against_the_simulator_endpoint(listener, tmp_path):
    lis, buses = listener
    truth = subscribe(lis, buses, "simtruth")
    bridged = subscribe(lis, buses, "px4")
    base, local = free_port(), free_port()
    sim_log, bridge_log = tmp_path / "sim.log", tmp_path / "mocap.log"
    sim = start(["sim", "--formation", FORMATION, "--swarm", "simtruth", "--zenoh-connect",
                 lis.endpoint, "--mavlink", "--mavlink-base-port", str(base),
                 "--mavlink-local-base-port", str(local), "--no-noise"], sim_log)
    bridge = start(bridge_args("px4", lis.endpoint, "--source", "px4", "--host", "127.0.0.1",
                               "--px4-base-port", str(base)), bridge_log)
    try:
        wait_until(lambda: any(not f.missing for f in list(bridged.mocap)), 40,
                   "a px4 frame with every vehicle", bridge_log)
        wait_until(lambda: len(truth.mocap) > 0, 10, "sim truth", sim_log)
        time.sleep(0.5)
    finally:
        stop(bridge)
        stop(sim)
    with bridged.lock, truth.lock:
        frame = [f for f in bridged.mocap if not f.missing][-1]
        true = truth.mocap[-1]
        bearings = [b for b in bridged.bearings[0] if not b.missing][-1]
    assert frame.ids == true.ids
    np.testing.assert_allclose(frame.positions, true.positions, atol=1e-3)
    np.testing.assert_allclose(frame.yaws, true.yaws, atol=1e-3)
    spec = load_formation(resolve_formation(FORMATION))
    expected = edge_bearings(true.positions, true.yaws, spec.edges)
    rows = [k for k, (i, _j) in enumerate(spec.edges) if i == 0]
    np.testing.assert_allclose(bearings.bearings, expected[rows], atol=1e-3)
