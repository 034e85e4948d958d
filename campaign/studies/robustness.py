"""Both controllers under disturbances the paper did not test (issue 17 item 3).

    python -m campaign.studies.robustness runs/robust --out docs/studies/robustness \
        --figures docs/img

reads every LEVEL/results.json under the directory (one `formation montecarlo` campaign per
disturbance level: --noise-scale, --yaw-bias-deg, --radio-delay, --neighbour-loss; at most
one off its default per campaign; the campaign with none is every disturbance's default
level). Every campaign must share one set-up but for its disturbance and its seed count;
within a disturbance every level is taken on the seeds all its levels flew whole, so a
level with more seeds is paired on the common ones. Prints one Markdown table per
disturbance (failure rate with its Wilson 95 % interval, failure classes, median error at
2 s of the converged runs, median time to 5 deg and median final error over every run,
rotor contacts), draws one figure per disturbance (failure rate with the intervals, the
median error at 2 s and the median final error, MPC against rigidity) and, with --out,
copies each campaign's results.json and writes robustness.json (the tables' rows) and
collisions.json (per campaign: runs closer than 0.3 m, contacts, the minimum pair distance's
spread; issue 17 item 4).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import typer

from campaign.figures import COLOURS, pyplot
from campaign.montecarlo import CampaignConfig, RunRecord, summarise, wilson_interval
from formation.metrics import error_to_angle_deg

DISTURBANCES = {
    "noise_scale": ("bearing noise (x the shipped sigma)", 1.0, 1.0),
    "yaw_bias_deg": ("per-agent yaw bias, alternating sign (deg)", 0.0, 1.0),
    "radio_delay_s": ("one-way radio delay (ms)", 0.0, 1000.0),
    "neighbour_loss": ("neighbours' messages lost (%)", 0.0, 100.0),
}
"""factor: (axis label, default, display scale)."""


def campaigns(directory: Path) -> list[tuple[str, dict]]:
    found = [(p.parent.name, json.loads(p.read_text()))
             for p in sorted(directory.glob("*/results.json"))]
    if not found:
        raise ValueError(f"no */results.json under {directory}")
    return found


_NOT_SET_UP = {"runs", "wall_time_s", "complete"}
"""Config keys that do not make a campaign's set-up: the seed count (a level may have fewer
seeds than another; the same first seed keeps them paired), the wall time, completeness."""

_ABSENT = {"tilt_limit_deg": None, "neighbour_plans": False, "fov_search": "off"}
"""Config keys that results.json files written before they existed do not hold, and what
those campaigns flew: no tilt bound (it became the default in session 7), no plans, no
search for unseen neighbours (--fov-search, session 8; off is bit-identical to before it:
seeds 38-39 of the undisturbed campaign flown again in session 9 match field for field)."""


def set_up(config: dict) -> dict:
    """The campaign's set-up: its config without the disturbances and the keys above."""
    return {**_ABSENT, **{k: v for k, v in config.items()
                          if k not in DISTURBANCES and k not in _NOT_SET_UP}}


def check_paired(found: list[tuple[str, dict]]) -> None:
    """Every campaign must share one set-up (controllers, agent counts, first seed, tilt
    bound, ...), so that the levels differ by their disturbance only."""
    first_name, first = found[0][0], set_up(found[0][1]["config"])
    for name, document in found[1:]:
        other = set_up(document["config"])
        moved = sorted(k for k in set(first) | set(other) if first.get(k) != other.get(k))
        if moved:
            raise ValueError(f"{name} and {first_name} differ in more than a disturbance: "
                             + ", ".join(f"{k} {first.get(k)!r} vs {other.get(k)!r}"
                                         for k in moved))


def _disturbed(config: dict) -> list[str]:
    return [k for k, (_, default, _) in DISTURBANCES.items() if config.get(k, default) != default]


def seeds_of(document: dict) -> set[int]:
    """The seeds the campaign flew whole: every agent count by every controller (a campaign
    reported part-way, `formation montecarlo --report-only`, may end in a partial seed)."""
    config = document["config"]
    groups = config["formations"] if config.get("desired") == "shipped" else config["agents"]
    whole = len(groups) * len(config["controllers"])
    flown: dict[int, set] = {}
    for r in document["runs"]:
        flown.setdefault(r["seed"], set()).add((r["formation"] or r["agents"], r["controller"]))
    return {seed for seed, runs in flown.items() if len(runs) == whole}


def restricted(document: dict, seeds: set[int]) -> dict:
    """The campaign on the given seeds only, its summary recomputed from its run records
    (campaign.montecarlo.summarise): a level flown on more seeds than another, paired."""
    if {r["seed"] for r in document["runs"]} == seeds and document["config"]["runs"] == len(seeds):
        return document
    fields = {f.name for f in dataclasses.fields(CampaignConfig)}
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                              for k, v in document["config"].items() if k in fields}
    config = CampaignConfig(**values)
    config = dataclasses.replace(config, runs=len(seeds))
    records = [RunRecord(**r) for r in document["runs"] if r["seed"] in seeds]
    return {"config": {**document["config"], "runs": len(seeds)}, "runs": document["runs"],
            "summary": summarise(records, config)}


