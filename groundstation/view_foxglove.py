"""A `Scene` as Foxglove messages: protobuf FrameTransforms, PosesInFrame and SceneUpdate
(the foxglove-sdk schemas), and JSON plot channels, each already encoded with its schema.

- `/tf` (FrameTransforms): world -> agent/<id>, the mocap position and the attitude;
- `/poses/vehicles` (PosesInFrame): every vehicle's pose in `world` (Rerun shows these);
- `/scene/vehicles` (SceneUpdate): a quadrotor in each vehicle's frame, coloured by mode;
- `/scene/bearings` (SceneUpdate): measured bearings, coloured by their error;
- `/scene/ghost` (SceneUpdate): the desired formation at the current centroid, scale, yaw;
- `/scene/trajectories` (SceneUpdate): each agent's NMPC predicted positions;
- `/scene/arena` (SceneUpdate): the arena autopilot's box;
- `/plot/swarm` (JSON formation.SwarmPlot): the swarm's bearing error (normalised, deg);
- `/plot/agent/<id>` (JSON formation.AgentPlot): its status: error, solve time, misses, ages.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import foxglove.messages as fm
import numpy as np

from formation.metrics import error_to_angle_deg
from groundstation.recording import ChannelSchema
from groundstation.view_scene import Ghost, Ray, Scene, VehiclePose
from protocol import messages as m

WORLD = "world"
TF, POSES = "/tf", "/poses/vehicles"
VEHICLES, BEARINGS, GHOST = "/scene/vehicles", "/scene/bearings", "/scene/ghost"
TRAJECTORIES, ARENA = "/scene/trajectories", "/scene/arena"
SWARM_PLOT, AGENT_PLOT = "/plot/swarm", "/plot/agent/{}"
RGBA = tuple[float, float, float, float]

MODE_COLOURS: dict[str, RGBA] = {
    "flying": (0.2, 0.8, 0.3, 1.0), "hover": (0.2, 0.6, 1.0, 1.0),
    "takeoff": (0.3, 0.9, 1.0, 1.0), "hold": (1.0, 0.8, 0.1, 1.0),
    "landing": (1.0, 0.55, 0.1, 1.0), "landed": (0.55, 0.55, 0.55, 1.0),
    "idle": (0.7, 0.7, 0.7, 1.0), "manual": (0.7, 0.3, 1.0, 1.0),
    "emergency": (1.0, 0.1, 0.1, 1.0), "failsafe": (0.9, 0.1, 0.5, 1.0),
}
UNKNOWN: RGBA = (0.9, 0.9, 0.9, 1.0)


def entity_id(kind: str, agent_id: int) -> str:
    return f"{kind}/{agent_id}"


def agent_frame(agent_id: int) -> str:
    return f"agent/{agent_id}"


def error_colour(error_deg: float | None) -> RGBA:
    """Green at 0 deg, yellow at 5 deg (the threshold), red from 20 deg; grey if unknown."""
    if error_deg is None:
        return (0.6, 0.6, 0.6, 0.6)
    if error_deg <= 5.0:
        return (error_deg / 5.0, 0.85, 0.2, 1.0)
    return (1.0, 0.85 * max(0.0, 1.0 - (error_deg - 5.0) / 15.0), 0.2, 1.0)


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _colour(rgba: RGBA) -> fm.Color:
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _v3(p: np.ndarray | tuple[float, float, float]) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _p3(p: np.ndarray) -> fm.Point3:
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _q(q: np.ndarray) -> fm.Quaternion:
    return fm.Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))


def _pose(p: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0) -> fm.Pose:
    return fm.Pose(position=_v3(p), orientation=fm.Quaternion(
        w=math.cos(yaw / 2), z=math.sin(yaw / 2)))


def _line(points: list[np.ndarray], rgba: RGBA, thickness: float,
          kind: fm.LinePrimitiveLineType = fm.LinePrimitiveLineType.LineStrip
          ) -> fm.LinePrimitive:
    return fm.LinePrimitive(type=kind, pose=_pose(), thickness=thickness,
                            points=[_p3(p) for p in points], color=_colour(rgba))


def transforms(scene: Scene) -> fm.FrameTransforms:
    ts = _stamp(scene.stamp_ns)
    return fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=ts, parent_frame_id=WORLD, child_frame_id=agent_frame(v.agent_id),
        translation=_v3(v.position), rotation=_q(v.quaternion)) for v in scene.vehicles])


def poses(scene: Scene) -> fm.PosesInFrame:
    return fm.PosesInFrame(timestamp=_stamp(scene.stamp_ns), frame_id=WORLD, poses=[
        fm.Pose(position=_v3(v.position), orientation=_q(v.quaternion))
        for v in scene.vehicles])


def quadrotor(v: VehiclePose, stamp: fm.Timestamp) -> fm.SceneEntity:
    """Two arms, four rotors and a heading arrow in the vehicle's frame, coloured by mode."""
    rgba = MODE_COLOURS.get(v.mode, UNKNOWN)
    arm = 0.16
    tips = [(arm * math.cos(a), arm * math.sin(a), 0.0) for a in
            (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)]
    return fm.SceneEntity(
        timestamp=stamp, frame_id=agent_frame(v.agent_id), id=entity_id("vehicle", v.agent_id),
        frame_locked=True,
        cubes=[fm.CubePrimitive(pose=_pose(yaw=yaw), size=fm.Vector3(x=2 * arm, y=0.03, z=0.02),
                                color=_colour(rgba)) for yaw in (math.pi / 4, -math.pi / 4)],
        cylinders=[fm.CylinderPrimitive(pose=_pose(t), size=fm.Vector3(x=0.13, y=0.13, z=0.01),
                                        bottom_scale=1.0, top_scale=1.0,
                                        color=_colour((*rgba[:3], 0.6))) for t in tips],
        arrows=[fm.ArrowPrimitive(pose=_pose(), shaft_length=0.18, shaft_diameter=0.015,
                                  head_length=0.06, head_diameter=0.04, color=_colour(rgba))],
        texts=[fm.TextPrimitive(pose=_pose((0.0, 0.0, 0.15)), billboard=True, font_size=14.0,
                                scale_invariant=True, color=_colour(rgba),
                                text=f"{v.agent_id} {v.mode or '?'}")])


