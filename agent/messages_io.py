"""Conversions between protocol messages and the agent core's inputs."""

from __future__ import annotations

import math

import numpy as np

from agent.reference import FormationReference
from formation.trivial import TrivialMotion
from protocol.messages import FormationRef, MotionRef


def yaw_from_desired_bearing(beta_yaw: np.ndarray, offset_world: np.ndarray) -> float | None:
    """psi such that Rz(psi) beta = offset / |offset| in the horizontal plane."""
    if np.hypot(*beta_yaw[:2]) < 1e-6 or np.hypot(*offset_world[:2]) < 1e-6:
        return None
    return math.atan2(offset_world[1], offset_world[0]) - math.atan2(beta_yaw[1], beta_yaw[0])


def reference_from_message(msg: FormationRef) -> FormationReference:
    """The message carries edges, desired bearings and desired positions; each agent's desired
    yaw follows from any of its out-edges (beta_d = Rz(psi_d)^T (p_j - p_i)/d)."""
    positions = {agent_id: np.asarray(msg.desired_positions[k], float)
                 for k, agent_id in enumerate(msg.ids)}
    bearings = {(int(i), int(j)): np.asarray(msg.desired_bearings[k], float)
                for k, (i, j) in enumerate(msg.edges)}
    yaws: dict[int, float] = {}
    for (i, j), beta in bearings.items():
        if i not in yaws:
            yaw = yaw_from_desired_bearing(beta, positions[j] - positions[i])
            if yaw is not None:
                yaws[i] = yaw
    for agent_id in msg.ids:
        yaws.setdefault(agent_id, 0.0)
    return FormationReference(version=msg.version, name=msg.name,
                              edges=tuple((int(i), int(j)) for i, j in msg.edges),
                              desired_bearings=bearings, desired_positions=positions,
                              desired_yaws_rad=yaws)


def scale_from_message(msg: MotionRef) -> float | None:
    """The formation's measured scale (m), None when the ground station has none."""
    return None if msg.scale_m < 0.0 else float(msg.scale_m)


def motion_from_message(msg: MotionRef) -> TrivialMotion:
    vx, vy, vz = (float(v) for v in msg.velocity_world)
    return TrivialMotion(velocity_world=(vx, vy, vz),
                         yaw_rate_rad_s=float(msg.yaw_rate_rad_s),
                         scale_rate_m_s=float(msg.scale_rate_m_s))
