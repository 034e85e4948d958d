"""The swarm's 3D scene, built from its own key space (read-only, viewer-neutral).

`SceneState` takes decoded protocol messages (mocap truth, vehicle attitudes, the bearings
each agent measured, the formation reference, statuses, NMPC predictions) and `scene()` gives
a `Scene`: plain arrays in world ENU that the Foxglove (view_foxglove.py) and Rerun
(view_rerun.py) writers draw. Positions are the mocap truth; a vehicle's attitude is its
sim/<id>/state quaternion when one has arrived, else its mocap yaw.

Ghost: the desired formation (gs/formation desired_positions) moved onto the current
centroid, scaled to the current formation scale (formation.trivial.formation_scale, the mean
inter-agent distance) and turned about z by the least-squares yaw that best matches the
current positions: the trivial motions (12) the bearing formation is invariant to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from formation.metrics import edge_bearing_errors, error_to_angle_deg, frame_error_by_ids
from formation.quaternion import rot_z
from formation.trivial import formation_scale
from protocol import keys
from protocol import messages as m

SCENE_KINDS = frozenset({keys.Kind.SIM_MOCAP, keys.Kind.SIM_BEARINGS, keys.Kind.AGENT_BEARINGS,
                         keys.Kind.AGENT_STATUS, keys.Kind.AGENT_TRAJECTORY,
                         keys.Kind.GS_FORMATION})
"""The kinds the scene reads; a viewer decodes nothing else."""


@dataclass(frozen=True)
class VehiclePose:
    agent_id: int
    position: np.ndarray
    """(3,) m, world ENU."""
    quaternion: np.ndarray
    """(4,) [qw, qx, qy, qz], body -> world."""
    mode: str
    """The agent's mode from its last status ('' before any)."""


@dataclass(frozen=True)
class Ray:
    """A measured bearing drawn from its observer, as long as the true distance."""

    observer: int
    target: int
    start: np.ndarray
    end: np.ndarray
    error_deg: float | None
    """Angle to the desired bearing of the edge; None if the edge is not in the formation."""


@dataclass(frozen=True)
class Ghost:
    ids: tuple[int, ...]
    positions: np.ndarray
    """(n, 3) the desired formation aligned to the current centroid, scale and yaw."""
    edges: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Scene:
    stamp_ns: int
    vehicles: tuple[VehiclePose, ...]
    rays: tuple[Ray, ...]
    ghost: Ghost | None
    trajectories: dict[int, np.ndarray]
    """Agent id -> (N, 3) predicted positions, world ENU."""
    arena: tuple[np.ndarray, np.ndarray] | None
    """(box min, box max) m, when an arena autopilot box is known."""
    swarm_error: float | None
    """formation.metrics.frame_error of the mocap frame against the formation."""
    formation_name: str = ""

    @property
    def swarm_error_deg(self) -> float | None:
        return None if self.swarm_error is None else float(error_to_angle_deg(self.swarm_error))


def yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def align_ghost(desired: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Desired positions moved to the current centroid, scale and least-squares yaw."""
    desired, current = np.asarray(desired, float), np.asarray(current, float)
    d0, c0 = desired - desired.mean(axis=0), current - current.mean(axis=0)
    scale = formation_scale(current) / max(formation_scale(desired), 1e-9)
    cross = float(np.sum(d0[:, 0] * c0[:, 1] - d0[:, 1] * c0[:, 0]))
    dot = float(np.sum(d0[:, 0] * c0[:, 0] + d0[:, 1] * c0[:, 1]))
    yaw = math.atan2(cross, dot) if abs(cross) + abs(dot) > 1e-12 else 0.0
    return current.mean(axis=0) + scale * d0 @ rot_z(yaw).T


@dataclass
class SceneState:
    """The latest of every message the scene needs; `ingest` them, then `scene()`."""

    arena: tuple[np.ndarray, np.ndarray] | None = None
    mocap: m.MocapFrame | None = None
    formation: m.FormationRef | None = None
    attitudes: dict[int, np.ndarray] = field(default_factory=dict)
    bearings: dict[int, m.AgentBearings] = field(default_factory=dict)
    statuses: dict[int, m.AgentStatus] = field(default_factory=dict)
    trajectories: dict[int, m.AgentTrajectory] = field(default_factory=dict)

    def ingest(self, msg: m.Message) -> None:
        if isinstance(msg, m.MocapFrame):
            self.mocap = msg
        elif isinstance(msg, m.SimBearings):
            if msg.has_state:  # the simulator's sensor frame (the mocap bridge's has none)
                self.attitudes[msg.agent_id] = np.asarray(msg.quaternion)
        elif isinstance(msg, m.AgentBearings):
            self.bearings[msg.agent_id] = msg
        elif isinstance(msg, m.AgentStatus):
            self.statuses[msg.agent_id] = msg
        elif isinstance(msg, m.AgentTrajectory):
            self.trajectories[msg.agent_id] = msg
        elif isinstance(msg, m.FormationRef):
            self.formation = msg

    def positions(self) -> dict[int, tuple[np.ndarray, float]]:
        """Agent id -> (position, yaw) of the vehicles the last mocap frame saw."""
        if self.mocap is None:
            return {}
        return {i: (np.asarray(p), float(y)) for i, p, y in
                zip(self.mocap.ids, self.mocap.positions, self.mocap.yaws)}

    def vehicles(self) -> tuple[VehiclePose, ...]:
        out = []
        for agent_id, (p, yaw) in sorted(self.positions().items()):
            q = self.attitudes.get(agent_id, yaw_quaternion(yaw))
            status = self.statuses.get(agent_id)
            out.append(VehiclePose(agent_id, p, q, status.mode if status else ""))
        return tuple(out)

    def desired_bearing(self, i: int, j: int) -> np.ndarray | None:
        ref = self.formation
        if ref is None or (i, j) not in ref.edges:
            return None
        return np.asarray(ref.desired_bearings)[ref.edges.index((i, j))]

    def rays(self) -> tuple[Ray, ...]:
        seen = self.positions()
        out = []
        for i, msg in sorted(self.bearings.items()):
            if i not in seen:
                continue
            p_i, yaw_i = seen[i]
            for j, b in zip(msg.targets, np.asarray(msg.bearings)):
                length = float(np.linalg.norm(seen[j][0] - p_i)) if j in seen else 1.0
                desired = self.desired_bearing(i, j)
                error = None if desired is None else float(
                    error_to_angle_deg(edge_bearing_errors(b, desired)))
                out.append(Ray(i, j, p_i, p_i + length * (rot_z(yaw_i) @ b), error))
        return tuple(out)

    def ghost(self) -> Ghost | None:
        ref, seen = self.formation, self.positions()
        if ref is None or len(ref.ids) < 2 or not set(ref.ids) <= set(seen):
            return None
        current = np.array([seen[i][0] for i in ref.ids])
        return Ghost(ref.ids, align_ghost(np.asarray(ref.desired_positions), current), ref.edges)

    def world_trajectories(self) -> dict[int, np.ndarray]:
        seen = self.positions()
        return {i: seen[i][0] + np.asarray(t.positions_yaw) @ rot_z(t.yaw_rad).T
                for i, t in sorted(self.trajectories.items()) if i in seen}

    def swarm_error(self) -> float | None:
        ref, frame = self.formation, self.mocap
        if ref is None or frame is None or not ref.edges:
            return None
        return frame_error_by_ids(frame.ids, frame.positions, frame.yaws, ref.ids, ref.edges,
                                  np.asarray(ref.desired_bearings))

    def scene(self, stamp_ns: int) -> Scene:
        return Scene(stamp_ns, self.vehicles(), self.rays(), self.ghost(),
                     self.world_trajectories(), self.arena, self.swarm_error(),
                     self.formation.name if self.formation else "")


def arena_box(box_min_m: tuple[float, float, float], box_max_m: tuple[float, float, float]
              ) -> tuple[np.ndarray, np.ndarray]:
    """An arena autopilot's box (groundstation.autopilot.ArenaConfig) for the scene."""
    return np.asarray(box_min_m, float), np.asarray(box_max_m, float)
