"""`formation montecarlo` and `formation bench montecarlo`."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

import agent.collision_flags as soft
from campaign.figures import plot_fig5a, plot_fig5b
from campaign.montecarlo import (
    ERROR_TIMES_S,
    CampaignConfig,
    RunRecord,
    RunTask,
    results_document,
    run_one,
)
from formation.metrics import error_to_angle_deg
from formation.spec import shipped_formation_names


def _parse_list(text: str, kind: type = int) -> tuple:
    return tuple(kind(x.strip()) for x in text.split(",") if x.strip())


def _console() -> Console:
    """A console wide enough for the summary table, even when not on a terminal."""
    console = Console()
    return console if console.width >= 160 else Console(width=160)


def run_local(tasks: list[RunTask], config: CampaignConfig, workers: int
              ) -> Iterator[RunRecord]:
    if workers <= 1:
        for task in tasks:
            yield run_one(task, config)
        return
    with ProcessPoolExecutor(workers, mp_context=get_context("fork")) as pool:
        futures = [pool.submit(run_one, task, config) for task in tasks]
        for future in as_completed(futures):
            yield future.result()


def run_dask(tasks: list[RunTask], config: CampaignConfig, scheduler: str | None
             ) -> Iterator[RunRecord]:
    """The runs on the Dask scheduler at this address (None: a local Dask cluster)."""
    from distributed import Client
    from distributed import as_completed as dask_completed

    with Client(scheduler) as client:
        futures = client.map(run_one, tasks, config=config, pure=False)
        for future in dask_completed(futures):
            yield future.result()


_FACTOR_DEFAULTS = {name: getattr(CampaignConfig(), name) for name in (
    "rigidity_yaw_rotation", "rigidity_limits", "rigidity_gain", "draws", "noise_model",
    "inner_loop", "collision_avoidance", "min_distance_m", "collision_penalty", "fov_deg",
    "fov_constraint",
    "d_hat", "tilt_limit_deg", "noise_scale", "yaw_bias_deg", "radio_delay_s",
    "neighbour_loss", "neighbour_plans", "fov_search", "camera_detections")}


def _journal_header(config: CampaignConfig) -> str:
    """The config without the number of runs: a campaign may be extended by more seeds.
    Study factors at their defaults are left out, so journals written before they existed
    still resume."""
    return json.dumps({"config": {k: v for k, v in asdict(config).items() if k != "runs"
                                  and not (k in _FACTOR_DEFAULTS and v == _FACTOR_DEFAULTS[k])}})


def read_journal(journal: Path, config: CampaignConfig) -> list[RunRecord]:
    """Records of an interrupted campaign with the same config (runs.jsonl), to resume it."""
    if not journal.exists():
        return []
    lines = journal.read_text().splitlines()
    if not lines or lines[0] != _journal_header(config):
        raise typer.BadParameter(f"{journal} belongs to another campaign config")
    return [RunRecord(**json.loads(line)) for line in lines[1:] if line.strip()]


def journal_records(journal: Path, config: CampaignConfig) -> list[RunRecord]:
    """The journal's runs that belong to `config`'s tasks, in task order."""
    order = {(t.seed, t.agents, t.controller): k for k, t in enumerate(config.tasks())}
    records = [r for r in read_journal(journal, config)
               if (r.seed, r.agents, r.controller) in order]
    return sorted(records, key=lambda r: order[(r.seed, r.agents, r.controller)])


def flown_config(document: dict) -> CampaignConfig:
    """The CampaignConfig a results.json was flown with (its config's CampaignConfig fields;
    keys a file written before a factor existed does not hold take that factor's default,
    which is what it flew)."""
    fields = {f.name for f in dataclasses.fields(CampaignConfig)}
    values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                              for k, v in document["config"].items() if k in fields}
    return CampaignConfig(**values)


def extend_journal(journal: Path, config: CampaignConfig, results: Path) -> int:
    """Take the run records of a campaign flown before (its results.json) into `config`'s
    journal, so that they are not flown again: `--runs 60 --extend OLD/results.json` flies
    only the seeds OLD did not. OLD must have `config`'s set-up but for its seed count (the
    journal's header, which leaves out `runs`); a run in both the journal and OLD must be
    the same record. Returns how many records were taken."""
    document = json.loads(results.read_text())
    flown = _journal_header(flown_config(document))
    if flown != _journal_header(config):
        mine, theirs = json.loads(_journal_header(config))["config"], json.loads(flown)["config"]
        moved = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        raise typer.BadParameter(
            f"{results} was flown with another set-up: " + ", ".join(
                f"{k} {theirs.get(k)!r} there, {mine.get(k)!r} here" for k in moved))
    tasks = {(t.seed, t.agents, t.controller) for t in config.tasks()}
    held = {(r.seed, r.agents, r.controller): r for r in read_journal(journal, config)}
    taken = []
    for entry in document["runs"]:
        record = RunRecord(**entry)
        key = (record.seed, record.agents, record.controller)
        if key not in tasks:
            continue
        if key in held:
            if _comparable(held[key]) != _comparable(record):
                raise typer.BadParameter(f"{results}: seed {key[0]}, {key[1]} agents, "
                                         f"{key[2]} differs from the journal's record")
            continue
        held[key] = record
        taken.append(record)
    if not journal.exists():
        journal.parent.mkdir(parents=True, exist_ok=True)
        journal.write_text(_journal_header(config) + "\n")
    with journal.open("a") as handle:
        for record in taken:
            handle.write(json.dumps(asdict(record)) + "\n")
    return len(taken)


def _comparable(record: RunRecord) -> dict:
    """A record as results.json holds it (the error series are journal-only)."""
    entry = json.loads(json.dumps(asdict(record)))
    entry.pop("series_t")
    entry.pop("series_e")
    return entry


def run_campaign(config: CampaignConfig, *, workers: int, executor: str = "local",
                 scheduler: str | None = None, console: Console | None = None,
                 journal: Path | None = None) -> tuple[list[RunRecord], float]:
    """All runs with a rich progress bar: runs done, runs per second, failure rate so far.

    With a journal, every record is appended to it as it arrives and the runs it already
    holds (same config) are not flown again."""
    console = console or _console()
    tasks = config.tasks()
    records = journal_records(journal, config) if journal else []
    done = {(r.seed, r.agents, r.controller) for r in records}
    todo = [t for t in tasks if (t.seed, t.agents, t.controller) not in done]
    if journal and not journal.exists():
        journal.parent.mkdir(parents=True, exist_ok=True)
        journal.write_text(_journal_header(config) + "\n")
    start = time.perf_counter()
    stream = (run_dask(todo, config, scheduler) if executor == "dask"
              else run_local(todo, config, workers))
    columns = (TextColumn("[bold]monte carlo"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]:.2f} runs/s"),
               TextColumn("failed {task.fields[fail]:.1%}"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("runs", total=len(tasks), completed=len(records), rate=0.0,
                                fail=0.0)
        for count, record in enumerate(stream, 1):
            records.append(record)
            if journal:
                with journal.open("a") as handle:
                    handle.write(json.dumps(asdict(record)) + "\n")
            elapsed = time.perf_counter() - start
            failed = sum(not r.converged for r in records)
            progress.update(bar, advance=1, rate=count / max(elapsed, 1e-9),
                            fail=failed / len(records))
            if not console.is_terminal and count % 50 == 0:
                console.print(f"{len(records)}/{len(tasks)} runs, {count / elapsed:.2f} runs/s,"
                              f" failed {failed / len(records):.1%}")
    order = {(t.seed, t.agents, t.controller): k for k, t in enumerate(tasks)}
    records.sort(key=lambda r: order[(r.seed, r.agents, r.controller)])
    return records, time.perf_counter() - start


def summary_table(summary: dict) -> Table:
    table = Table(title="Monte Carlo: failures and median normalised error (converged runs)")
    for column in ("controller", "group", "runs", "failed", "fail %",
                   *[f"e({int(t)}s)" for t in ERROR_TIMES_S], "t->5deg", "<5deg %",
                   "t->5deg all", "final deg", "contact runs", "min gap m"):
        table.add_column(column, justify="right", no_wrap=True)
    for controller, groups in summary.items():
        for key, s in groups.items():
            medians = [s[f"median_error_{int(t)}s"] for t in ERROR_TIMES_S]
            final = s["median_final_error"]
            table.add_row(controller, key, str(s["runs"]), str(s["failed"]),
                          f"{100 * s['fail_rate']:.1f}",
                          *["-" if m is None else f"{m:.3f}" for m in medians],
                          _seconds(s["median_time_to_5deg"]),
                          f"{100 * s['below_5deg_rate']:.0f}",
                          _seconds(s["median_time_to_5deg_all"]),
                          "-" if final is None else f"{float(error_to_angle_deg(final)):.2f}",
                          str(s["contact_runs"]),
                          f"{s['min_pair_distance_m_quantiles'][0]:.2f}"
                          if s["min_pair_distance_m_quantiles"] else "-")
    return table


def _seconds(value: float | None) -> str:
    return "never" if value is None else f"{value:.2f}"


_SOFT = soft.typer_options("With it the bearings are body-frame.")
_PREDICTION = soft.lockstep_prediction_options()


def montecarlo(
    agents: str = typer.Option("3,4,5", help="Agent counts (the Fig. 4 graphs)."),
    runs: int = typer.Option(10, help="Seeds per agent count (each flown by every controller)."),
    controllers: str = typer.Option("mpc,rigidity"),
    duration: float = typer.Option(5.0, help="Seconds per run."),
    rate: float = typer.Option(30.0, help="Formation controller rate (Hz): the vehicle command"
                               " (rigidity: its velocity converted) is made at it."),
    seed: int = typer.Option(0, help="First seed."),
    out: Path = typer.Option(Path("runs/montecarlo"), help=(
        "Output directory; runs already in its runs.jsonl (same config) are not flown again.")),
    workers: int = typer.Option(os.cpu_count() or 1, help="Local worker processes."),
    executor: str = typer.Option("local", help="local or dask."),
    scheduler: str | None = typer.Option(None, help="Dask scheduler address (executor dask)."),
    physics_dt: float = typer.Option(5e-3, help="Physics step (s); the authors' model: 5 ms."),
    lift: float = typer.Option(20.0, help="Metres added to every drawn altitude."),
    desired: str = typer.Option("random", help=(
        "random: random desired formations on the Fig. 4 graphs (the paper's Fig. 5); "
        "shipped: each --formations entry's own desired bearings, from random starts.")),
    formations: str = typer.Option(",".join(shipped_formation_names()), help=(
        "Shipped formations (names or TOML paths) flown with --desired shipped.")),
    report_only: bool = typer.Option(False, "--report-only", help=(
        "Fly nothing: report the runs already in runs.jsonl (a partial campaign).")),
    extend: list[Path] = typer.Option([], help=(
        "A results.json of this campaign flown on fewer seeds (the same set-up but --runs; "
        "refused otherwise): its runs are taken into --out's runs.jsonl and not flown "
        "again, so --runs 60 --extend OLD/results.json flies only the seeds OLD lacks. "
        "Repeatable.")),
    rigidity_yaw_rotation: str = typer.Option("correct", help=(
        "Study factor. correct: the baseline rotates the observed term by Rz(psi_k - psi_i); "
        "authors: by its transpose, as the authors' GradientBearingController.m.")),
    rigidity_limits: str = typer.Option("on", help=(
        "Study factor. on: the baseline saturates at 2 m/s and 1 rad/s; off: no saturation "
        "(the authors' model).")),
    rigidity_gain: float = typer.Option(2.0, help=(
        "Study factor: the baseline's k_c = k_psi (authors: 1, or 2.5 'PoorlyTunedGradient').")),
    draws: str = typer.Option("project", help=(
        "Study factor. project: simulator/starts.py; authors: MultiQuadInit.m's (initial yaw "
        "0, no minimum separation, a 1 s pre-phase at the start positions, then --duration "
        "scored).")),
    noise: str = typer.Option("gaussian", help=(
        "Study factor. gaussian: VehicleParams' sigmas; authors-std: sigma / sqrt(12), the "
        "standard deviation of the authors' uniform noise of those full widths; uniform: "
        "the authors' shape, uniform noise of those full widths.")),
    inner_loop: str = typer.Option("project", help=(
        "Study factor. project: formation/cascade.py as shipped; authors-approx: the authors' "
        "velocity-mode gains, no tilt or rate limit, on our loop structure (an approximation: "
        "see campaign.montecarlo.authors_inner_loop); authors: their droneControl.m velocity "
        "mode itself in the simulated vehicle at the inner-loop rate (simulator/authors_loop.py; "
        "moments to the mixer, no rate loop), with the helpers of their last commit 4f4d891; "
        "authors-784aa3c: the same with the helpers it was written against. Under authors* "
        "the MPC's thrust and body rates go through their rate mode 5 (moments 0.5 (w_d - "
        "w), to the mixer).")),
    collision_avoidance: str = _SOFT["collision_avoidance"],
    min_distance: float = _SOFT["min_distance"],
    fov_deg: float | None = _SOFT["fov_deg"],
    fov_constraint: str = _SOFT["fov_constraint"],
    tilt_limit_deg: str | None = _SOFT["tilt_limit_deg"],
    collision_penalty: float = _SOFT["collision_penalty"],
    d_hat: str = _PREDICTION["d_hat"],
    neighbour_plans: str = _PREDICTION["neighbour_plans"],
    fov_search: str = soft.fov_search_option(),
    camera_detections: str = soft.camera_detections_option(),
    # --- Disturbances (issue 17 item 3; docs/results.md "Beyond the paper"). ---
    noise_scale: float = typer.Option(1.0, help=(
        "Disturbance: the camera bearing noise's sigma times this (0: noiseless bearings).")),
    yaw_bias_deg: float = typer.Option(0.0, help=(
        "Disturbance: per-agent yaw-estimate bias (deg), alternating in sign: agent k gets "
        "(-1)^k times it.")),
    radio_delay: float = typer.Option(0.0, help=(
        "Disturbance: one-way radio delay (s): own bearings and neighbours' yaws this "
        "late, neighbours' bearings (relayed) twice as late.")),
    neighbour_loss: float = typer.Option(0.0, help=(
        "Disturbance: share of neighbours' messages (yaw and bearings, per sender, receiver "
        "and step) lost, seeded by the run's seed.")),
    # --- end of disturbances ---
) -> None:
    """Reproduce the paper's Monte Carlo comparison (Fig. 5) in lock-step simulation."""
    console = _console()
    if executor == "dask" and not scheduler:
        raise typer.BadParameter("--executor dask needs --scheduler ADDRESS")
    try:
        flags = soft.SoftConstraintFlags.parse(collision_avoidance, min_distance,
                                               fov_constraint, fov_deg,
                                               soft.parse_tilt_limit(tilt_limit_deg),
                                               collision_penalty)
        config = CampaignConfig(
            agents=_parse_list(agents), runs=runs, controllers=_parse_list(controllers, str),
            duration_s=duration, rate_hz=rate, seed=seed, physics_dt_s=physics_dt,
            lift_m=lift, desired=desired,
            formations=_parse_list(formations, str) if desired == "shipped" else (),
            rigidity_yaw_rotation=rigidity_yaw_rotation,
            rigidity_limits=soft.parse_on_off(rigidity_limits, "--rigidity-limits"),
            rigidity_gain=rigidity_gain, draws=draws, noise_model=noise, inner_loop=inner_loop,
            collision_avoidance=flags.collision_avoidance,
            min_distance_m=flags.min_distance_m, collision_penalty=flags.collision_penalty,
            fov_deg=flags.fov_deg,
            fov_constraint=flags.fov_constraint,
            d_hat=soft.parse_d_hat_source(d_hat, "--d-hat", soft.D_HAT_SOURCES_LOCKSTEP),
            tilt_limit_deg=flags.tilt_limit_deg,
            noise_scale=noise_scale, yaw_bias_deg=yaw_bias_deg, radio_delay_s=radio_delay,
            neighbour_loss=neighbour_loss,
            neighbour_plans=soft.parse_on_off(neighbour_plans, "--neighbour-plans"),
            fov_search=soft.parse_fov_search(fov_search),
            camera_detections=soft.parse_on_off(camera_detections, "--camera-detections"))
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    for results in extend:
        taken = extend_journal(out / "runs.jsonl", config, results)
        console.print(f"{taken} runs taken from {results}")
    if report_only:
        records, wall_s = journal_records(out / "runs.jsonl", config), 0.0
    else:
        records, wall_s = run_campaign(config, workers=workers, executor=executor,
                                       scheduler=scheduler, console=console,
                                       journal=out / "runs.jsonl")
    document = results_document(records, config, wall_s)
    document["config"]["complete"] = len(records) == len(config.tasks())
    (out / "results.json").write_text(json.dumps(document, indent=1))
    plot_fig5a(records, config.controllers, out / "fig5a.png")
    plot_fig5b(records, config.controllers, out / "fig5b.png")
    console.print(summary_table(document["summary"]))
    console.print(f"{len(records)} runs in {wall_s:.1f} s wall; wrote {out}/results.json, "
                  "fig5a.png, fig5b.png")


def bench_montecarlo(
    runs: int = typer.Option(4, help="Seeds per agent count in the fixed benchmark campaign."),
    workers: int = typer.Option(os.cpu_count() or 1),
) -> None:
    """Throughput of a small fixed campaign: runs per second, simulated s per wall s."""
    console = _console()
    config = CampaignConfig(runs=runs)
    before = os.times()
    records, wall_s = run_campaign(config, workers=workers, console=console)
    after = os.times()
    cpu_s = sum(after[k] - before[k] for k in range(4))  # this process and its workers
    simulated = len(records) * config.duration_s
    full = 1110 / max(len(records) / wall_s, 1e-9)
    console.print(f"{len(records)} runs ({simulated:.0f} simulated s) in {wall_s:.1f} s wall: "
                  f"{len(records) / wall_s:.2f} runs/s, {simulated / wall_s:.2f} simulated s "
                  f"per wall s; the 1110-run campaign would take about {full / 60:.1f} min")
    console.print(f"CPU {cpu_s:.1f} s ({cpu_s / len(records):.2f} s per run, workers' start-up "
                  f"included): 1110 runs on {workers} idle cores would take about "
                  f"{1110 * cpu_s / len(records) / workers / 60:.1f} min")
