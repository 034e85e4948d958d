"""Typed reports: the swarm report and the simulator stats round-trip through their JSON,
whose keys are the ones docs/runtime.md documents."""

from __future__ import annotations

import json
import re
from pathlib import Path

from formation.spec import load_formation, resolve_formation
from launcher.report import AgentReport, SwarmReport, build_report
from launcher.swarm import SwarmPlan
from launcher.swarm_cli import report_summary
from simulator.stats import SimStats

DOCS = Path(__file__).resolve().parents[1] / "docs" / "runtime.md"
SIM = SimStats(commands_received=1200, failsafes=1, rejected_messages=3, latency_ms_p50=21.0,
               latency_ms_p99=80.5, crashed=(2,), collisions=((3.25, 0, 2),),
               closest_approach=(3.26, 0, 2, 0.21), overruns=4, slipped_s=0.25)


def documented_report_keys() -> set[str]:
    text = DOCS.read_text()
    section = text[text.index("## The swarm report"):]
    section = section[section.index(" holds "):section.index("`error_series`") + 15]
    names = set(re.findall(r"`([a-z0-9_]+)`", section))
    for stem, low, high in re.findall(r"`([a-z0-9_]+)_p(\d+)/p(\d+)`", section):
        names |= {f"{stem}_p{low}", f"{stem}_p{high}"}
    return names


def test_sim_stats_round_trip():
    assert SimStats.from_json(SIM.to_json()) == SIM
    raw = json.loads(SIM.to_json())
    assert raw["crashed"] == [2] and raw["slipped_s"] == 0.25
    assert raw["closest_approach"] == [3.26, 0, 2, 0.21]
    assert SimStats.from_json('{"failsafes": 2, "a_newer_key": 1}') == SimStats(failsafes=2)


def test_swarm_report_round_trip_and_documented_keys():
    spec = load_formation(resolve_formation("fig4-3"))
    plan = SwarmPlan(spec_path=Path("fig4-3.toml"), spec=spec, duration_s=20.0)
    report = build_report(None, plan, SIM, {"sim": 0, "agent-0": -9}, "/tmp/logs")
    assert report.per_agent["0"] == AgentReport()
    assert report.final_error is None and report.time_to_5deg is None
    assert report.crashed == (2,) and report.sim_slipped_s == 0.25
    assert SwarmReport.from_json(report.to_json()) == report
    full = SwarmReport(**{**report.__dict__, "final_error": 0.05, "final_error_deg": 2.9,
                          "time_to_5deg": 3.1, "error_series": ((0.0, 0.5), (0.1, 0.05)),
                          "gs_commands": ((0.45, "hold", "all"),)})
    assert SwarmReport.from_json(full.to_json()) == full
    raw = json.loads(full.to_json())
    per_agent = set(raw["per_agent"]["0"])
    documented = documented_report_keys()
    assert {"agents", "duration_s", "final_error", "time_to_5deg", "error_series"} <= documented
    missing = {k for k in documented if k not in raw and k not in per_agent}
    assert not missing, f"documented keys not in the report: {missing}"
    assert raw["error_series"] == [[0.0, 0.5], [0.1, 0.05]]
    assert raw["gs_commands"] == [[0.45, "hold", "all"]]
    summary = report_summary(full)
    assert "ground station: hold (all) at 0.45 s" in summary
    assert "closest approach 0.21 m (0-2 at 3.3 s); contact 0-2 at 3.25 s" in summary


def test_a_report_without_simulator_stats_has_no_sim_numbers():
    spec = load_formation(resolve_formation("fig4-3"))
    plan = SwarmPlan(spec_path=Path("fig4-3.toml"), spec=spec, duration_s=1.0)
    report = build_report(None, plan, None)
    assert report.latency_ms_p50 is None and report.crashed is None
    assert SwarmReport.from_json(report.to_json()) == report
