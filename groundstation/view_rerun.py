"""`formation view FILE.mcap --rerun FILE.rrd`: the same scene logged with rerun-sdk.

Rerun's own MCAP importer (`rerun mcap convert`) turns the recording's FrameTransforms and
PosesInFrame into transforms and poses but keeps SceneUpdate as raw protobuf and JSON as raw
bytes (docs/view.md); this writes the scene as Rerun archetypes instead: vehicles (Points3D,
coloured by mode, labelled), bearing rays (LineStrips3D, coloured by error), the ghost, the
predictions, the arena (Boxes3D) and the plots (Scalars), on a `flight_time` timeline (the
recording's log times), with a default blueprint (`blueprint()`): the 3D world beside the
swarm's bearing error and the agents' solve times and deadline misses.
"""

from __future__ import annotations

from collections.abc import Sequence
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
    from rerun.blueprint import Blueprint

# The recording's log time; Rerun's own `log_time` timeline is the time of logging (here, of
# the conversion), so a timeline of that name would be overwritten.
TIMELINE = "flight_time"
PREDICTION = [220, 110, 255]  # the NMPC's predicted positions, violet
# The 3D view's first eye, from the formation's centroid, in units of its radius (the largest
# distance of a vehicle from the centroid, at least 1 m): south-east of it and above; the
# user turns it with the mouse.
EYE_FROM_CENTROID = np.array([1.5, -2.0, 1.3])


def _rgba(colour: RGBA) -> list[int]:
    return [int(round(255 * c)) for c in colour]


def log_scene(rec: RecordingStream, scene: Scene) -> None:
    import rerun as rr

    log = rec.log
    rec.set_time(TIMELINE, timestamp=np.datetime64(scene.stamp_ns, "ns"))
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
                                                  radii=0.02, colors=[PREDICTION]))
    if scene.arena is not None:
        lo, hi = scene.arena
        log("world/arena", rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[[255, 100, 50]]))
    if scene.swarm_error_deg is not None:
        log("plots/swarm/bearing_error_deg", rr.Scalars(scene.swarm_error_deg))


def log_status(rec: RecordingStream, status: m.AgentStatus, stamp_ns: int) -> None:
    import rerun as rr

    rec.set_time(TIMELINE, timestamp=np.datetime64(stamp_ns, "ns"))
    base = f"plots/agent/{status.agent_id}"
    rec.log(f"{base}/solve_ms", rr.Scalars(status.solve_ms))
    rec.log(f"{base}/deadline_misses", rr.Scalars(float(status.deadline_misses)))


def blueprint(agent_ids: Sequence[int], positions: Sequence[np.ndarray]) -> Blueprint:
    """The default layout: the world in 3D (two thirds), looking at the vehicles' `positions`,
    and to its right the swarm's bearing error and each agent's NMPC solve time and deadline
    misses; side panels collapsed."""
    import rerun.blueprint as rrb

    centroid = np.mean(positions, axis=0) if positions else np.zeros(3)
    radius = max([1.0, *(float(np.linalg.norm(q - centroid)) for q in positions)])
    world = rrb.Spatial3DView(
        name="formation (world, ENU)", origin="/world",
        eye_controls=rrb.EyeControls3D(position=centroid + radius * EYE_FROM_CENTROID,
                                       look_target=centroid, eye_up=(0.0, 0.0, 1.0)))

    def per_agent(series: str) -> list[str]:
        return [f"/plots/agent/{i}/{series}" for i in agent_ids]

    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="swarm bearing error (deg)", origin="/plots/swarm"),
        rrb.TimeSeriesView(name="NMPC solve time (ms)", contents=per_agent("solve_ms")),
        rrb.TimeSeriesView(name="deadline misses", contents=per_agent("deadline_misses")))
    return rrb.Blueprint(rrb.Horizontal(world, plots, column_shares=[2, 1]),
                         rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE))


def write_rrd(path: Path, out: Path, arena: tuple[np.ndarray, np.ndarray] | None = None
              ) -> int:
    """Log the scene of recording `path` to `out` (.rrd); returns the scenes logged."""
    import rerun as rr

    rec = rr.RecordingStream("bearing-formations")
    rec.save(str(out))
    state, last, logged, scene = SceneState(arena=arena), None, 0, None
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
            scene = state.scene(stamp_ns)
            log_scene(rec, scene)
            logged += 1
    vehicles = scene.vehicles if scene is not None else ()
    rec.send_blueprint(blueprint(sorted(state.statuses),
                                 [v.position for v in vehicles]))
    rec.flush()
    return logged
