"""Arms of one controller on the same draws, each joined from one or more results.json files.

    D1=docs/studies/rigidity-authors D2=docs/studies/rigidity-authors-60
    python -m campaign.studies.inner_loops --controller rigidity --seeds 0-59 \
        "project=$D1/inner-project.gain-1/results.json,$D2/inner-project.gain-1/results.json" \
        "authors=docs/studies/rigidity-authors-exact/inner-authors.gain-1/results.json"

Each argument is LABEL=PATH[,PATH...]: the runs of `--controller` in those results.json
files or runs.jsonl journals (a seed
range flown in two campaigns is joined; a run flown twice is an error). Only the draws (seed,
agent count) within --seeds that every arm flew count, so the comparison is paired. Prints a
Markdown table: runs, failures with the Wilson 95 % interval, failure classes and reasons,
how many runs tilted past 90 deg (flipped) and the median / max peak tilt, and, against the
first arm, how many draws fail only in this arm and only in the first.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from campaign.montecarlo import wilson_interval

Draw = tuple[int, int]


def load_arm(paths: list[str], controller: str) -> dict[Draw, dict]:
    """(seed, agents) -> run record of `controller`, joined over the files."""
    runs: dict[Draw, dict] = {}
    for path in paths:
        with open(path) as handle:
            if path.endswith(".jsonl"):  # a journal (a campaign still flying): header, runs
                document = {"runs": [json.loads(line) for line in handle][1:]}
            else:
                document = json.load(handle)
        for run in document["runs"]:
            if run["controller"] != controller:
                continue
            key = (int(run["seed"]), int(run["agents"]))
            if key in runs:
                raise ValueError(f"{path}: seed {key[0]}, {key[1]} agents flown twice")
            runs[key] = run
    return runs


def parse_seeds(text: str) -> range:
    first, _, last = text.partition("-")
    return range(int(first), int(last or first) + 1)


def table(arms: dict[str, dict[Draw, dict]], seeds: range) -> str:
    common = set.intersection(*(set(runs) for runs in arms.values()))
    draws = sorted(d for d in common if d[0] in seeds)
    if not draws:
        raise ValueError("no draw is flown by every arm in that seed range")
    reference = next(iter(arms.values()))
    lines = [f"{len(draws)} paired draws (seeds {seeds.start}-{seeds.stop - 1}, agent counts "
             f"{sorted({a for _, a in draws})}).", "",
             "| arm | runs | failed | fail % [Wilson 95 %] | diverged | stuck | crashes | "
             "runs tilted > 90 deg | median / max peak tilt (deg) | fail only here / only in "
             "the first |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for label, runs in arms.items():
        chosen = [runs[d] for d in draws]
        failed = [not r["converged"] for r in chosen]
        low, high = wilson_interval(sum(failed), len(chosen))
        classes = [r.get("failure_class") for r in chosen]
        tilts = np.array([r.get("peak_tilt_deg") or 0.0 for r in chosen])
        only_here = sum(not runs[d]["converged"] and reference[d]["converged"] for d in draws)
        only_first = sum(runs[d]["converged"] and not reference[d]["converged"] for d in draws)
        lines.append(
            f"| {label} | {len(chosen)} | {sum(failed)} | {100 * sum(failed) / len(chosen):.1f} "
            f"[{100 * low:.1f}, {100 * high:.1f}] | {classes.count('diverged')} | "
            f"{classes.count('stuck')} | {sum(r['reason'] == 'crash' for r in chosen)} | "
            f"{int(np.sum(tilts > 90.0))} | {np.median(tilts):.0f} / {tilts.max():.0f} | "
            f"{only_here} / {only_first} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("arms", nargs="+", help="LABEL=PATH[,PATH...]")
    parser.add_argument("--controller", default="rigidity")
    parser.add_argument("--seeds", default="0-59", help="FIRST-LAST (inclusive)")
    args = parser.parse_args(argv)
    arms = {}
    for spec in args.arms:
        label, _, paths = spec.partition("=")
        if not paths:
            parser.error(f"expected LABEL=PATH[,PATH...], got {spec!r}")
        arms[label] = load_arm(paths.split(","), args.controller)
    print(table(arms, parse_seeds(args.seeds)))


if __name__ == "__main__":
    main()
