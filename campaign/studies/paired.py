"""Two campaigns of one controller on the same draws, paired by (formation or agent count, seed).

    python -m campaign.studies.paired runs/shipped-s5/results.json \
        runs/tilt/shipped-t35/results.json --controller mpc --labels "no bound,35 deg bound"

Only the draws both flew count. Per group and in all: runs, below 5 deg, median time to 5 deg
(never = infinite), median final error and e(2 s) (deg), peak tilt median / p95 / max (deg),
peak speed median / max (m/s), contact runs (closer than two arm lengths); and in how many
paired runs the second settles faster or slower than the first.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from campaign.montecarlo import RunRecord
from formation.metrics import error_to_angle_deg
from formation.vehicle import VehicleParams


def _group(run: RunRecord) -> str:
    return run.formation or f"{run.agents} agents"


def _runs(path: str, controller: str) -> dict[tuple[str, int], RunRecord]:
    with open(path) as handle:
        document = json.load(handle)
    records = (RunRecord(**r) for r in document["runs"])
    return {(_group(r), r.seed): r for r in records if r.controller == controller}


def _t5(run: RunRecord) -> float:
    return math.inf if run.time_to_5deg is None else float(run.time_to_5deg)


def _deg(errors: list[float | None]) -> str:
    values = [e for e in errors if e is not None]
    return "-" if not values else f"{float(error_to_angle_deg(np.median(values))):.2f}"


def row(label: str, group: str, runs: list[RunRecord]) -> str:
    tilts = np.array([r.peak_tilt_deg for r in runs], float)
    speeds = np.array([r.peak_speed_m_s for r in runs], float)
    settled = sum(r.time_to_5deg is not None for r in runs)
    contact = VehicleParams().contact_distance_m
    t5 = float(np.median([_t5(r) for r in runs]))
    return (f"| {group} | {label} | {len(runs)} | {settled} | "
            f"{'never' if math.isinf(t5) else f'{t5:.2f}'} | "
            f"{_deg([r.final_error for r in runs])} | "
            f"{_deg([r.error_at[1] if len(r.error_at) > 1 else None for r in runs])} | "
            f"{np.median(tilts):.0f} / {np.percentile(tilts, 95):.0f} / {tilts.max():.0f} | "
            f"{np.median(speeds):.1f} / {speeds.max():.1f} | "
            f"{sum(r.collided(contact) for r in runs)} |")


def markdown(first: dict[tuple[str, int], RunRecord], second: dict[tuple[str, int], RunRecord],
             labels: tuple[str, str]) -> str:
    keys = sorted(set(first) & set(second))
    groups = list(dict.fromkeys(k[0] for k in keys)) + ["all"]
    lines = ["| group | variant | runs | below 5 deg | median t5 (s) | median final (deg) | "
             "e(2 s) (deg) | peak tilt median / p95 / max (deg) | peak speed median / max "
             "(m/s) | contact runs |", "|---|---|---|---|---|---|---|---|---|---|"]
    for group in groups:
        chosen = [k for k in keys if group in ("all", k[0])]
        for label, runs in zip(labels, (first, second)):
            lines.append(row(label, group, [runs[k] for k in chosen]))
    faster = sum(_t5(second[k]) < _t5(first[k]) for k in keys)
    slower = sum(_t5(second[k]) > _t5(first[k]) for k in keys)
    lines.append(f"\nPaired over {len(keys)} draws: {labels[1]} reaches 5 deg sooner in "
                 f"{faster}, later in {slower}, at the same 0.1 s sample in the rest.")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first")
    parser.add_argument("second")
    parser.add_argument("--controller", default="mpc")
    parser.add_argument("--labels", default="first,second", help="two comma-separated names")
    args = parser.parse_args()
    labels = tuple(args.labels.split(","))
    if len(labels) != 2:
        parser.error("--labels takes two names")
    print(markdown(_runs(args.first, args.controller), _runs(args.second, args.controller),
                   (labels[0], labels[1])))


if __name__ == "__main__":
    main()
