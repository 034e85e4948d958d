"""Fig. 5 of the paper from a campaign's records: error histograms and error-over-time boxes."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from campaign.montecarlo import ERROR_TIMES_S, RunRecord

COLOURS = {"mpc": "tab:red", "rigidity": "tab:blue"}
"""The paper's colours: MPC red, rigidity blue."""


def pyplot() -> ModuleType:
    """matplotlib.pyplot on Agg, imported when a figure is drawn (not at start-up)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _converged_errors_at(records: list[RunRecord], controller: str, k: int) -> list[float]:
    """The errors at ERROR_TIMES_S[k] of this controller's converged runs."""
    values = (r.error_at[k] for r in records
              if r.controller == controller and r.converged and len(r.error_at) > k)
    return [e for e in values if e is not None]


def plot_fig5a(records: list[RunRecord], controllers: tuple[str, ...], out: Path) -> None:
    """Histograms of the normalised bearing error at 1 s intervals, converged runs."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(ERROR_TIMES_S), figsize=(3 * len(ERROR_TIMES_S), 3),
                             sharey=True)
    for k, (ax, t) in enumerate(zip(axes, ERROR_TIMES_S)):
        groups = {c: _converged_errors_at(records, c, k) for c in controllers}
        pooled = [e for errors in groups.values() for e in errors]
        top = max(float(np.percentile(pooled, 98)), 0.05) if pooled else 1.0
        bins = np.linspace(0.0, top, 25)
        for controller, errors in groups.items():
            if errors:
                ax.hist(np.clip(errors, 0, top), bins=bins, alpha=0.55,
                        color=COLOURS.get(controller), label=f"{controller} (n={len(errors)})",
                        density=True)
        ax.set_title(f"t = {t:.0f} s")
        ax.set_xlabel("normalised bearing error")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("density (converged runs)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_fig5b(records: list[RunRecord], controllers: tuple[str, ...], out: Path) -> None:
    """Continuous box-and-whisker of the error over time: median, quartiles, 5-95 %."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for controller in controllers:
        series = [r.series_e for r in records if r.controller == controller and r.converged]
        if not series:
            continue
        length = min(len(s) for s in series)
        data = np.array([s[:length] for s in series])
        times = np.array(next(r.series_t for r in records
                              if r.controller == controller and r.converged)[:length])
        q05, q25, q50, q75, q95 = np.percentile(data, [5, 25, 50, 75, 95], axis=0)
        colour = COLOURS.get(controller)
        ax.fill_between(times, q05, q95, color=colour, alpha=0.15)
        ax.fill_between(times, q25, q75, color=colour, alpha=0.35)
        ax.plot(times, q50, color=colour,
                label=f"{controller}, {len(series)} converged runs (median, IQR, 5-95 %)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normalised bearing error")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