def bearing_rays(rays: tuple[Ray, ...], stamp: fm.Timestamp) -> list[fm.SceneEntity]:
    return [fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"bearing/{r.observer}/{r.target}",
                           lines=[_line([r.start, r.end], error_colour(r.error_deg), 0.015)],
                           metadata=[fm.KeyValuePair(key="error_deg", value=(
                               "" if r.error_deg is None else f"{r.error_deg:.2f}"))])
            for r in rays]


def ghost_entity(ghost: Ghost, stamp: fm.Timestamp) -> fm.SceneEntity:
    index = {agent_id: k for k, agent_id in enumerate(ghost.ids)}
    pairs = {tuple(sorted(e)) for e in ghost.edges}
    points = [ghost.positions[index[k]] for pair in sorted(pairs) for k in pair]
    grey: RGBA = (0.85, 0.85, 1.0, 0.35)
    return fm.SceneEntity(
        timestamp=stamp, frame_id=WORLD, id="ghost",
        spheres=[fm.SpherePrimitive(pose=_pose(tuple(p)), size=fm.Vector3(x=0.2, y=0.2, z=0.2),
                                    color=_colour(grey)) for p in ghost.positions],
        lines=[_line(points, grey, 0.01, fm.LinePrimitiveLineType.LineList)] if points else [])


def trajectory_entities(scene: Scene, stamp: fm.Timestamp) -> list[fm.SceneEntity]:
    modes = {v.agent_id: v.mode for v in scene.vehicles}
    return [fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id=entity_id("trajectory", i),
                           lines=[_line(list(p), MODE_COLOURS.get(modes.get(i, ""), UNKNOWN),
                                        0.01)])
            for i, p in scene.trajectories.items()]


def arena_entity(box: tuple[np.ndarray, np.ndarray], stamp: fm.Timestamp) -> fm.SceneEntity:
    lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    corners = [np.array([(lo, hi)[a][0], (lo, hi)[b][1], (lo, hi)[c][2]])
               for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="arena", lines=[_line(
        [corners[k] for e in edges for k in e], (1.0, 0.4, 0.2, 0.8), 0.02,
        fm.LinePrimitiveLineType.LineList)])


