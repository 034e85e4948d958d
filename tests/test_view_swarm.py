"""`formation swarm --view --record` end to end: a 3-agent simulated swarm, a real Foxglove
WebSocket client on the live view while it flies, then its recording read with the mcap
reader and mcap-protobuf-support's decoder (every scene message decodes, frame ids agree,
timestamps increase per channel, the poses are the raw mocap's) and still plotted/reported.
"""

from __future__ import annotations

import os
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from groundstation.flight_log import load_flight
from groundstation.recording import read_recording, recording_schemas
from launcher.swarm import formation_command
from protocol import keys
from protocol import messages as m
from protocol.codec import decode
from tests.conftest import REPO, free_port
from tests.test_view_live import FoxgloveClient

pytestmark = pytest.mark.serial

ENV = dict(os.environ, PYTHONUNBUFFERED="1")
SWARM = "viewed"


@pytest.mark.slow
def test_swarm_view_and_record_give_a_live_scene_and_a_foxglove_recording(tmp_path: Path):
    recording, ws_port = tmp_path / "flight.mcap", free_port()
    swarm = subprocess.Popen(formation_command(
        "swarm", "--agents", "3", "--vehicle", "zenoh", "--swarm", SWARM, "--duration", "12",
        "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--view", "--view-port",
        str(ws_port), "--record", "--record-to", str(recording), "--log-dir",
        str(tmp_path / "logs")), cwd=REPO, env=ENV, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    client = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}", timeout_s=180.0)
        client.wait_for_topics({"/tf", "/scene/vehicles", "/scene/bearings", "/plot/swarm"},
                               timeout_s=180.0)
        client.subscribe({"/tf", "/scene/vehicles", "/scene/bearings", "/scene/trajectories",
                          "/plot/swarm"})
        live = client.collect(4.0, until={"/scene/trajectories", "/plot/swarm"}, max_s=12.0)
    finally:
        if client is not None:
            client.close()
        out, _ = swarm.communicate(timeout=240)
    assert swarm.returncode == 0, out[-3000:]
    assert f"view: Foxglove WebSocket on ws://127.0.0.1:{ws_port}" in out
    # live: a frame per vehicle, quadrotors, bearing rays and predictions while it flies
    assert len(live["/tf"]) >= 20, {t: len(v) for t, v in live.items()}
    assert {t.child_frame_id for t in live["/tf"][-1][1].transforms} == \
        {"agent/0", "agent/1", "agent/2"}
    assert {e.frame_id for e in live["/scene/vehicles"][-1][1].entities} == \
        {"agent/0", "agent/1", "agent/2"}
    assert len(live["/scene/bearings"][-1][1].entities) >= 3
    if not (live["/scene/trajectories"] and live["/plot/swarm"]):  # in full, not truncated
        pytest.fail(f"counts {({t: len(v) for t, v in live.items()})}; the server's other ops "
                    f"{client.notices if client else []}; swarm output: {out[-3000:]}")
    check_recording(recording)


def check_recording(recording: Path) -> None:
    schemas = recording_schemas(recording)
    scene = sorted(t for t, (enc, _, _) in schemas.items() if enc == "protobuf")
    assert {"/tf", "/poses/vehicles", "/scene/vehicles", "/scene/bearings", "/scene/ghost",
            "/scene/trajectories"} <= set(scene)
    assert all(schemas[t][1].startswith("foxglove.") for t in scene)
    stamps: dict[str, list[int]] = defaultdict(list)
    tf_at: dict[int, dict[str, np.ndarray]] = {}
    frames: set[str] = set()
    with open(recording, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _s, channel, message, proto in reader.iter_decoded_messages(topics=scene):
            stamps[channel.topic].append(message.log_time)
            if channel.topic == "/tf":
                tf_at[message.log_time] = {t.child_frame_id: np.array(
                    [t.translation.x, t.translation.y, t.translation.z])
                    for t in proto.transforms}
                assert {t.parent_frame_id for t in proto.transforms} == {"world"}
                frames |= set(tf_at[message.log_time])
            elif channel.topic == "/scene/vehicles":
                assert {e.frame_id for e in proto.entities} <= frames
    for topic, series in stamps.items():
        assert series == sorted(series), topic
    assert frames == {"agent/0", "agent/1", "agent/2"}
    # the poses are the raw mocap frames at the same log times
    matched = 0
    for _key, stamp_ns, payload in read_recording(recording, keys=[keys.sim_mocap(SWARM)]):
        mocap = decode(payload, m.MocapFrame)
        if stamp_ns in tf_at:
            for agent_id, p in zip(mocap.ids, np.asarray(mocap.positions)):
                assert np.allclose(tf_at[stamp_ns][f"agent/{agent_id}"], p)
            matched += 1
    assert matched == len(tf_at) > 100
    log = load_flight(recording)
    assert log.undecodable == 0 and len(log.mocap) > 100
    assert log.metadata["recorder"]["undecodable"] == "0"
    assert int(log.metadata["recorder"]["scene_messages"]) > 0
    plotted = subprocess.run(formation_command("report", str(recording)), cwd=REPO, env=ENV,
                             capture_output=True, text=True, timeout=120)
    assert plotted.returncode == 0, plotted.stderr
