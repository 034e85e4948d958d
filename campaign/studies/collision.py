"""With vs without the NMPC's collision avoidance (and field of view): docs/results.md.

    python -m campaign.studies.collision runs/collide-off runs/collide-on ...

Each argument is a `formation montecarlo` output directory (results.json). Per formation
and campaign: runs, runs with a vehicle contact (the simulator's count: closer than two arm
lengths), contacts per run, the minimum pair distance over each run (min, 5 % and median
over the runs; the random starts are only 0.5 m apart, so a run's minimum is at most its
start's), runs whose closest approach ends below d_min - 0.05 m, the median share of the
edges' bearings outside the camera (with --fov-deg), failures (45 deg criterion) and the
median error at 2 s and 5 s of the converged runs. Then every contact of a campaign with
collision avoidance on: formation, seed, time, pair, and whether the pair is an edge (a
pair that is no edge in either direction is not avoided).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from campaign.montecarlo import RunTask, campaign_draw
from formation.metrics import error_to_angle_deg
from formation.spec import load_formation, resolve_formation
from formation.trivial import closest_pair

SLACK_TOLERANCE_M = 0.05
"""How far below d_min a run's closest approach may go before it is counted."""


def _deg(error: float | None) -> str:
    return "-" if error is None else f"{float(error_to_angle_deg(error)):.2f}"


def _variant(config: dict) -> str:
    parts = [f"avoidance {'on' if config['collision_avoidance'] else 'off'}",
             f"d_hat {config.get('d_hat', 'desired')}"]
    if config.get("neighbour_plans"):
        parts.append("neighbour plans")
    if config.get("fov_deg") is not None:
        parts.append(f"camera {config['fov_deg']:.0f} deg, fov constraint "
                     f"{'on' if config.get('fov_constraint') else 'off'}")
    if config.get("fov_search", "off") != "off":
        parts.append(f"search {config['fov_search']}")
    if config.get("camera_detections"):
        parts.append("camera detections")
    return ", ".join(parts)


def _group(run: dict) -> str:
    return run["formation"] or str(run["agents"])


def start_gap(run: dict) -> float:
    """The smallest pair distance of the run's random start (the campaign's draw)."""
    spec = load_formation(resolve_formation(run["formation"]))
    _, positions, _ = campaign_draw(RunTask(run["seed"], spec.n, "mpc", run["formation"]))
    return closest_pair(positions)[0]


def rows(document: dict, label: str = "") -> list[str]:
    config = document["config"]
    d_min = config["min_distance_m"]
    out = []
    for group in sorted({_group(r) for r in document["runs"]}):
        runs = [r for r in document["runs"] if _group(r) == group]
        gaps = np.array([r["min_pair_distance_m"] for r in runs
                         if r["min_pair_distance_m"] is not None])
        contacts = [len(r["collisions"] or []) for r in runs]
        below = sum(r["min_pair_distance_m"] is not None
                    and r["min_pair_distance_m"] < d_min - SLACK_TOLERANCE_M for r in runs)
        closer = sum(r["min_pair_distance_m"] is not None
                     and r["min_pair_distance_m"] < min(d_min - SLACK_TOLERANCE_M,
                                                        start_gap(r) - 1e-3) for r in runs)
        unseen = [r["out_of_view_share"] for r in runs if config.get("fov_deg") is not None
                  and r.get("out_of_view_share") is not None]
        s = document["summary"]["mpc"][group]
        quantiles = " / ".join(f"{q:.2f}" for q in np.quantile(gaps, [0.0, 0.05, 0.5]))
        out.append(
            f"| {group} | {_variant(config)}{label} | {len(runs)} | "
            f"{sum(c > 0 for c in contacts)} | {np.mean(contacts):.2f} | {quantiles} | "
            f"{below} | {closer} | "
            f"{'-' if not unseen else f'{100 * np.mean(unseen):.1f} %'} | "
            f"{s['failed']} ({100 * s['fail_rate']:.0f} %) | "
            f"{_deg(s['median_error_2s'])} | {_deg(s['median_error_5s'])} |")
    return out


def contacts_listed(document: dict) -> list[str]:
    """Every contact of a campaign with collision avoidance on, with whether it is an edge."""
    if not document["config"]["collision_avoidance"]:
        return []
    out = []
    for run in document["runs"]:
        if not run["collisions"]:
            continue
        spec = load_formation(resolve_formation(run["formation"]))
        pairs = {frozenset((spec.ids[int(i)], spec.ids[int(j)])) for i, j in spec.edges}
        for t, a, b in run["collisions"]:
            edge = "edge" if frozenset((a, b)) in pairs else "no edge"
            out.append(f"{run['formation']} seed {run['seed']}: t = {t:.2f} s, {a}-{b} ({edge})")
    return out


def markdown(directories: list[Path]) -> str:
    lines = ["| formation | variant | runs | runs with contact | contacts per run "
             "| min pair distance (m): min / 5 % / median "
             f"| runs below d_min - {SLACK_TOLERANCE_M} m | of them closer than at the start "
             "| bearings out of view (mean) | failed | e(2 s) deg | e(5 s) deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    documents = [json.loads((d / "results.json").read_text()) for d in directories]
    for directory, document in zip(directories, documents, strict=True):
        lines += rows(document, f" (`{directory.name}`)")
    for directory, document in zip(directories, documents, strict=True):
        listed = contacts_listed(document)
        if listed:
            lines.append(f"\n{directory} ({_variant(document['config'])}), contacts:\n")
            lines += [f"- {line}" for line in listed]
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown([Path(a) for a in sys.argv[1:]]))