class FoxgloveMessage(Protocol):
    def encode(self) -> bytes: ...


@dataclass(frozen=True)
class Encoded:
    topic: str
    data: bytes
    schema: ChannelSchema


def protobuf_schema(cls: Any) -> ChannelSchema:
    """The channel schema of a foxglove-sdk message class (a protobuf FileDescriptorSet)."""
    schema = cls.get_schema()
    return ChannelSchema("protobuf", schema.name, schema.encoding, bytes(schema.data))


PROTOBUF_TOPICS: dict[str, Any] = {
    TF: fm.FrameTransforms, POSES: fm.PosesInFrame, VEHICLES: fm.SceneUpdate,
    BEARINGS: fm.SceneUpdate, GHOST: fm.SceneUpdate, TRAJECTORIES: fm.SceneUpdate,
    ARENA: fm.SceneUpdate}
"""The scene's protobuf topics and their message classes (a live server advertises these)."""


def protobuf(topic: str, msg: FoxgloveMessage, cls: Any) -> Encoded:
    return Encoded(topic, msg.encode(), protobuf_schema(cls))


def json_message(topic: str, name: str, value: dict[str, Any]) -> Encoded:
    props = {k: {"type": "object" if isinstance(v, dict) else
                 "string" if isinstance(v, str) else "number"} for k, v in value.items()}
    schema = {"type": "object", "title": name, "properties": props}
    return Encoded(topic, json.dumps(value).encode(),
                   ChannelSchema("json", name, "jsonschema", json.dumps(schema).encode()))


def pose_messages(scene: Scene) -> Iterator[Encoded]:
    """At the mocap rate: the transform tree and the poses."""
    yield protobuf(TF, transforms(scene), fm.FrameTransforms)
    yield protobuf(POSES, poses(scene), fm.PosesInFrame)
    error = scene.swarm_error
    if error is not None:
        yield json_message(SWARM_PLOT, "formation.SwarmPlot", {
            "bearing_error": error, "bearing_error_deg": scene.swarm_error_deg,
            "visible": len(scene.vehicles)})


def scene_messages(scene: Scene) -> Iterator[Encoded]:
    """At the scene rate: the models, rays, ghost, predictions and arena."""
    ts = _stamp(scene.stamp_ns)
    yield protobuf(VEHICLES, fm.SceneUpdate(entities=[quadrotor(v, ts) for v in scene.vehicles]),
                   fm.SceneUpdate)
    yield protobuf(BEARINGS, fm.SceneUpdate(
        deletions=[fm.SceneEntityDeletion(timestamp=ts, type=fm.SceneEntityDeletionType.All)],
        entities=bearing_rays(scene.rays, ts)), fm.SceneUpdate)
    if scene.ghost is not None:
        yield protobuf(GHOST, fm.SceneUpdate(entities=[ghost_entity(scene.ghost, ts)]),
                       fm.SceneUpdate)
    if scene.trajectories:
        yield protobuf(TRAJECTORIES, fm.SceneUpdate(entities=trajectory_entities(scene, ts)),
                       fm.SceneUpdate)
    if scene.arena is not None:
        yield protobuf(ARENA, fm.SceneUpdate(entities=[arena_entity(scene.arena, ts)]),
                       fm.SceneUpdate)


def agent_plot(status: m.AgentStatus) -> Encoded:
    """An agent's status as numbers a Plot panel draws (bearing_error -1: unknown)."""
    return json_message(AGENT_PLOT.format(status.agent_id), "formation.AgentPlot", {
        "mode": status.mode, "bearing_error": status.bearing_error,
        "bearing_error_deg": (float(error_to_angle_deg(status.bearing_error))
                              if status.bearing_error >= 0 else -1.0),
        "solve_ms": status.solve_ms, "deadline_misses": status.deadline_misses,
        "dropped_messages": status.dropped_messages,
        "rejected_messages": status.rejected_messages, "loop_slipped_s": status.loop_slipped_s,
        "data_ages_s": dict(status.data_ages_s)})
