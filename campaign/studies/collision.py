"""With vs without the NMPC's collision avoidance: the docs/results.md table.

    python -m campaign.studies.collision runs/collide-off runs/collide-on

Each argument is a `formation montecarlo` output directory (results.json). Per formation:
runs, runs with a vehicle contact (the simulator's count: closer than two arm lengths),
contacts per run, the minimum pair distance over each run (its min, 5 % and median over the
runs), runs whose minimum pair distance ends below d_min - 0.05 m (listed), failures
(45 deg criterion) and the median error at 2 s and 5 s of the converged runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from formation.metrics import error_to_angle_deg

SLACK_TOLERANCE_M = 0.05
"""How far below d_min a run's closest approach may go before it is listed."""


def _deg(error: float | None) -> str:
    return "-" if error is None else f"{float(error_to_angle_deg(error)):.2f}"


def rows(document: dict) -> list[str]:
    config = document["config"]
    on, d_min = config["collision_avoidance"], config["min_distance_m"]
    out = []
    groups = sorted({r["formation"] or str(r["agents"]) for r in document["runs"]})
    for group in groups:
        runs = [r for r in document["runs"] if (r["formation"] or str(r["agents"])) == group]
        gaps = np.array([r["min_pair_distance_m"] for r in runs
                         if r["min_pair_distance_m"] is not None])
        contacts = [len(r["collisions"] or []) for r in runs]
        below = [r["seed"] for r in runs if r["min_pair_distance_m"] is not None
                 and r["min_pair_distance_m"] < d_min - SLACK_TOLERANCE_M]
        s = document["summary"]["mpc"][group]
        quantiles = " / ".join(f"{q:.2f}" for q in np.quantile(gaps, [0.0, 0.05, 0.5]))
        out.append(
            f"| {group} | {'on' if on else 'off'} | {len(runs)} | "
            f"{sum(c > 0 for c in contacts)} | {np.mean(contacts):.2f} | {quantiles} | "
            f"{len(below)} | {s['failed']} ({100 * s['fail_rate']:.0f} %) | "
            f"{_deg(s['median_error_2s'])} | {_deg(s['median_error_5s'])} |")
    return out


def markdown(directories: list[Path]) -> str:
    lines = ["| formation | avoidance | runs | runs with contact | contacts per run "
             "| min pair distance (m): min / 5 % / median | runs below d_min - 0.05 m "
             "| failed | e(2 s) deg | e(5 s) deg |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    documents = [json.loads((d / "results.json").read_text()) for d in directories]
    for document in documents:
        lines += rows(document)
    for directory, document in zip(directories, documents, strict=True):
        d_min = document["config"]["min_distance_m"]
        listed = [(r["formation"], r["seed"], round(r["min_pair_distance_m"], 3))
                  for r in document["runs"] if r["min_pair_distance_m"] is not None
                  and r["min_pair_distance_m"] < d_min - SLACK_TOLERANCE_M]
        if document["config"]["collision_avoidance"] and listed:
            lines.append(f"\n{directory}: below d_min - {SLACK_TOLERANCE_M} m "
                         f"(formation, seed, distance): {listed}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown([Path(a) for a in sys.argv[1:]]))
