"""`formation view FILE.mcap --rerun FILE.rrd`: the same scene logged with rerun-sdk.

Rerun's own MCAP importer (`rerun mcap convert`) turns the recording's FrameTransforms and
PosesInFrame into transforms and poses but keeps SceneUpdate as raw protobuf and JSON as raw
bytes (docs/view.md); this writes the scene as Rerun archetypes instead: vehicles (Points3D,
coloured by mode, labelled), bearing rays (LineStrips3D, coloured by error), the ghost, the
predictions, the arena (Boxes3D) and the plots (Scalars), on a `log_time` timeline.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from groundstation.recording import read_recording
from groundstation.view_feed import SCENE_HZ
from groundstation.view_foxglove import MODE_COLOURS, RGBA, UNKNOWN, error_colour
from groundstation.view_scene import SCENE_KINDS, Scene, SceneState
from protocol import keys
from protocol import messages as m
from protocol.codec import decode
from protocol.errors import ProtocolError

if TYPE_CHECKING:
    from rerun import RecordingStream


def _rgba(colour: RGBA) -> list[int]:
    return [int(round(255 * c)) for c in colour]


def log_scene(rec: RecordingStream, scene: Scene) -> None:
    import rerun as rr

    log = rec.log
    rec.set_time("log_time", timestamp=np.datetime64(scene.stamp_ns, "ns"))
    if scene.vehicles:
        log("world/vehicles", rr.Points3D(
            [v.position for v in scene.vehicles], radii=0.12,
            colors=[_rgba(MODE_COLOURS.get(v.mode, UNKNOWN)) for v in scene.vehicles],
            labels=[f"{v.agent_id} {v.mode or '?'}" for v in scene.vehicles]))
    log("world/bearings", rr.LineStrips3D([[r.start, r.end] for r in scene.rays], radii=0.01,
                                          colors=[_rgba(error_colour(r.error_deg))
                                                  for r in scene.rays]))
    if scene.ghost is not None:
        log("world/ghost", rr.Points3D(scene.ghost.positions, radii=0.1,
                                       colors=[[220, 220, 255, 90]]))
    if scene.trajectories:
        log("world/trajectories", rr.LineStrips3D(list(scene.trajectories.values()),
                                                  radii=0.008))
    if scene.arena is not None:
        lo, hi = scene.arena
        log("world/arena", rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[[255, 100, 50]]))
    if scene.swarm_error_deg is not None:
        log("plots/swarm/bearing_error_deg", rr.Scalars(scene.swarm_error_deg))


def log_status(rec: RecordingStream, status: m.AgentStatus, stamp_ns: int) -> None:
    import rerun as rr

    rec.set_time("log_time", timestamp=np.datetime64(stamp_ns, "ns"))
    base = f"plots/agent/{status.agent_id}"
    rec.log(f"{base}/solve_ms", rr.Scalars(status.solve_ms))
    rec.log(f"{base}/deadline_misses", rr.Scalars(float(status.deadline_misses)))


def write_rrd(path: Path, out: Path, arena: tuple[np.ndarray, np.ndarray] | None = None
              ) -> int:
    """Log the scene of recording `path` to `out` (.rrd); returns the scenes logged."""
    import rerun as rr

    rec = rr.RecordingStream("bearing-formations")
    rec.save(str(out))
    state, last, logged = SceneState(arena=arena), None, 0
    period = int(1e9 / SCENE_HZ)
    for key, stamp_ns, payload in read_recording(path):
        try:
            if keys.parse_key(key)[0] not in SCENE_KINDS:
                continue
            msg = decode(payload)
        except ProtocolError:
            continue
        state.ingest(msg)
        if isinstance(msg, m.AgentStatus):
            log_status(rec, msg, stamp_ns)
        elif isinstance(msg, m.MocapFrame) and (last is None or stamp_ns - last >= period):
            last = stamp_ns
            log_scene(rec, state.scene(stamp_ns))
            logged += 1
    rec.flush()
    return logged
