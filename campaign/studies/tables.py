"""Markdown tables for docs/results.md from a campaign's results.json.

    python -m campaign.studies.tables runs/shipped/results.json [MORE.json ...]

With several files, each controller's rows come from the first file that has it (a campaign
that re-flew only the MPC, next to the one whose rigidity runs are unchanged).
"""

from __future__ import annotations

import json
import sys

from formation.metrics import error_to_angle_deg


def _deg(error: float | None) -> str:
    return "-" if error is None else f"{float(error_to_angle_deg(error)):.2f}"


def _s(value: float | None) -> str:
    return "never" if value is None else f"{value:.2f}"


def markdown(document: dict) -> str:
    summary = document["summary"]
    controllers = list(summary)
    groups = [g for g in summary[controllers[0]] if g != "all"] + ["all"]
    lines = ["| group | controller | runs | below 5 deg | failed (45 deg) "
             "| median time to 5 deg (s) | median final (deg) | e(1 s) | e(2 s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for group in groups:
        for controller in controllers:
            s = summary[controller][group]
            lines.append(
                f"| {group} | {controller} | {s['runs']} | {s['below_5deg']} "
                f"({100 * s['below_5deg_rate']:.0f} %) | {s['failed']} | "
                f"{_s(s['median_time_to_5deg_all'])} | {_deg(s['median_final_error'])} | "
                f"{_deg(s['median_error_1s'])} | {_deg(s['median_error_2s'])} |")
    return "\n".join(lines)


def merged(documents: list[dict]) -> dict:
    summary: dict = {}
    for document in documents:
        for controller, groups in document["summary"].items():
            summary.setdefault(controller, groups)
    return {"summary": summary}


if __name__ == "__main__":
    loaded = []
    for path in sys.argv[1:]:
        with open(path) as handle:
            loaded.append(json.load(handle))
    print(markdown(merged(loaded)))
