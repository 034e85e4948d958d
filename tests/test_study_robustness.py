"""The robustness tables and figures (campaign/studies/robustness.py) from real campaign
documents: two one-run lock-step campaigns, undisturbed and with a radio delay."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import matplotlib.image
import pytest

from campaign.montecarlo import CampaignConfig, RunTask, results_document, run_one
from campaign.studies.robustness import (
    DISTURBANCES,
    campaigns,
    collision_rows,
    collisions_markdown,
    markdown,
    markdown_by_group,
    plot,
    rows,
    seeds_of,
)
from formation.metrics import error_to_angle_deg

SHORT = CampaignConfig(agents=(3,), runs=1, controllers=("rigidity",), duration_s=2.0, seed=3)


def _write(directory: Path, config: CampaignConfig) -> None:
    records = [run_one(RunTask(seed=config.seed + k, agents=3, controller="rigidity"), config)
               for k in range(config.runs)]
    directory.mkdir(parents=True)
    (directory / "results.json").write_text(json.dumps(results_document(records, config, 0.0)))


def test_the_undisturbed_campaign_is_every_disturbances_default_level(tmp_path: Path) -> None:
    _write(tmp_path / "base", SHORT)
    _write(tmp_path / "delay-100", replace(SHORT, radio_delay_s=0.1))
    table = rows(campaigns(tmp_path))
    assert {r["disturbance"] for r in table} == set(DISTURBANCES)
    delay = [(r["level"], r["campaign"]) for r in table if r["disturbance"] == "radio_delay_s"]
    assert delay == [(0.0, "base"), (100.0, "delay-100")]
    assert "| 100 | rigidity | 1 |" in markdown(table, "radio_delay_s")
    by_group = markdown_by_group(table, "radio_delay_s").splitlines()
    assert by_group[0].endswith("| rigidity 3 |") and by_group[3].startswith("| 100 | ")
    plot(table, "radio_delay_s", tmp_path / "figure.png")
    assert matplotlib.image.imread(tmp_path / "figure.png").shape[2] in (3, 4)
    close = collision_rows(campaigns(tmp_path))
    assert [(r["campaign"], r["runs"]) for r in close] == [("base", 1), ("delay-100", 1)]
    document = json.loads((tmp_path / "base" / "results.json").read_text())
    gap = document["runs"][0]["min_pair_distance_m"]
    assert close[0]["min_pair_distance_m_quantiles"][0] == pytest.approx(gap)
    assert close[0]["below_0_3m"] == int(gap < 0.3)
    document["runs"][0]["min_pair_distance_m"] = 0.29  # the count is the records'
    (tmp_path / "base" / "results.json").write_text(json.dumps(document))
    assert collision_rows(campaigns(tmp_path))[0]["below_0_3m"] == 1
    assert "| base | rigidity | 1 | 1 | 1 |" in collisions_markdown(
        collision_rows(campaigns(tmp_path)))
    _write(tmp_path / "two", replace(SHORT, radio_delay_s=0.1, neighbour_loss=0.1))
    with pytest.raises(ValueError, match="more than one disturbance"):
        rows(campaigns(tmp_path))


def test_campaigns_of_another_set_up_are_not_levels(tmp_path: Path) -> None:
    """A level flown before the tilt bound was the default (its results.json has no
    tilt_limit_deg) is not paired with today's campaigns; fewer seeds from the same first
    seed still are."""
    _write(tmp_path / "base", SHORT)
    document = json.loads((tmp_path / "base" / "results.json").read_text())
    assert document["config"]["tilt_limit_deg"] == 35.0 and document["config"]["seed"] == 3
    fewer = json.loads(json.dumps(document))
    fewer["config"].update(runs=20, radio_delay_s=0.1, wall_time_s=1.0)
    (tmp_path / "delay-100").mkdir()
    (tmp_path / "delay-100" / "results.json").write_text(json.dumps(fewer))
    assert len(rows(campaigns(tmp_path))) == len(DISTURBANCES) + 1
    before_search = json.loads(json.dumps(fewer))
    before_search["config"].pop("fov_search")  # flown before --fov-search: it was off
    (tmp_path / "delay-100" / "results.json").write_text(json.dumps(before_search))
    assert len(rows(campaigns(tmp_path))) == len(DISTURBANCES) + 1
    before_search["config"]["fov_search"] = "predicted"
    (tmp_path / "delay-100" / "results.json").write_text(json.dumps(before_search))
    with pytest.raises(ValueError, match="fov_search 'off' vs 'predicted'"):
        rows(campaigns(tmp_path))
    old = json.loads(json.dumps(fewer))
    old["config"].pop("tilt_limit_deg")
    (tmp_path / "delay-100" / "results.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match="tilt_limit_deg 35.0 vs None"):
        rows(campaigns(tmp_path))
    old["config"].update(tilt_limit_deg=35.0, seed=20)
    (tmp_path / "delay-100" / "results.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match="seed 3 vs 20"):
        rows(campaigns(tmp_path))


def test_levels_are_taken_on_the_seeds_every_level_of_the_disturbance_flew(tmp_path: Path
                                                                          ) -> None:
    """The undisturbed campaign on seeds 3-4, a delayed one on seed 3: the delay's table
    has the undisturbed campaign on seed 3 alone (its summary recomputed, as a one-seed
    campaign's), the other disturbances' tables both seeds."""
    _write(tmp_path / "base", replace(SHORT, runs=2))
    _write(tmp_path / "delay-100", replace(SHORT, radio_delay_s=0.1))
    _write(tmp_path / "one", SHORT)
    one = json.loads((tmp_path / "one" / "results.json").read_text())
    (tmp_path / "one" / "results.json").unlink()
    (tmp_path / "one").rmdir()
    table = rows(campaigns(tmp_path))
    base = {r["disturbance"]: r for r in table if r["campaign"] == "base"}
    assert base["radio_delay_s"]["runs"] == 1 and base["radio_delay_s"]["seeds"] == 1
    assert base["noise_scale"]["runs"] == 2 and base["noise_scale"]["seeds"] == 2
    alone = one["summary"]["rigidity"]["all"]
    assert base["radio_delay_s"]["median_final_deg"] == pytest.approx(
        float(error_to_angle_deg(alone["median_final_error"])))
    assert base["noise_scale"]["median_final_deg"] != base["radio_delay_s"]["median_final_deg"]
    partial = json.loads(json.dumps(one))
    partial["config"]["agents"] = [3, 4]
    assert seeds_of(one) == {3} and seeds_of(partial) == set()
    # a campaign reported part-way (--report-only): config runs 60, a partial seed 4
    base = json.loads((tmp_path / "base" / "results.json").read_text())
    base["config"]["agents"] = [3, 4]
    base["runs"].append({**base["runs"][0], "agents": 4})  # seed 3 whole, seed 4 not
    base["config"]["runs"] = 60
    (tmp_path / "base" / "results.json").write_text(json.dumps(base))
    for name in ("delay-100",):
        other = json.loads((tmp_path / name / "results.json").read_text())
        other["config"]["agents"] = [3, 4]
        other["runs"].append({**other["runs"][0], "agents": 4})
        other["config"]["runs"] = 60
        (tmp_path / name / "results.json").write_text(json.dumps(other))
    table = rows(campaigns(tmp_path))
    assert {(r["seeds"], r["runs"]) for r in table} == {(1, 2)}
