"""The multi-process runtime: real processes, real Zenoh, the direct (zenoh) vehicle path."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time

import msgpack
import numpy as np
import pytest

from formation.metrics import THRESHOLD_DEG
from formation.quaternion import rot_z
from formation.spec import load_formation, resolve_formation
from launcher.report import SwarmReport
from protocol import SCHEMA_VERSION, keys
from tests.conftest import free_port
from tests.swarm_observer import apart_story, flying_swarm, pid_alive

pytestmark = [pytest.mark.serial, pytest.mark.slow]
SPEC = load_formation(resolve_formation("fig4-3"))
REPORT_KEYS = {"agents", "duration_s", "final_error", "final_error_deg", "time_to_5deg",
               "per_agent", "latency_ms_p50", "latency_ms_p99", "error_series"}


def hostile_payloads(rng: np.random.Generator) -> list[bytes]:
    nan_yaw = {"v": SCHEMA_VERSION, "type": "AgentBearings", "sender": "agent/0",
               "seq": 10**9, "stamp_s": time.time(), "agent_id": 0, "yaw_rad": float("nan"),
               "yaw_rate_rad_s": 0.0, "targets": [],
               "bearings": {"shape": [0, 3], "data": b""},
               "measured_stamp_s": {"shape": [0], "data": b""}}
    future = dict(nan_yaw, v=99, yaw_rad=0.1)
    bad_bearings = {"v": SCHEMA_VERSION, "type": "SimBearings", "sender": "sim", "seq": 10**9,
                    "stamp_s": time.time(), "agent_id": 0, "targets": [1],
                    "bearings": {"shape": [1, 3], "data": np.array([3.0, 0, 0]).tobytes()},
                    "frame": "yaw", "measured_stamp_s": time.time(), "missing": []}
    return [rng.bytes(int(rng.integers(1, 300))), b"", msgpack.packb(nan_yaw),
            msgpack.packb(future), msgpack.packb(bad_bearings), msgpack.packb([1, 2, 3])]


def subscribed_keys() -> list[str]:
    s = "default"
    per_agent = [f(s, i) for i in SPEC.ids for f in (keys.agent_bearings,
                                                     keys.sim_bearings, keys.sim_command)]
    return per_agent + [keys.gs_formation(s), keys.gs_motion(s), keys.gs_command(s),
                        keys.gs_heartbeat(s), keys.sim_mocap(s)]


def test_swarm_converges_survives_garbage_and_a_killed_agent_then_stops_cleanly(tmp_path):
    args = ("--agents", "3", "--duration", "120", "--controller", "mpc", "--vehicle", "zenoh",
            "--seed", "3")
    with flying_swarm(tmp_path, SPEC, *args, port=free_port()) as (swarm, watcher):
        pids = swarm.pids()
        converge_s = watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 15,
                                        "mean error <= 5 deg")
        print(f"converged to 5 deg in {converge_s:.1f} s")

        rejected_before = {i: s.rejected_messages for i, s in watcher.statuses.items()}
        rng = np.random.default_rng(0)
        for _ in range(20):
            for key in subscribed_keys():
                for payload in hostile_payloads(rng):
                    watcher.bus.session.put(key, payload)
        time.sleep(1.5)
        assert all(pid_alive(pid) for pid in pids.values()), "a process died of garbage"
        for i, status in watcher.statuses.items():
            assert status.rejected_messages > rejected_before[i], f"agent {i} counted nothing"
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 10, "still converged")

        killed_at = time.time()
        os.killpg(pids["agent-2"], signal.SIGKILL)
        watcher.wait_until(lambda: 2 not in watcher.alive, 2.0, "agent 2's token to go")
        time.sleep(2.5)
        match = re.search(r"(\d+:\d+:\d+,\d+) gs WARNING groundstation: agent 2 left",
                          swarm.log("gs"))
        assert match, "the ground station did not log the leave"
        h, mi, rest = match.group(1).split(":")
        sec = float(rest.replace(",", "."))
        local = time.localtime(killed_at)
        seen_s = (int(h) * 3600 + int(mi) * 60 + sec) - (
            local.tm_hour * 3600 + local.tm_min * 60 + local.tm_sec + killed_at % 1)
        assert seen_s < 2.0, f"ground station saw the leave after {seen_s:.2f} s"
        for agent_id in (0, 1):
            status = watcher.statuses[agent_id]
            assert status.mode == "flying"
            if 2 in [j for i, j in SPEC.edge_ids() if i == agent_id]:
                assert "departed/2" in status.data_ages_s, "agent 2's slot still weighted"
        assert all(pid_alive(pids[name]) for name in ("sim", "gs", "agent-0", "agent-1"))

        stop_at = time.monotonic()
        os.kill(swarm.proc.pid, signal.SIGTERM)
        swarm.proc.wait(8)
        stop_s = time.monotonic() - stop_at
        assert stop_s <= 5.0, f"stopping took {stop_s:.1f} s"
        time.sleep(0.2)
        left = [name for name, pid in pids.items() if pid_alive(pid)]
        assert not left, f"orphans: {left}"
        report = json.loads(swarm.report.read_text())
        assert REPORT_KEYS <= set(report)
        typed = SwarmReport.from_json(swarm.report.read_text())
        assert typed.final_error == report["final_error"] and typed.agents == 3
        assert report["agents"] == 3 and report["duration_s"] == 120
        assert 0.0 <= report["final_error"] <= 2.0  # agent 2's vehicle has landed by now
        assert 0.0 < report["latency_ms_p50"] < 200.0
        for agent in ("0", "1"):
            assert 0.0 < report["per_agent"][agent]["solve_ms_p50"] < 20.0
            assert report["per_agent"][agent]["rejected_messages"] > 0
        times = np.array([t for t, _ in report["error_series"]])
        assert len(times) > 20 and abs(np.median(np.diff(times)) - 0.1) < 0.02  # 10 Hz


def test_rigidity_swarm_converges_within_15s(tmp_path):
    args = ("--agents", "3", "--duration", "40", "--controller", "rigidity", "--seed", "5")
    with flying_swarm(tmp_path, SPEC, *args, port=free_port()) as (_, watcher):
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 15, "mean error <= 5 deg")


def test_swarm_with_avoidance_the_shape_and_the_plans_converges_apart(tmp_path):
    """Four agents on the zenoh vehicle path with `--collision-avoidance on --d-hat-source
    shape --neighbour-plans on`: every agent reports a fresh shape and a fresh plan of each
    neighbour (agent/<j>/trajectory over Zenoh), the formation converges, no pair touches,
    no vehicle crashes. About 35 s (a 15 s flight)."""
    spec = load_formation(resolve_formation("fig4-4"))
    flags = ["--collision-avoidance", "on", "--d-hat-source", "shape", "--neighbour-plans", "on"]
    args = ("--agents", "4", "--duration", "15", "--controller", "mpc", "--vehicle", "zenoh",
            "--seed", "3", *[f"--agent-arg={flag}" for flag in flags])
    with flying_swarm(tmp_path, spec, *args, port=free_port()) as (swarm, watcher):
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 10, "mean error <= 5 deg")
        neighbours = {i: [j for a, j in spec.edge_ids() if a == i] for i in spec.ids}

        def using_shape_and_plans() -> bool:
            with watcher.lock:
                ages = {i: dict(s.data_ages_s) for i, s in watcher.statuses.items()}
            return all(0.0 <= ages[i].get("shape", -1.0) < 0.5
                       and all(0.0 <= ages[i].get(f"plan/{j}", -1.0) < 0.5 for j in neighbours[i])
                       for i in spec.ids)

        watcher.wait_until(using_shape_and_plans, 3, "every agent's shape and neighbours' plans")
        swarm.proc.wait(60)
        report = SwarmReport.from_json(swarm.report.read_text())
        assert report.final_error_deg is not None and report.final_error_deg <= THRESHOLD_DEG
        assert report.collisions == () and report.crashed == (), apart_story(report)
        assert set(report.exit_codes.values()) == {0}, report.exit_codes


def test_camera_swarm_with_detections_carries_and_shares_ranges(tmp_path):
    """camera4 with a 120 deg body camera, both constraints, the search and
    `--camera-detections on` in the simulator (docs/math.md item 21): its sensor frames
    carry detections with ranges near the true distances, every agent shares ranges in its
    AgentBearings with their directions (schema 7, the relay) near the true ones, and the
    formation flies without a contact. About 40 s (a 15 s flight)."""
    from protocol import messages as m

    spec = load_formation(resolve_formation("tests/data/camera4.toml"))
    agent = ["--collision-avoidance", "on", "--d-hat-source", "shape", "--neighbour-plans", "on",
             "--fov-constraint", "on", "--fov-deg", "120", "--fov-search", "predicted"]
    sim = ["--fov-deg", "120", "--bearing-frame", "body", "--camera-detections", "on"]
    args = ("--formation", "tests/data/camera4.toml", "--duration", "15", "--vehicle", "zenoh",
            *[f"--agent-arg={flag}" for flag in agent], *[f"--sim-arg={flag}" for flag in sim])
    frames: list[m.SimBearings] = []
    shared: list[m.AgentBearings] = []
    ratios: list[float] = []
    truth: dict[int, np.ndarray] = {}
    yaws: dict[int, float] = {}
    direction_errors_deg: list[float] = []

    def on_mocap(msg: m.MocapFrame, _key: str) -> None:
        truth.update(zip(msg.ids, np.asarray(msg.positions)))
        yaws.update(zip(msg.ids, np.asarray(msg.yaws, float)))

    def on_shared(msg: m.AgentBearings, _key: str) -> None:
        shared.append(msg)
        k = msg.agent_id
        for j, direction in zip(msg.ranges_of, msg.ranges_directions):
            if j in truth and k in truth:  # the yaw-frame direction, turned to the world's
                world = rot_z(yaws[k]) @ direction
                delta = truth[j] - truth[k]
                direction_errors_deg.append(math.degrees(math.acos(float(np.clip(
                    world @ delta / np.linalg.norm(delta), -1.0, 1.0)))))

    def on_frame(msg: m.SimBearings, _key: str) -> None:
        frames.append(msg)
        if msg.agent_id in truth:
            ratios.extend(r / float(np.linalg.norm(truth[j] - truth[msg.agent_id]))
                          for j, r in zip(msg.detected, msg.detected_ranges_m) if j in truth)

    with flying_swarm(tmp_path, spec, *args, port=free_port()) as (swarm, watcher):
        watcher.bus.subscribe(keys.sim_mocap("default"), m.MocapFrame, on_mocap)
        for i in spec.ids:
            watcher.bus.subscribe(keys.sim_bearings("default", i), m.SimBearings, on_frame)
            watcher.bus.subscribe(keys.agent_bearings("default", i), m.AgentBearings,
                                  on_shared)
        watcher.wait_until(lambda: len(frames) > 200 and len(shared) > 200, 10,
                           "sensor frames and agents' bearings")
        swarm.proc.wait(90)
        report = SwarmReport.from_json(swarm.report.read_text())
    with_detections = [f for f in frames if f.detected]
    assert len(with_detections) > len(frames) // 4, (len(with_detections), len(frames))
    assert all(f.frame == "body" and np.all(f.detected_ranges_m > 0) for f in with_detections)
    assert len(ratios) > 100 and 0.9 < float(np.median(ratios)) < 1.1  # 10 % noise, 30 Hz truth
    assert {msg.agent_id for msg in shared if msg.ranges_of} == set(spec.ids)
    assert len(direction_errors_deg) > 100 and float(np.median(direction_errors_deg)) < 5.0, \
        np.percentile(direction_errors_deg, [50, 90])
    assert report.collisions == () and report.crashed == (), apart_story(report)
    assert set(report.exit_codes.values()) == {0}, report.exit_codes
    assert report.final_error_deg is not None and report.final_error_deg <= THRESHOLD_DEG
