"""What the ground station tells an agent: its desired bearings and the trivial motion."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from formation.quaternion import rot_z
from formation.spec import FormationSpec
from formation.trivial import formation_scale
from formation.yaw_tree import yaw_tree_parents


@dataclass(frozen=True)
class FormationReference:
    """A formation as an agent sees it: edges by agent id, desired bearings, desired poses."""

    version: int
    name: str
    edges: tuple[tuple[int, int], ...]
    desired_bearings: dict[tuple[int, int], np.ndarray] = field(repr=False)
    """Desired beta_ij in i's yaw frame, per edge (i, j) of agent ids."""
    desired_positions: dict[int, np.ndarray] = field(repr=False)
    desired_yaws_rad: dict[int, float] = field(repr=False)
    _offsets: dict[int, np.ndarray] = field(default_factory=dict, init=False, repr=False,
                                            compare=False)
    """offset_from_centroid_yaw's cache."""
    _distances: dict[tuple[int, int], float] = field(default_factory=dict, init=False,
                                                      repr=False, compare=False)
    """desired_distance's cache."""

    def out_neighbours(self, agent_id: int) -> list[int]:
        return [j for i, j in self.edges if i == agent_id]

    def in_neighbours(self, agent_id: int) -> list[int]:
        return [i for i, j in self.edges if j == agent_id]

    def desired_distance(self, i: int, j: int) -> float:
        if (i, j) not in self._distances:
            self._distances[(i, j)] = float(np.linalg.norm(self.desired_positions[j]
                                                           - self.desired_positions[i]))
        return self._distances[(i, j)]

    def offset_from_centroid_yaw(self, agent_id: int) -> np.ndarray:
        """The documented estimate of r_i = p_i - c_F for (12), in i's yaw frame.

        Agents know no absolute positions. At the desired formation, r_i expressed in i's yaw
        frame is Rz(psi_d_i)^T (p_d_i - c_d), whatever the formation's overall yaw; the
        estimate is exact once the bearings converge (at the desired scale).
        """
        if agent_id not in self._offsets:
            centroid = np.mean(list(self.desired_positions.values()), axis=0)
            offset_world = self.desired_positions[agent_id] - centroid
            self._offsets[agent_id] = rot_z(self.desired_yaws_rad[agent_id]).T @ offset_world
        return self._offsets[agent_id]

    @cached_property
    def _scale(self) -> float:
        return float(formation_scale(np.array(list(self.desired_positions.values()))))

    def desired_scale(self) -> float:
        return self._scale

    @cached_property
    def _yaw_parents(self) -> dict[int, int]:
        return yaw_tree_parents(sorted(self.desired_positions), self.edges)

    def yaw_parent(self, agent_id: int) -> int | None:
        """This agent's parent in the formation's yaw tree (formation/yaw_tree.py)."""
        return self._yaw_parents.get(agent_id)

    def desired_relative_yaw(self, agent_id: int, other: int) -> float:
        """psi_d_other - psi_d_agent."""
        return self.desired_yaws_rad[other] - self.desired_yaws_rad[agent_id]


def reference_from_spec(spec: FormationSpec, version: int = 1) -> FormationReference:
    desired = spec.desired_bearings()
    edges = tuple(spec.edge_ids())
    return FormationReference(
        version=version,
        name=spec.name,
        edges=edges,
        desired_bearings={edge: desired[k] for k, edge in enumerate(edges)},
        desired_positions={agent_id: spec.positions[k] for k, agent_id in enumerate(spec.ids)},
        desired_yaws_rad={agent_id: float(spec.yaws_rad[k]) for k, agent_id in enumerate(spec.ids)},
    )