def rows(found: list[tuple[str, dict]]) -> list[dict]:
    """One row per disturbance, level and controller (the undisturbed campaign in each).
    Within a disturbance every level is taken on the seeds all its levels flew (the
    undisturbed campaign may have more seeds in one disturbance's table than another's)."""
    check_paired(found)
    levels: dict[str, list[tuple[str, dict]]] = {key: [] for key in DISTURBANCES}
    for name, document in found:
        moved = _disturbed(document["config"])
        if len(moved) > 1:
            raise ValueError(f"{name}: more than one disturbance ({moved})")
        for key in moved or list(DISTURBANCES):
            levels[key].append((name, document))
    out = []
    for key, campaigns_of_key in levels.items():
        if not campaigns_of_key:
            continue
        common = set.intersection(*(seeds_of(d) for _, d in campaigns_of_key))
        _, default, scale = DISTURBANCES[key]
        for name, whole in campaigns_of_key:
            document = restricted(whole, common)
            config = document["config"]
            level = round(config.get(key, default) * scale, 6)
            for controller, groups in document["summary"].items():
                s = groups["all"]
                finals = {g: None if v["median_final_error"] is None
                          else float(error_to_angle_deg(v["median_final_error"]))
                          for g, v in groups.items() if g != "all"}
                low, high = wilson_interval(s["failed"], s["runs"])
                e2 = s["median_error_2s"]
                out.append({
                    "disturbance": key, "level": level, "campaign": name,
                    "controller": controller, "seeds": len(common), "runs": s["runs"],
                    "failed": s["failed"], "fail_rate": s["fail_rate"],
                    "wilson95": [low, high],
                    "diverged": s["failure_classes"].get("diverged", 0),
                    "stuck": s["failure_classes"].get("stuck", 0),
                    "median_e2_deg": None if e2 is None else float(error_to_angle_deg(e2)),
                    "median_time_to_5deg_all": s["median_time_to_5deg_all"],
                    "below_5deg_rate": s["below_5deg_rate"],
                    "median_final_deg": None if s["median_final_error"] is None
                    else float(error_to_angle_deg(s["median_final_error"])),
                    "contact_runs": s["contact_runs"], "median_final_deg_by_group": finals})
    return sorted(out, key=lambda r: (r["disturbance"], r["level"], r["controller"]))


CLOSE_M = 0.3
"""The issue's rotor-to-rotor distance for these 0.17 m arms (item 4); the simulator's
contacts (`contact runs`) are at two arm lengths, 0.34 m."""


def collision_rows(found: list[tuple[str, dict]]) -> list[dict]:
    """Per campaign and controller, on the seeds it flew whole: runs closer than 0.3 m, the
    simulator's contact runs, and the minimum pair distance's spread (min, 5 %, 25 %,
    median over the runs)."""
    out = []
    for name, document in found:
        seeds = seeds_of(document)
        whole = restricted(document, seeds)
        for controller, groups in whole["summary"].items():
            gaps = [r["min_pair_distance_m"] for r in document["runs"]
                    if r["seed"] in seeds and r["controller"] == controller
                    and r["min_pair_distance_m"] is not None]
            s = groups["all"]
            out.append({"campaign": name, "controller": controller, "seeds": len(seeds),
                        "runs": s["runs"], "below_0_3m": sum(g < CLOSE_M for g in gaps),
                        "contact_runs": s["contact_runs"],
                        "min_pair_distance_m_quantiles": s["min_pair_distance_m_quantiles"]})
    return out


def collisions_markdown(table: list[dict]) -> str:
    lines = ["| campaign | ctrl | seeds | runs | runs < 0.3 m | contact runs (< 0.34 m) "
             "| min pair distance: min, 5 %, 25 %, median (m) |", "|---|---|---|---|---|---|---|"]
    for r in table:
        q = ", ".join(f"{v:.2f}" for v in r["min_pair_distance_m_quantiles"]) or "-"
        lines.append(f"| {r['campaign']} | {r['controller']} | {r['seeds']} | {r['runs']} "
                     f"| {r['below_0_3m']} | {r['contact_runs']} | {q} |")
    return "\n".join(lines)


