"""The factorial arm table of a Monte Carlo study: one campaign directory per arm.

    python -m campaign.montecarlo_study runs/study-arms --out docs/studies/rigidity-arms

reads every ARM/results.json under the directory, prints a Markdown table (failure rate with
its Wilson 95 % interval, failure classes, peak speed and tilt, pair distances, rotor
contacts, median error at 2 s) and, with --out, writes arms.json (each arm's factors and
summary) and copies each arm's results.json next to it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import typer

from formation.metrics import error_to_angle_deg

FACTOR_KEYS = ("rigidity_yaw_rotation", "rigidity_limits", "rigidity_gain", "draws",
               "noise_model", "inner_loop", "rate_hz")


def arm_rows(directory: Path) -> list[dict]:
    """One row per arm and controller: the factors and the summary over every agent count."""
    rows = []
    for path in sorted(directory.glob("*/results.json")):
        document = json.loads(path.read_text())
        config = document["config"]
        peaks = {}
        for controller, groups in document["summary"].items():
            runs = [r for r in document["runs"] if r["controller"] == controller]
            peaks[controller] = (max((r["peak_tilt_deg"] or 0.0) for r in runs),
                                 max((r["peak_speed_m_s"] or 0.0) for r in runs))
            rows.append({"arm": path.parent.name, "controller": controller,
                         "factors": {k: config.get(k) for k in FACTOR_KEYS},
                         "seeds": config["runs"], "agents": config["agents"],
                         "max_peak_tilt_deg": peaks[controller][0],
                         "max_peak_speed_m_s": peaks[controller][1], **groups["all"]})
    return rows


def pooled_table(rows: list[dict], controller: str = "rigidity") -> str:
    """Failures pooled over the arms at each level of each factor that varies (main effects,
    with Wilson 95 % intervals; the arms share their seeds, so the pools are paired)."""
    from campaign.montecarlo import wilson_interval

    rows = [r for r in rows if r["controller"] == controller]
    lines = ["| factor | level | arms | runs | failed | fail % [Wilson 95 %] |",
             "|---|---|---|---|---|---|"]
    for key in FACTOR_KEYS:
        levels = sorted({json.dumps(r["factors"][key]) for r in rows})
        if len(levels) < 2:
            continue
        for level in levels:
            pool = [r for r in rows if json.dumps(r["factors"][key]) == level]
            runs, failed = sum(r["runs"] for r in pool), sum(r["failed"] for r in pool)
            low, high = wilson_interval(failed, runs)
            lines.append(f"| {key} | {json.loads(level)} | {len(pool)} | {runs} | {failed} "
                         f"| {_pct(failed / max(runs, 1))} [{_pct(low)}, {_pct(high)}] |")
    return "\n".join(lines)


def failing_draws(directory: Path) -> str:
    """Which (seed, agents) draws failed in which arms."""
    failures: dict[tuple[int, int, str], list[str]] = {}
    for path in sorted(directory.glob("*/results.json")):
        for run in json.loads(path.read_text())["runs"]:
            if not run["converged"]:
                key = (run["seed"], run["agents"], run["controller"])
                last = run["error_at"][-1]
                end = "-" if last is None else f"{last:.2f}"
                failures.setdefault(key, []).append(
                    f"{path.parent.name} ({run['failure_class']}, e(5 s) {end})")
    return "\n".join(f"- seed {seed}, {agents} agents, {controller}: " + "; ".join(arms)
                     for (seed, agents, controller), arms in sorted(failures.items()))


def _pct(value: float) -> str:
    return f"{100 * value:.1f}"


def markdown_table(rows: list[dict]) -> str:
    lines = ["| arm | ctrl | runs | failed | fail % [Wilson 95 %] | diverged | stuck "
             "| median / max peak speed (m/s) | median / max peak tilt (deg) "
             "| min pair distance: min, 5 %, median (m) | runs < 0.3 m | median e(2 s) deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        low, high = row["fail_rate_wilson95"]
        classes = row["failure_classes"]
        gaps = row["min_pair_distance_m_quantiles"]
        gap_text = (f"{gaps[0]:.2f}, {gaps[1]:.2f}, {gaps[3]:.2f}" if gaps else "-")
        e2 = row["median_error_2s"]
        lines.append(
            f"| {row['arm']} | {row['controller']} | {row['runs']} | {row['failed']} "
            f"| {_pct(row['fail_rate'])} [{_pct(low)}, {_pct(high)}] "
            f"| {classes.get('diverged', 0)} | {classes.get('stuck', 0)} "
            f"| {row['median_peak_speed_m_s']:.2f} / {row['max_peak_speed_m_s']:.2f} "
            f"| {row['median_peak_tilt_deg']:.1f} / {row['max_peak_tilt_deg']:.1f} "
            f"| {gap_text} | {row['contact_runs']} "
            f"| {'-' if e2 is None else f'{float(error_to_angle_deg(e2)):.1f}'} |")
    return "\n".join(lines)


def main(directory: Path = typer.Argument(..., help="A directory of campaign directories."),
         out: Path | None = typer.Option(None, help="Write arms.json and copies here.")
         ) -> None:
    """Print the arm table; with --out, keep the results next to it."""
    rows = arm_rows(directory)
    if not rows:
        raise typer.BadParameter(f"no */results.json under {directory}")
    print(markdown_table(rows))
    print()
    print(pooled_table(rows))
    print()
    print(failing_draws(directory))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "arms.json").write_text(json.dumps(rows, indent=1))
        for path in sorted(directory.glob("*/results.json")):
            (out / path.parent.name).mkdir(exist_ok=True)
            shutil.copy(path, out / path.parent.name / "results.json")


if __name__ == "__main__":
    typer.run(main)
