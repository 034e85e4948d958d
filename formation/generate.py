"""Generated formations for any number of agents (swarm benchmarks), and TOML writing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formation.rigidity import rigidity_report
from formation.spec import FormationSpec


def generated_formation(n: int, seed: int = 0, spacing_m: float = 1.5) -> FormationSpec:
    """n agents on a jittered helix; each measures its two ring neighbours both ways and the
    agent two ahead: at most 3 measurements each, and infinitesimally rigid (checked)."""
    if n < 3:
        raise ValueError("a generated formation needs at least 3 agents")
    rng = np.random.default_rng(seed)
    for _ in range(50):
        angle = 2 * np.pi * np.arange(n) / n
        radius = spacing_m * n / (2 * np.pi) + 0.5
        positions = np.column_stack([radius * np.cos(angle), radius * np.sin(angle),
                                     1.5 + 0.6 * np.sin(3 * angle)])
        positions += rng.normal(0, 0.15, positions.shape)
        yaws = rng.uniform(-np.pi / 6, np.pi / 6, n)
        edges = np.array(sorted({(i, (i + 1) % n) for i in range(n)}
                                | {((i + 1) % n, i) for i in range(n)}
                                | {(i, (i + 2) % n) for i in range(n)}), int)
        if rigidity_report(positions, yaws, edges).rigid:
            return FormationSpec(tuple(range(n)), positions, yaws, edges, f"generated-{n}")
    raise RuntimeError(f"no rigid generated formation for n={n}")


def formation_toml(spec: FormationSpec) -> str:
    lines = [f'name = "{spec.name}"',
             "edges = [" + ", ".join(f"[{spec.ids[i]}, {spec.ids[j]}]" for i, j in spec.edges)
             + "]", ""]
    for k, agent_id in enumerate(spec.ids):
        x, y, z = (float(v) for v in spec.positions[k])
        lines += ["[[agents]]", f"id = {agent_id}", f"position = [{x:.6f}, {y:.6f}, {z:.6f}]",
                  f"yaw_deg = {float(np.degrees(spec.yaws_rad[k])):.6f}", ""]
    return "\n".join(lines)


def write_formation(spec: FormationSpec, path: Path) -> Path:
    path.write_text(formation_toml(spec))
    return path
