"""Figures like the paper's Figs. 6-7, from decoded series (plain numpy arrays and dicts).

All functions draw with matplotlib's Agg backend, write a PNG and return its path.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from formation.metrics import angle_deg_to_error, error_to_angle_deg

if TYPE_CHECKING:
    from matplotlib.figure import Figure

COMPONENTS = ("x", "y", "z")


def agg_pyplot() -> ModuleType:
    """matplotlib.pyplot on the Agg backend, imported when a figure is drawn: importing it
    costs about a second, which every `formation` process would otherwise pay at start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Figure, out_png: str | Path) -> Path:
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    agg_pyplot().close(fig)
    return out


def plot_bearing_error(times: np.ndarray, errors: np.ndarray,
                       formation_changes: Sequence[float], out_png: str | Path) -> Path:
    """Normalised bearing error over time (s), formation changes as dashed lines.

    The right axis gives the equivalent angle in degrees (formation.metrics, Table I).
    """
    times, errors = np.asarray(times, float), np.asarray(errors, float)
    fig, ax = agg_pyplot().subplots(figsize=(8, 3.2))
    ax.plot(times, errors, color="tab:blue", lw=1.2, label="||e_beta|| / sqrt(|E|)")
    for k, t in enumerate(formation_changes):
        ax.axvline(t, color="0.4", ls="--", lw=0.9, label="formation change" if k == 0 else None)
    top = max(float(np.nanmax(errors)) * 1.1 if errors.size else 0.0, 0.1)
    ax.set_ylim(0.0, min(top, 2.0))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("normalised bearing error")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    angle = ax.secondary_yaxis("right", functions=(
        lambda e: error_to_angle_deg(np.clip(e, 0.0, 2.0)),
        lambda a: angle_deg_to_error(np.clip(a, 0.0, 180.0))))
    angle.set_ylabel("equivalent angle [deg]")
    return _save(fig, out_png)


def plot_formation_velocity(times: np.ndarray, desired: np.ndarray, measured: np.ndarray,
                            out_png: str | Path) -> Path:
    """Desired v_F against the measured centroid velocity (T, 3), world frame, m/s."""
    times = np.asarray(times, float)
    desired, measured = np.asarray(desired, float), np.asarray(measured, float)
    fig, axes = agg_pyplot().subplots(3, 1, sharex=True, figsize=(8, 5.5))
    for k, ax in enumerate(axes):
        ax.plot(times, desired[:, k], color="k", ls="--", lw=1.0, label="desired")
        ax.plot(times, measured[:, k], color="tab:orange", lw=1.0, label="measured")
        ax.set_ylabel(f"v_F{COMPONENTS[k]} [m/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_png)


def plot_trajectories_3d(positions_by_agent: Mapping[int, np.ndarray],
                         out_png: str | Path) -> Path:
    """Each agent's (T, 3) world path, start marked with a circle and end with a square."""
    fig = agg_pyplot().figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    for agent_id, path in sorted(positions_by_agent.items()):
        p = np.asarray(path, float)
        line, = ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.0, label=f"agent {agent_id}")
        ax.scatter(*p[0], color=line.get_color(), marker="o")
        ax.scatter(*p[-1], color=line.get_color(), marker="s")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, out_png)
