"""DHatMode.SHAPE: every agent's distance to its neighbours from the formation's current
shape, reconstructed from all the bearings it holds (its own and the ones the others
publish, turned to the world by each observer's published yaw) at the formation's measured
scale (formation/shape.py; docs/math.md item 17 (d))."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from agent.reference import FormationReference
from formation.quaternion import rot_z
from formation.shape import shape_from_bearings


def shape_positions(reference: FormationReference, own_id: int, own_yaw_rad: float,
                    own_bearings_yaw: Mapping[int, np.ndarray],
                    others_bearings_yaw: Mapping[tuple[int, int], np.ndarray],
                    yaws_rad: Mapping[int, float], scale_m: float
                    ) -> dict[int, np.ndarray] | None:
    """Positions by agent id (world axes, zero centroid, mean pairwise distance scale_m) from
    the formation's edges that have a bearing and, for another observer, a yaw; None when
    they do not fix the shape."""
    ids = sorted({a for edge in reference.edges for a in edge})
    index = {agent_id: k for k, agent_id in enumerate(ids)}
    bearings: dict[tuple[int, int], np.ndarray] = {}
    for i, j in reference.edges:
        if i == own_id and j in own_bearings_yaw:
            bearings[(index[i], index[j])] = rot_z(own_yaw_rad) @ own_bearings_yaw[j]
        elif (i, j) in others_bearings_yaw and i in yaws_rad:
            bearings[(index[i], index[j])] = rot_z(yaws_rad[i]) @ others_bearings_yaw[(i, j)]
    positions = shape_from_bearings(len(ids), bearings, scale_m)
    if positions is None:
        return None
    return {agent_id: positions[k] for agent_id, k in index.items()}
