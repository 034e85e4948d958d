"""Two campaigns of one controller on the same draws, paired by (formation or agent count, seed).

    python -m campaign.studies.paired runs/shipped-s5/results.json \
        runs/tilt/shipped-t35/results.json --controller mpc --labels "no bound,35 deg bound"

Only the draws both flew count. Per group and in all: runs, below 5 deg, median time to 5 deg
(never = infinite), median final error and e(2 s) (deg), peak tilt median / p95 / max (deg),
peak speed median / max (m/s), contact runs (closer than two arm lengths); in how many
paired runs the second settles faster or slower than the first; and, with exact sign tests on
the draws where the two differ, the runs with a contact, closer than d_min - 0.05 m, failed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable

import numpy as np

from agent.collision_flags import DEFAULT_MIN_DISTANCE_M
from campaign.montecarlo import RunRecord
from campaign.studies.collision import SLACK_TOLERANCE_M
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
    lines += [changed_line(name, labels[1], [(test(first[k]), test(second[k])) for k in keys])
              for name, test in outcome_tests(first[keys[0]] if keys else None).items()]
    return "\n".join(lines)


def outcome_tests(sample: RunRecord | None) -> dict[str, Callable[[RunRecord], bool]]:
    """The per-run outcomes whose paired changes are counted: a contact, a pair closer than
    d_min - SLACK_TOLERANCE_M (the campaign's d_min, from its factors; the default if not
    recorded), a
    failure."""
    d_min = float((sample.factors if sample else {}).get("min_distance_m",
                                                        DEFAULT_MIN_DISTANCE_M))
    contact, below = VehicleParams().contact_distance_m, d_min - SLACK_TOLERANCE_M
    return {"runs with a contact": lambda r: r.collided(contact),
            f"runs closer than d_min - {SLACK_TOLERANCE_M} m ({below:.2f} m)":
                lambda r: r.min_pair_distance_m is not None and r.min_pair_distance_m < below,
            "failed runs": lambda r: not r.converged}


def changed_line(name: str, label: str, pairs: list[tuple[bool, bool]]) -> str:
    """'runs with a contact: 6 -> 5 with B (1 fewer, 0 more; sign test p = 1)'."""
    before, after = sum(a for a, _ in pairs), sum(b for _, b in pairs)
    fewer = sum(a and not b for a, b in pairs)
    more = sum(b and not a for a, b in pairs)
    return (f"- {name}: {before} -> {after} with {label} ({fewer} fewer, {more} more; "
            f"sign test p = {sign_test_p(fewer, more):.3g})")


def sign_test_p(fewer: int, more: int) -> float:
    """The exact two-sided sign test of `fewer` against `more` discordant pairs (1.0 with
    none): twice the binomial(n, 1/2) tail of the smaller count, at most 1."""
    n = fewer + more
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(fewer, more) + 1)) / 2 ** n
    return min(1.0, 2.0 * tail)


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