def _fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(table_rows: list[dict], key: str) -> str:
    lines = [f"| {DISTURBANCES[key][0]} | ctrl | runs | failed | fail % [Wilson 95 %] "
             "| diverged | stuck | median e(2 s) deg | median t to 5 deg (s, all runs) "
             "| below 5 deg % | median final deg (all runs) | contact runs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in (r for r in table_rows if r["disturbance"] == key):
        low, high = r["wilson95"]
        t5 = r["median_time_to_5deg_all"]
        lines.append(
            f"| {r['level']:g} | {r['controller']} | {r['runs']} | {r['failed']} "
            f"| {100 * r['fail_rate']:.1f} [{100 * low:.1f}, {100 * high:.1f}] "
            f"| {r['diverged']} | {r['stuck']} | {_fmt(r['median_e2_deg'])} "
            f"| {'never' if t5 is None else f'{t5:.2f}'} | {100 * r['below_5deg_rate']:.0f} "
            f"| {_fmt(r['median_final_deg'], 2)} | {r['contact_runs']} |")
    return "\n".join(lines)


def markdown_by_group(table_rows: list[dict], key: str) -> str:
    """The median final error (deg, every run) per agent count: which graphs a disturbance
    hurts (fig4-3's links are all mutual, fig4-4's and fig4-5's not)."""
    mine = [r for r in table_rows if r["disturbance"] == key]
    columns = [(c, g) for c in ("mpc", "rigidity")
               for g in sorted({g for r in mine if r["controller"] == c
                                for g in r["median_final_deg_by_group"]})]
    lines = [f"| {DISTURBANCES[key][0]} | " + " | ".join(f"{c} {g}" for c, g in columns) + " |",
             "|---" * (len(columns) + 1) + "|"]
    for level in sorted({r["level"] for r in mine}):
        cells = []
        for c, g in columns:
            row = next((r for r in mine if r["level"] == level and r["controller"] == c), None)
            cells.append(_fmt(row["median_final_deg_by_group"].get(g) if row else None, 2))
        lines.append(f"| {level:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(table_rows: list[dict], key: str, out: Path) -> None:
    """Failure rate with Wilson 95 % intervals, median error at 2 s, median final error."""
    plt = pyplot()
    fig, (left, right, last) = plt.subplots(1, 3, figsize=(13, 3.4))
    span = max((r["level"] for r in table_rows if r["disturbance"] == key), default=1.0) or 1.0
    for side, controller in ((-1, "mpc"), (1, "rigidity")):
        mine = [r for r in table_rows if r["disturbance"] == key and r["controller"] == controller]
        if not mine:
            continue
        levels = [r["level"] + side * 0.012 * span for r in mine]  # bars side by side
        rates = [100 * r["fail_rate"] for r in mine]
        below = [100 * (r["fail_rate"] - r["wilson95"][0]) for r in mine]
        above = [100 * (r["wilson95"][1] - r["fail_rate"]) for r in mine]
        left.errorbar(levels, rates, yerr=[below, above], marker="o", capsize=3,
                      color=COLOURS[controller], label=controller)
        points = [(r["level"], r["median_e2_deg"]) for r in mine if r["median_e2_deg"] is not None]
        right.plot([p[0] for p in points], [p[1] for p in points], marker="o",
                   color=COLOURS[controller], label=controller)
        finals = [(r["level"], r["median_final_deg"]) for r in mine
                  if r["median_final_deg"] is not None]
        last.plot([p[0] for p in finals], [p[1] for p in finals], marker="o",
                  color=COLOURS[controller], label=controller)
    left.set_ylabel("failed runs (%), Wilson 95 %")
    right.set_ylabel("median error at 2 s (deg), converged")
    last.set_ylabel("median final error (deg), all runs")
    for ax in (left, right, last):
        ax.set_xlabel(DISTURBANCES[key][0])
        ax.grid(alpha=0.3)
        ax.legend()
    for ax in (left, right, last):
        ax.set_ylim(bottom=0.0)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(directory: Path = typer.Argument(..., help="A directory of campaign directories."),
         out: Path | None = typer.Option(None, help="Write robustness.json and copies here."),
         figures: Path | None = typer.Option(None, help="Write robust-<disturbance>.png here.")
         ) -> None:
    """Print the tables; with --out and --figures, keep the results and draw the figures."""
    found = campaigns(directory)
    table_rows = rows(found)
    for key in DISTURBANCES:
        if any(r["disturbance"] == key for r in table_rows):
            print(markdown(table_rows, key))
            print()
            print(markdown_by_group(table_rows, key))
            print()
            if figures is not None:
                plot(table_rows, key, figures / f"robust-{key.replace('_', '-')}.png")
    close = collision_rows(found)
    print(collisions_markdown(close))
    print()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "robustness.json").write_text(json.dumps(table_rows, indent=1))
        (out / "collisions.json").write_text(json.dumps(close, indent=1))
        for name, _ in found:
            (out / name).mkdir(exist_ok=True)
            shutil.copy(directory / name / "results.json", out / name / "results.json")


if __name__ == "__main__":
    typer.run(main)
