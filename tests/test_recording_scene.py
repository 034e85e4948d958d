"""The scene channels of a recording, read back with third-party readers: the mcap reader with
mcap-protobuf-support's decoder, JSON, and Rerun's own MCAP importer (`rerun mcap convert`).

The raw recording is made of real protocol messages (encoded as they cross Zenoh) for a
formation that flies a known path, converted with `formation view FILE --out`, and the
decoded poses, rays and ghost are checked against that path.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from formation.spec import load_formation, resolve_formation
from groundstation.flight_log import load_flight
from groundstation.recording import McapRecorder, recording_schemas
from launcher.swarm import formation_command
from protocol import keys
from protocol import messages as m
from protocol.codec import encode

SPEC = load_formation(resolve_formation("fig4-3"))
SWARM = "scene"
T0_NS = 1_800_000_000 * 10**9
FRAMES = 60
DT_NS = 33_000_000
REPO = Path(__file__).resolve().parents[1]
ARENA = REPO / "deploy" / "groundstation" / "arena-demo.toml"


def truth(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame k: the formation 1.5x its size, turned 0.3 rad, drifting along x; yaws turned."""
    c, s = math.cos(0.3), math.sin(0.3)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centred = SPEC.positions - SPEC.positions.mean(axis=0)
    return (1.5 * centred @ rz.T + np.array([0.05 * k, 1.0, 2.0]),
            np.asarray(SPEC.yaws_rad) + 0.3)


def write_raw(path: Path) -> None:
    """A raw recording as the swarm recorder writes it: msgpack payloads on their keys."""
    seq = iter(range(10**6))

    def header(sender: str, ns: int) -> dict:
        return {"sender": sender, "seq": next(seq), "stamp_s": ns * 1e-9}

    with McapRecorder(path, metadata={"swarm": SWARM}) as rec:
        ref = m.FormationRef(version=0, name=SPEC.name, ids=tuple(SPEC.ids),
                             edges=tuple(SPEC.edge_ids()), desired_bearings=SPEC.desired_bearings(),
                             desired_positions=SPEC.positions, scale=1.0, **header("gs", T0_NS))
        rec.write(keys.gs_formation(SWARM), encode(ref), T0_NS, message_type="FormationRef")
        for k in range(FRAMES):
            ns = T0_NS + (k + 1) * DT_NS
            p, yaws = truth(k)
            frame = m.MocapFrame(ids=tuple(SPEC.ids), positions=p, yaws=yaws, missing=(),
                                 **header("sim", ns))
            for i, agent_id in enumerate(SPEC.ids):
                targets = tuple(SPEC.ids[j] for j in SPEC.out_neighbours(i))
                world = [p[SPEC.ids.index(t)] - p[i] for t in targets]
                c, s = math.cos(-yaws[i]), math.sin(-yaws[i])
                rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                bearings = np.array([rot @ (w / np.linalg.norm(w)) for w in world])
                msgs: list[tuple[str, m.Message]] = [
                    (keys.agent_bearings(SWARM, agent_id), m.AgentBearings(
                        agent_id=agent_id, yaw_rad=float(yaws[i]), yaw_rate_rad_s=0.0,
                        targets=targets, bearings=bearings,
                        measured_stamp_s=np.full(len(targets), ns * 1e-9),
                        **header(f"agent/{agent_id}", ns))),
                    (keys.agent_trajectory(SWARM, agent_id), m.AgentTrajectory(
                        agent_id=agent_id, positions_yaw=np.outer(np.arange(5), [0.1, 0, 0]),
                        yaw_rad=float(yaws[i]), **header(f"agent/{agent_id}", ns)))]
                if k % 6 == 0:
                    msgs.append((keys.agent_status(SWARM, agent_id), m.AgentStatus(
                        agent_id=agent_id, mode="flying", controller="mpc", solve_ms=1.0 + k,
                        iterations=1, solver_status="ok", deadline_misses=k, rejected_messages=0,
                        dropped_messages=0, data_ages_s={"mocap": 0.01}, bearing_error=0.0,
                        battery_fraction=-1.0, link_ok=True, **header(f"agent/{agent_id}", ns))))
                for key, msg in msgs:
                    rec.write(key, encode(msg), ns, message_type=type(msg).__name__)
            rec.write(keys.sim_mocap(SWARM), encode(frame), ns, message_type="MocapFrame")
        rec.write(keys.sim_mocap(SWARM), b"\x93garbage", T0_NS + (FRAMES + 1) * DT_NS)


