"""Formation definitions in TOML: agents with desired poses, and directed measurement edges.

    name = "triangle"          # optional
    scale = 1.0                # optional, multiplies every position
    edges = [[0, 1], [1, 2]]   # (i, j): agent i measures its bearing to j

    [[agents]]
    id = 0
    position = [0.0, 0.0, 1.5] # m, world frame (ENU)
    yaw_deg = 0.0
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation.bearings import edge_bearings
from formation.errors import ConfigError


@dataclass(frozen=True)
class FormationSpec:
    """A desired formation: ids, desired positions (m) and yaws (rad), and edges by index."""

    ids: tuple[int, ...]
    positions: np.ndarray = field(repr=False)
    yaws_rad: np.ndarray = field(repr=False)
    edges: np.ndarray = field(repr=False)
    """(|E|, 2) array of agent *indices* (not ids)."""
    name: str = "formation"

    @property
    def n(self) -> int:
        return len(self.ids)

    def index_of(self, agent_id: int) -> int:
        return self.ids.index(agent_id)

    def desired_bearings(self) -> np.ndarray:
        """Desired yaw-frame bearing of every edge, (|E|, 3)."""
        return edge_bearings(self.positions, self.yaws_rad, self.edges)

    def out_neighbours(self, index: int) -> list[int]:
        return [int(j) for i, j in self.edges if i == index]

    def in_neighbours(self, index: int) -> list[int]:
        return [int(i) for i, j in self.edges if j == index]

    def edge_ids(self) -> list[tuple[int, int]]:
        return [(self.ids[i], self.ids[j]) for i, j in self.edges]

    def with_poses(self, positions: np.ndarray, yaws_rad: np.ndarray) -> FormationSpec:
        return FormationSpec(self.ids, np.asarray(positions, float),
                             np.asarray(yaws_rad, float), self.edges, self.name)


def _require(table: dict, key: str, where: str, path: Path | str | None):
    if key not in table:
        raise ConfigError(path, where + key, "missing")
    return table[key]


def _finite_vector(value, length: int, where: str, path) -> list[float]:
    if not isinstance(value, list) or len(value) != length:
        raise ConfigError(path, where, f"expected a list of {length} numbers, got {value!r}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ConfigError(path, where, f"expected finite numbers, got {value!r}")
        out.append(float(x))
    return out


def formation_from_dict(data: dict, path: Path | str | None = None) -> FormationSpec:
    """Validate a parsed TOML table; errors name the file, the field and the value."""
    name = data.get("name", Path(path).stem if path else "formation")
    if not isinstance(name, str):
        raise ConfigError(path, "name", f"expected a string, got {name!r}")
    scale = data.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not math.isfinite(scale) \
            or scale <= 0:
        raise ConfigError(path, "scale", f"expected a positive finite number, got {scale!r}")
    agents = _require(data, "agents", "", path)
    if not isinstance(agents, list) or len(agents) < 2:
        raise ConfigError(path, "agents", "expected at least two [[agents]] tables")
    ids: list[int] = []
    positions, yaws = [], []
    for k, agent in enumerate(agents):
        where = f"agents[{k}]."
        if not isinstance(agent, dict):
            raise ConfigError(path, f"agents[{k}]", "expected a table")
        agent_id = _require(agent, "id", where, path)
        if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 0:
            raise ConfigError(path, where + "id",
                              f"expected a non-negative integer, got {agent_id!r}")
        if agent_id in ids:
            raise ConfigError(path, where + "id", f"duplicate id {agent_id}")
        ids.append(agent_id)
        positions.append(_finite_vector(_require(agent, "position", where, path), 3,
                                        where + "position", path))
        yaw = agent.get("yaw_deg", 0.0)
        yaws.append(_finite_vector([yaw], 1, where + "yaw_deg", path)[0])
    raw_edges = _require(data, "edges", "", path)
    if not isinstance(raw_edges, list) or not raw_edges:
        raise ConfigError(path, "edges", "expected a non-empty list of [i, j] pairs")
    edges, seen = [], set()
    for k, edge in enumerate(raw_edges):
        where = f"edges[{k}]"
        if not (isinstance(edge, list) and len(edge) == 2
                and all(isinstance(x, int) and not isinstance(x, bool) for x in edge)):
            raise ConfigError(path, where, f"expected a pair of agent ids, got {edge!r}")
        i, j = edge
        for end in (i, j):
            if end not in ids:
                raise ConfigError(path, where, f"unknown agent id {end} in {edge!r}")
        if i == j:
            raise ConfigError(path, where, f"self-loop {edge!r}")
        if (i, j) in seen:
            raise ConfigError(path, where, f"duplicate edge {edge!r}")
        seen.add((i, j))
        edges.append((ids.index(i), ids.index(j)))
    positions_arr = np.array(positions) * float(scale)
    for a, b in edges:
        if np.linalg.norm(positions_arr[a] - positions_arr[b]) < 1e-6:
            raise ConfigError(path, "agents", f"agents {ids[a]} and {ids[b]} share a position")
    return FormationSpec(tuple(ids), positions_arr, np.radians(yaws), np.array(edges, int), name)


def load_formation(path: str | Path) -> FormationSpec:
    """Load and validate a formation TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(path, "<file>", "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", f"not valid TOML: {exc}") from None
    return formation_from_dict(data, path)


def formations_dir() -> Path:
    """deploy/formations/ of this checkout."""
    return Path(__file__).resolve().parent.parent / "deploy" / "formations"


def shipped_formation_names() -> list[str]:
    """The names of deploy/formations/*.toml, sorted."""
    return sorted(path.stem for path in formations_dir().glob("*.toml"))


def resolve_formation(name_or_path: str | Path) -> Path:
    """A path, or the name of a shipped formation (e.g. 'fig4-4' or 'triangle')."""
    candidate = Path(name_or_path)
    if candidate.exists():
        return candidate
    shipped = formations_dir() / f"{name_or_path}.toml"
    return shipped if shipped.exists() else candidate
