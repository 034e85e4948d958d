"""`formation swarm`: the simulator, one agent per vehicle and the ground station."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from formation.cache import new_run_dir
from formation.errors import ConfigError
from formation.generate import generated_formation, write_formation
from formation.metrics import describe_error
from formation.spec import load_formation, resolve_formation
from launcher.report import SwarmObserver, SwarmReport
from launcher.swarm import (
    SWARM_REALTIME_PRIORITY_HELP,
    SwarmPlan,
    realtime_priority_problem,
    run_swarm,
)
from transport.lifecycle import stop_on_signals

FIG4 = {3: "fig4-3", 4: "fig4-4", 5: "fig4-5"}


def resolve_swarm_formation(formation: str | None, agents: int | None, log_dir: Path) -> Path:
    if formation:
        return resolve_formation(formation)
    n = agents or 4
    if n in FIG4:
        return resolve_formation(FIG4[n])
    return write_formation(generated_formation(n), log_dir / f"generated-{n}.toml")


def report_table(report: SwarmReport) -> Table:
    table = Table(title=f"swarm report: {report.formation}, {report.controller}, "
                        f"{report.vehicle} vehicles, {report.duration_s:.0f} s")
    for column in ("agent", "mode", "solve p50 ms", "solve p95 ms", "deadline misses",
                   "rejected"):
        table.add_column(column, justify="right")
    for agent_id, a in report.per_agent.items():
        table.add_row(agent_id, a.mode, f"{a.solve_ms_p50:.2f}", f"{a.solve_ms_p95:.2f}",
                      str(a.deadline_misses), str(a.rejected_messages))
    return table


def report_summary(report: SwarmReport) -> str:
    t5 = report.time_to_5deg
    return (f"final error {describe_error(report.final_error)} (mean of the last second); "
            f"time to 5 deg {'never' if t5 is None else f'{t5:.1f} s'}; command latency "
            f"p50 {report.latency_ms_p50 or 0:.2f} ms p99 {report.latency_ms_p99 or 0:.2f} ms; "
            f"simulator slipped {report.sim_slipped_s or 0:.2f} s"
            + approach_summary(report)
            + "".join(f"; ground station: {command} ({target}) at {t:.2f} s"
                      for t, command, target in report.gs_commands))


def approach_summary(report: SwarmReport) -> str:
    """The closest approach and every vehicle-vehicle contact, for the summary line."""
    text = ""
    if report.closest_approach is not None:
        t, a, b, distance = report.closest_approach
        text = f"; closest approach {distance:.2f} m ({a}-{b} at {t:.1f} s)"
    return text + "".join(f"; contact {a}-{b} at {t:.2f} s"
                          for t, a, b in report.collisions or ())


def check_swarm_realtime_priority(priority: int) -> None:
    """--realtime-priority that the swarm's processes could not have: the reason, exit 2
    (run_swarm applies it once every agent flies)."""
    problem = realtime_priority_problem(priority)
    if problem is not None:
        typer.echo(f"error: {problem}", err=True)
        raise typer.Exit(2)


PILOT_INPUTS = ("joystick", "keyboard")


def pilot_args(input_kind: str, mapping: Path | None) -> list[str] | None:
    """The ground station's arguments for a pilot in this terminal (None: no pilot);
    a bad --input or --mapping exits 2 naming it."""
    if mapping is not None and input_kind != "joystick":
        typer.echo("error: --mapping: only --input joystick reads a mapping", err=True)
        raise typer.Exit(2)
    if input_kind == "none":
        return None
    if input_kind not in PILOT_INPUTS:
        typer.echo(f"error: --input {input_kind!r}: one of none, {', '.join(PILOT_INPUTS)}",
                   err=True)
        raise typer.Exit(2)
    from groundstation.inputs import check_input_files

    try:
        check_input_files(input_kind, mapping, None)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    return ["--input", input_kind, "--monitor", *(["--mapping", str(mapping)] if mapping else [])]


def swarm(
    formation: str | None = typer.Option(None, help="Formation TOML or a shipped name."),
    agents: int | None = typer.Option(None, help="Or: a number of agents (Fig. 4 / generated)."),
    duration: float | None = typer.Option(
        None, help="Flight time after every agent flies (s); default 20, or the sequence's."),
    controller: str = typer.Option("mpc", help="mpc or rigidity."),
    vehicle: str = typer.Option("mavsdk", help="mavsdk (PX4 offboard through MAVLink, as on a"
                                " real vehicle) or zenoh (the direct path)."),
    swarm_name: str = typer.Option("default", "--swarm"),
    zenoh_listen: str = typer.Option("tcp/127.0.0.1:7447",
                                     help="The swarm's rendezvous endpoint (others may join)."),
    zenoh_mode: str = typer.Option("peer", help="peer: the processes mesh through the "
                                   "rendezvous (default); client: each has one link, to the "
                                   "launcher's router, which routes every sample."),
    mavlink_base_port: int = typer.Option(14540, help="MAVLink: vehicle i on port + i."),
    seed: int = typer.Option(0),
    perturb: float = typer.Option(0.5),
    perturb_yaw_deg: float = typer.Option(20.0),
    random_start_: bool = typer.Option(False, "--random-start", help=(
        "The Monte Carlo's random start (x, y in [-2, 2] m, z in [1, 5] m) instead.")),
    lift: float = typer.Option(0.0, help="Metres added to every start altitude."),
    sim_arg: list[str] = typer.Option([], help="Extra argument for `formation sim`."),
    agent_arg: list[str] = typer.Option([], help="Extra argument for every `formation agent`."),
    sequence: Path | None = typer.Option(None, help="Fly a formation sequence TOML instead."),
    record: bool = typer.Option(False, help="Record the swarm's key space to MCAP."),
    record_to: Path = typer.Option(Path("recordings"), help="An .mcap file, or a folder that"
                                   " gets a timestamped recording."),
    arena: Path | None = typer.Option(None, help="Arena autopilot TOML for the ground station."),
    report: Path | None = typer.Option(None, help="Write the report JSON here."),
    log_dir: Path | None = typer.Option(
        None, help="Child process logs (default: a new runs/ folder in the cache, "
        "~/.cache/bearing-formations; docs/runtime.md)."),
    secure: Path | None = typer.Option(
        None, help="TLS + mutual auth + ACL with the certificates in DIR (made there if it "
        "is empty); --zenoh-listen's port becomes the secure router's tls/127.0.0.1 port."),
    view: bool = typer.Option(False, help="Also serve the live 3D scene for Foxglove "
                              "(`formation view`; docs/view.md); prints its address."),
    view_port: int = typer.Option(8765, help="The viewer's WebSocket port (--view)."),
    input_kind: str = typer.Option(
        "none", "--input", help="Pilot it yourself: joystick or keyboard. The ground station "
        "runs in this terminal (monitor and keys) until Ctrl-C, until every agent has landed "
        "('l'), or --duration."),
    mapping: Path | None = typer.Option(None, help="Joystick mapping TOML (--input joystick)."),
    realtime_priority: int = typer.Option(0, help=SWARM_REALTIME_PRIORITY_HELP),
) -> None:
    """Fly a simulated swarm: every vehicle's agent is its own process, over Zenoh."""
    console = Console()
    stop = stop_on_signals(report_slow_shutdown=False)
    log_dir = log_dir or new_run_dir("swarm")
    gs_args: list[str] = []
    try:
        if sequence is not None:
            from groundstation.sequence import load_sequence

            flight = load_sequence(sequence)
            path = flight.entries[0].path
            duration = duration if duration is not None else flight.duration_s
            gs_args += ["--sequence", str(sequence)]
        else:
            path = resolve_swarm_formation(formation, agents, log_dir)
        spec = load_formation(path)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    piloted = pilot_args(input_kind, mapping)
    gs_args += piloted or []
    if record:
        gs_args += ["--record", str(record_to)]
    if arena is not None:
        gs_args += ["--arena", str(arena)]
    view_args = None
    if view:
        view_args = ["--port", str(view_port), *(["--arena", str(arena)] if arena else [])]
    if zenoh_mode not in ("peer", "client"):
        raise typer.BadParameter(f"--zenoh-mode {zenoh_mode!r}: peer or client")
    check_swarm_realtime_priority(realtime_priority)
    default_s = math.inf if piloted else 20.0
    plan = SwarmPlan(spec_path=path, spec=spec, duration_s=duration or default_s,
                     controller=controller,
                     vehicle=vehicle, swarm=swarm_name, listen=zenoh_listen, seed=seed,
                     perturb_m=perturb, perturb_yaw_deg=perturb_yaw_deg,
                     random_start=random_start_, lift_m=lift, sim_args=list(sim_arg),
                     agent_args=list(agent_arg), gs_args=gs_args, log_dir=log_dir,
                     mavlink_base_port=mavlink_base_port, secure_dir=secure,
                     view_args=view_args, piloted=piloted is not None,
                     zenoh_mode=zenoh_mode, realtime_priority=realtime_priority)
    console.print(f"swarm {swarm_name!r}: {spec.n} agents of {spec.name}, {controller}, "
                  f"{vehicle} vehicles; listening on {zenoh_listen}; logs in {log_dir}")
    if view:
        console.print(f"view: Foxglove WebSocket on ws://127.0.0.1:{view_port} (Foxglove: Open "
                      "connection; layout deploy/foxglove/formation-layout.json)",
                      highlight=False)
    if piloted:
        console.print(f"pilot: {input_kind} in this terminal once the swarm flies; Ctrl-C or "
                      "land ('l') ends the flight", highlight=False)
    last = {"t": -1.0}

    def progress(t: float, observer: SwarmObserver) -> None:
        if t - last["t"] >= 2.0:
            last["t"] = t
            error = observer.latest_error()
            text = describe_error(error)
            console.print(f"t={t:5.1f}s alive={sorted(observer.alive)} error={text}",
                          highlight=False)

    result = run_swarm(plan, stop, None if piloted else progress)
    console.print(report_table(result))
    console.print(report_summary(result), highlight=False)
    if report:
        report.write_text(result.to_json())
        console.print(f"wrote {report}")
