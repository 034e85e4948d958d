"""MCAP round trip with the real mcap library, and the plots drawn from decoded series."""

from __future__ import annotations

import threading

import msgpack
import numpy as np
import pytest

from groundstation.plots import plot_bearing_error, plot_formation_velocity, plot_trajectories_3d
from groundstation.recording import McapRecorder, read_recording, recording_schemas


def test_round_trip_keeps_keys_stamps_and_payloads(tmp_path):
    path = tmp_path / "run.mcap"
    sent = []
    with McapRecorder(path, metadata={"sequence": "e3"}) as recorder:
        for k in range(50):
            for key in ("swarm/agent/0/state", "swarm/reference"):
                payload = msgpack.packb({"k": k, "p": [0.1 * k, 0.0, 1.5]})
                stamp = 1_000_000_000 + k * 20_000_000
                recorder.write(key, payload, stamp, message_type="State" if "state" in key
                               else "Reference", json_schema={"type": "object"})
                sent.append((key, stamp, payload))
    got = list(read_recording(path))
    assert sorted(got) == sorted(sent)
    assert [s for _, s, _ in got] == sorted(s for _, s, _ in got)
    assert msgpack.unpackb(got[-1][2])["k"] == 49
    only = list(read_recording(path, keys=["swarm/reference"]))
    assert len(only) == 50 and {k for k, _, _ in only} == {"swarm/reference"}
    schemas = recording_schemas(path)
    assert schemas["swarm/agent/0/state"] == ("msgpack", "State", "jsonschema")


def test_concurrent_writers_lose_nothing(tmp_path):
    path = tmp_path / "threads.mcap"
    recorder = McapRecorder(path)

    def writer(agent: int) -> None:
        for k in range(200):
            recorder.write(f"swarm/agent/{agent}/status", msgpack.packb([agent, k]), k * 1000)

    threads = [threading.Thread(target=writer, args=(a,)) for a in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    recorder.close()
    recorder.close()   # idempotent
    with pytest.raises(ValueError):
        recorder.write("x", b"\x90", 0)
    decoded = [tuple(msgpack.unpackb(p)) for _, _, p in read_recording(path)]
    assert sorted(decoded) == [(a, k) for a in range(4) for k in range(200)]


def test_plots_write_pngs(tmp_path):
    t = np.linspace(0.0, 90.0, 901)
    errors = 1.2 * np.exp(-t % 30.0 / 3.0)
    out = [tmp_path / n for n in ("err.png", "vel.png", "traj.png")]
    plot_bearing_error(t, errors, [30.0, 60.0], out[0])
    desired = np.stack([np.zeros_like(t), np.sin(t / 5.0), np.zeros_like(t)], axis=1)
    plot_formation_velocity(t, desired, desired + 0.05, out[1])
    paths = {i: np.stack([np.cos(t / 10 + i), np.sin(t / 10 + i), 2 + 0 * t], 1) for i in range(3)}
    plot_trajectories_3d(paths, out[2])
    for png in out:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