def frame_at(log_time_ns: int) -> int:
    """The mocap frame k written at this log time."""
    k, rest = divmod(log_time_ns - T0_NS, DT_NS)
    assert rest == 0
    return k - 1


def decoded(path: Path) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time, decoded message)] of every non-msgpack channel, decoded by the
    third-party readers: protobuf through mcap-protobuf-support, JSON through json."""
    out: dict[str, list[tuple[int, object]]] = defaultdict(list)
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                assert schema is not None and schema.encoding == "jsonschema"
                out[channel.topic].append((message.log_time, json.loads(message.data)))
        stream.seek(0)
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        topics = [t for t, (enc, _, _) in recording_schemas(path).items() if enc == "protobuf"]
        for _schema, channel, message, proto in reader.iter_decoded_messages(topics=topics):
            out[channel.topic].append((message.log_time, proto))
    return out


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("scene")
    raw, out = folder / "raw.mcap", folder / "raw-view.mcap"
    write_raw(raw)
    run = subprocess.run(formation_command("view", str(raw), "--arena", str(ARENA)), cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert out.exists() and "scene messages" in run.stdout, run.stdout
    return raw, out


def test_every_scene_message_decodes_to_the_poses_written(converted):
    _raw, out = converted
    schemas = recording_schemas(out)
    assert schemas["/tf"] == ("protobuf", "foxglove.FrameTransforms", "protobuf")
    assert schemas["/scene/vehicles"] == ("protobuf", "foxglove.SceneUpdate", "protobuf")
    assert schemas["/plot/agent/0"] == ("json", "formation.AgentPlot", "jsonschema")
    got = decoded(out)
    assert len(got["/tf"]) == FRAMES and len(got["/poses/vehicles"]) == FRAMES
    for k, (_t, msg) in enumerate(got["/tf"]):
        p, yaws = truth(k)
        frames = {tf.child_frame_id: tf for tf in msg.transforms}  # type: ignore[attr-defined]
        assert set(frames) == {f"agent/{i}" for i in SPEC.ids}
        for i, agent_id in enumerate(SPEC.ids):
            tf = frames[f"agent/{agent_id}"]
            assert tf.parent_frame_id == "world"
            t = tf.translation
            assert np.allclose([t.x, t.y, t.z], p[i])
            q = tf.rotation
            assert math.isclose(2 * math.atan2(q.z, q.w), yaws[i], abs_tol=1e-9)
    for topic, series in got.items():
        stamps = [t for t, _ in series]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), topic
    vehicles = got["/scene/vehicles"]
    assert 15 <= len(vehicles) <= FRAMES // 3 + 1  # 10 Hz of a 30 Hz mocap
    entity = vehicles[-1][1].entities[0]  # type: ignore[attr-defined]
    assert entity.frame_id == "agent/0" and entity.frame_locked and entity.texts[0].text == \
        "0 flying"


def test_rays_ghost_trajectories_and_plots_are_where_the_formation_is(converted):
    got = decoded(converted[1])
    stamp, update = got["/scene/bearings"][-1]
    p, _ = truth(frame_at(stamp))
    rays = update.entities  # type: ignore[attr-defined]
    assert len(rays) == len(SPEC.edge_ids())
    for ray in rays:
        _, i, j = ray.id.split("/")
        a, b = ray.lines[0].points
        assert np.allclose([a.x, a.y, a.z], p[SPEC.ids.index(int(i))])
        assert np.allclose([b.x, b.y, b.z], p[SPEC.ids.index(int(j))], atol=1e-9)
        assert float(ray.metadata[0].value) < 1e-3  # measured = desired: the shape is right
    assert got["/scene/ghost"][-1][0] == stamp
    ghost = got["/scene/ghost"][-1][1].entities[0]  # type: ignore[attr-defined]
    centres = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                        for s in ghost.spheres])
    assert np.allclose(centres, p, atol=1e-9)  # scaled 1.5, turned 0.3 rad, moved: found
    traj = got["/scene/trajectories"][-1][1].entities[0]  # type: ignore[attr-defined]
    assert len(traj.lines[0].points) == 5
    arena = got["/scene/arena"][-1][1].entities[0]  # type: ignore[attr-defined]
    assert len(arena.lines[0].points) == 24  # 12 edges of the box
    swarm = got["/plot/swarm"]
    assert len(swarm) == FRAMES and all(v["bearing_error"] < 1e-9 for _, v in swarm)  # type: ignore[index]
    agent = [v for _, v in got["/plot/agent/1"]]
    assert [a["solve_ms"] for a in agent] == [1.0 + k for k in range(0, FRAMES, 6)]  # type: ignore[index]


def test_the_converted_recording_still_plots_and_reports(converted):
    raw, out = converted
    for path in (raw, out):
        log = load_flight(path)
        assert len(log.mocap) == FRAMES and log.undecodable == 1  # the garbage payload
        assert sorted(log.statuses) == list(SPEC.ids)


@pytest.mark.skipif(shutil.which("rerun") is None and not (
    Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun").exists(),
    reason="rerun-sdk not installed")
def test_rerun_imports_the_transforms_and_poses(converted, tmp_path):
    rerun = shutil.which("rerun") or str(REPO / ".venv" / "bin" / "rerun")
    rrd = tmp_path / "view.rrd"
    convert = subprocess.run([rerun, "mcap", "convert", str(converted[1]), "-o", str(rrd)],
                             capture_output=True, text=True, timeout=120)
    assert convert.returncode == 0, convert.stderr
    printed = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True,
                             timeout=120)
    assert printed.returncode == 0, printed.stderr
    lines = printed.stdout.splitlines()
    tf = [line for line in lines if " - /tf - " in line and "Transform3D:translation" in line]
    poses = [line for line in lines if " - /poses/vehicles - " in line
             and "InstancePoses3D:translations" in line]
    assert tf and poses, printed.stdout[-3000:]
    assert sum(rows(line) for line in poses) == FRAMES, poses


def rows(line: str) -> int:
    """The row count of a `rerun rrd print` chunk line ("... with 60 rows (...)")."""
    return int(line.split(" with ", 1)[1].split(" ", 1)[0])


def test_view_rerun_logs_the_scene_as_rerun_archetypes(converted, tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "scene.rrd"
    run = subprocess.run(formation_command("view", str(converted[0]), "--out",
                                           str(tmp_path / "v.mcap"), "--rerun", str(rrd),
                                           "--arena", str(ARENA)),
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    rerun = shutil.which("rerun") or str(REPO / ".venv" / "bin" / "rerun")
    printed = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True, text=True,
                             timeout=120)
    assert printed.returncode == 0, printed.stderr
    lines = printed.stdout.splitlines()
    for path, column in (("/world/vehicles", "Points3D:positions"),
                         ("/world/bearings", "LineStrips3D:strips"),
                         ("/world/ghost", "Points3D:positions"),
                         ("/world/arena", "Boxes3D:"),
                         ("/plots/swarm/bearing_error_deg", "Scalars:scalars"),
                         ("/plots/agent/0/solve_ms", "Scalars:scalars")):
        assert any(f" - {path} - " in line and column in line for line in lines), (
            path, printed.stdout[-3000:])


def test_view_rerun_stamps_the_scene_with_the_recordings_log_times(converted, tmp_path):
    """Rerun's own `log_time` timeline is the wall clock of the conversion; the scene's
    `flight_time` timeline carries the recording's log times (read back by `rerun rrd print`)."""
    pytest.importorskip("rerun")
    rrd = tmp_path / "scene.rrd"
    run = subprocess.run(formation_command("view", str(converted[0]), "--out",
                                           str(tmp_path / "v.mcap"), "--rerun", str(rrd)),
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    rerun = shutil.which("rerun") or str(REPO / ".venv" / "bin" / "rerun")
    printed = subprocess.run([rerun, "rrd", "print", "-vvv", str(rrd)], capture_output=True,
                             text=True, timeout=120)
    assert printed.returncode == 0, printed.stderr
    stamps = column_values(printed.stdout, "/plots/agent/0/solve_ms", "flight_time")
    expected = [T0_NS + (k + 1) * DT_NS for k in range(0, FRAMES, 6)]
    assert sorted(int(np.datetime64(s, "ns").astype(np.int64)) for s in stamps) == expected


def column_values(printed: str, entity: str, column: str) -> list[str]:
    """The `column` cells of every row of `entity`'s chunks in `rerun rrd print -vvv`."""
    values: list[str] = []
    current, index = None, None
    for line in printed.splitlines():
        if line.startswith("Chunk("):
            current, index = line.split(" - ")[1].strip(), None
        cells = [c.strip(" │") for c in line.split("┆")]
        if current != entity or len(cells) < 2:
            continue
        if index is None and column in cells:
            index = cells.index(column)
        elif index is not None and cells[0].startswith("row_"):
            values.append(cells[index])
    return values
