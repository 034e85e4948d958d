"""The Monte Carlo campaign (Fig. 5) end to end, with the real controllers and solvers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from campaign.montecarlo import (
    CONVERGED_ERROR,
    ERROR_TIMES_S,
    CampaignConfig,
    RunRecord,
    RunTask,
    results_document,
    run_one,
)
from campaign.montecarlo_cli import run_campaign
from launcher.cli import app

RUN_KEYS = {"seed", "agents", "controller", "converged", "reason", "error_at", "time_to_5deg"}
SUMMARY_KEYS = {"runs", "failed", "fail_rate", "median_time_to_5deg",
                *[f"median_error_{int(t)}s" for t in ERROR_TIMES_S]}
SMALL = CampaignConfig(agents=(3,), runs=2, controllers=("mpc", "rigidity"), seed=0)


def _runs(records: list[RunRecord], config: CampaignConfig) -> list[dict]:
    """The records as results.json holds them (a JSON round trip)."""
    return json.loads(json.dumps(results_document(records, config, 0.0)["runs"]))


@pytest.fixture(scope="module")
def cli_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("montecarlo")
    result = CliRunner().invoke(app, [
        "montecarlo", "--agents", "3", "--runs", "2", "--controllers", "mpc,rigidity",
        "--seed", "0", "--workers", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, json.loads((out / "results.json").read_text())


def test_cli_writes_schema_and_figures(cli_campaign: tuple[Path, dict]) -> None:
    out, document = cli_campaign
    assert (out / "fig5a.png").stat().st_size > 1000
    assert (out / "fig5b.png").stat().st_size > 1000
    config = document["config"]
    assert config["agents"] == [3] and config["runs"] == 2
    assert config["converged_error"] == pytest.approx(0.765, abs=1e-3)  # 45 deg, Table I
    assert len(document["runs"]) == 4
    for run in document["runs"]:
        assert RUN_KEYS <= set(run)
        assert len(run["error_at"]) == len(ERROR_TIMES_S)
        assert run["converged"] == (run["reason"] is None)
    for controller in ("mpc", "rigidity"):
        assert set(document["summary"][controller]) == {"3", "all"}
        for group in document["summary"][controller].values():
            assert SUMMARY_KEYS <= set(group)
            assert group["runs"] == 2


def test_mpc_converges_on_an_easy_case(cli_campaign: tuple[Path, dict]) -> None:
    _, document = cli_campaign
    mpc = [r for r in document["runs"] if r["controller"] == "mpc"]
    assert all(r["converged"] for r in mpc)
    assert all(r["error_at"][-1] < 0.2 < CONVERGED_ERROR for r in mpc)
    assert all(r["error_at"][0] > r["error_at"][-1] for r in mpc)


def test_same_seed_same_result(cli_campaign: tuple[Path, dict]) -> None:
    """A second campaign on the same seeds (two forked workers this time) matches exactly."""
    _, document = cli_campaign
    records, _ = run_campaign(SMALL, workers=2)
    assert _runs(records, SMALL) == document["runs"]


def test_failed_runs_are_recorded_and_the_campaign_goes_on() -> None:
    """An unknown controller (AgentCore raises) and NaN start altitudes (non-finite state)."""
    config = CampaignConfig(agents=(3,), runs=1, controllers=("bogus", "rigidity"),
                            duration_s=1.0)
    records, _ = run_campaign(config, workers=1)
    bogus, rigidity = records
    assert not bogus.converged
    assert bogus.reason is not None and bogus.reason.startswith("controller_error: ValueError")
    assert bogus.error_at == [None] * len(ERROR_TIMES_S)
    assert rigidity.controller == "rigidity" and rigidity.error_at[0] is not None
    document = results_document(records, config, 0.0)
    assert document["summary"]["bogus"]["all"]["fail_rate"] == 1.0
    json.dumps(document, allow_nan=False)

    nan_config = CampaignConfig(agents=(3,), duration_s=1.0, lift_m=float("nan"))
    for controller in ("mpc", "rigidity"):
        record = run_one(RunTask(0, 3, controller), nan_config)
        assert not record.converged and record.reason == "non_finite"
        json.dumps(results_document([record], nan_config, 0.0)["runs"], allow_nan=False)


def test_dask_matches_local() -> None:
    distributed = pytest.importorskip("distributed")
    config = CampaignConfig(agents=(3,), runs=1, controllers=("mpc", "rigidity"), seed=5,
                            duration_s=2.0)
    local, _ = run_campaign(config, workers=1)
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        remote, _ = run_campaign(config, workers=1, executor="dask",
                                 scheduler=cluster.scheduler_address)
    assert _runs(remote, config) == _runs(local, config)
    assert [r.series_e for r in remote] == [r.series_e for r in local]


def test_journal_resumes_and_extends(tmp_path: Path) -> None:
    journal = tmp_path / "runs.jsonl"
    config = CampaignConfig(agents=(3,), runs=1, controllers=("rigidity",), duration_s=1.0)
    first, _ = run_campaign(config, workers=1, journal=journal)
    longer = CampaignConfig(agents=(3,), runs=2, controllers=("rigidity",), duration_s=1.0)
    extended, _ = run_campaign(longer, workers=1, journal=journal)
    assert len(journal.read_text().splitlines()) == 1 + 2  # header, two runs: none flown twice
    assert _runs(extended[:1], longer) == _runs(first, config)
    assert _runs(extended, longer) == _runs(run_campaign(longer, workers=1)[0], longer)


def test_extend_takes_a_results_json_and_flies_only_the_new_seeds(tmp_path: Path) -> None:
    """`--extend OLD/results.json`: OLD's runs go into the journal and are not flown again;
    the extended campaign equals the campaign flown whole; another set-up, or a record that
    disagrees with the journal's, is refused; a file written before a factor existed (the
    key absent) counts as that factor's default."""
    small = ["montecarlo", "--agents", "3", "--controllers", "rigidity", "--duration", "1",
             "--workers", "1"]

    def fly(out: Path, *extra: str) -> tuple[int, str]:
        result = CliRunner().invoke(app, [*small, "--out", str(out), *extra])
        return result.exit_code, " ".join(result.output.split())

    code, output = fly(tmp_path / "old", "--runs", "1")
    assert code == 0, output
    old = json.loads((tmp_path / "old" / "results.json").read_text())
    del old["config"]["fov_search"]  # as files written before --fov-search existed
    (tmp_path / "old" / "results.json").write_text(json.dumps(old))
    code, output = fly(tmp_path / "new", "--runs", "2", "--extend",
                       str(tmp_path / "old" / "results.json"))
    assert code == 0, output
    assert "1 runs taken from" in output
    journal = (tmp_path / "new" / "runs.jsonl").read_text().splitlines()
    assert len(journal) == 1 + 2  # header, seed 0 taken, seed 1 flown
    new = json.loads((tmp_path / "new" / "results.json").read_text())
    assert new["runs"][0] == old["runs"][0]
    assert new["config"]["complete"] and new["summary"]["rigidity"]["all"]["runs"] == 2
    code, output = fly(tmp_path / "whole", "--runs", "2")
    whole = json.loads((tmp_path / "whole" / "results.json").read_text())
    assert new["runs"] == whole["runs"] and new["summary"] == whole["summary"]

    code, output = fly(tmp_path / "other", "--runs", "2", "--noise-scale", "2", "--extend",
                       str(tmp_path / "old" / "results.json"))
    assert code == 2 and "another set-up" in output and "noise_scale" in output
    assert not (tmp_path / "other" / "runs.jsonl").exists()
    old["runs"][0]["final_error"] += 1e-3
    (tmp_path / "old" / "results.json").write_text(json.dumps(old))
    code, output = fly(tmp_path / "new", "--runs", "2", "--extend",
                       str(tmp_path / "old" / "results.json"))
    assert code == 2 and "differs from the journal's record" in output
