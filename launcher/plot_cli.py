"""`formation plot` and `formation report`: figures and a summary from a recorded flight."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from groundstation.flight_log import FlightLog, load_flight
from groundstation.plots import plot_bearing_error, plot_formation_velocity, plot_trajectories_3d


def _load(recording: Path) -> FlightLog:
    try:
        return load_flight(recording)
    except FileNotFoundError:
        typer.echo(f"error: {recording}: no such file", err=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line, exit 2
        typer.echo(f"error: {recording}: not a readable MCAP recording ({exc})", err=True)
    raise typer.Exit(2)


def write_plots(log: FlightLog, out: Path, stem: str = "flight") -> list[Path]:
    """The paper's Figs. 6-7 panels: bearing error, formation velocity, 3D paths."""
    written = []
    times, errors = log.error_series()
    if len(times):
        written.append(plot_bearing_error(times, errors, log.formation_changes(),
                                          out / f"{stem}-bearing-error.png"))
    t, desired, measured = log.velocity_series()
    if len(t):
        written.append(plot_formation_velocity(t, desired, measured,
                                               out / f"{stem}-velocity.png"))
    paths = log.positions_by_agent()
    if paths:
        written.append(plot_trajectories_3d(paths, out / f"{stem}-trajectories.png"))
    return written


def plot(
    recording: Path = typer.Argument(..., help="An MCAP file from `formation gs --record`."),
    out: Path | None = typer.Option(None, help="Output folder (default: next to the file)."),
) -> None:
    """Write PNGs like the paper's Figs. 6-7 from a recorded flight."""
    log = _load(recording)
    if not log.mocap:
        typer.echo(f"error: {recording}: no sim/mocap frames to plot", err=True)
        raise typer.Exit(2)
    for path in write_plots(log, out or recording.parent, recording.stem):
        typer.echo(f"wrote {path}")


def _fmt(value: float | None, fmt: str, unit: str = "") -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:{fmt}}{unit}"


def summary(log: FlightLog) -> dict:
    segments = log.segments()
    agents = {}
    for agent_id in log.agent_ids:
        solve = log.solve_ms(agent_id)
        last = log.last_status(agent_id)
        agents[str(agent_id)] = {
            "solve_ms_p50": float(np.percentile(solve, 50)) if solve.size else None,
            "solve_ms_p95": float(np.percentile(solve, 95)) if solve.size else None,
            "solve_ms_max": float(solve.max()) if solve.size else None,
            "deadline_misses": last.deadline_misses if last else None,
            "rejected_messages": last.rejected_messages if last else None,
            "last_mode": last.mode if last else None,
        }
    recorder = log.metadata.get("recorder", {})
    return {
        "duration_s": log.duration_s,
        "messages": log.messages,
        "undecodable": log.undecodable,
        "recorder_undecodable": int(recorder.get("undecodable", 0)),
        "agents": agents,
        "formations": [{"name": s.name, "version": s.version, "start_s": s.start_s,
                        "end_s": s.end_s, "final_error": s.final_error,
                        "final_error_deg": s.final_error_deg,
                        "time_to_5deg_s": s.time_to_5deg_s} for s in segments],
        "commands": _distinct_commands(log),
    }


def _distinct_commands(log: FlightLog) -> list[list]:
    """(t, command) of the ground station's commands, without the 1 Hz repeats."""
    out: list[list] = []
    for t, c in log.commands:
        if not out or out[-1][1] != c.command:
            out.append([round(t, 3), c.command])
    return out


def report_tables(data: dict) -> list[Table]:
    flight = Table(title=f"flight: {data['duration_s']:.1f} s after start, "
                         f"{len(data['agents'])} agents, {data['messages']} messages "
                         f"({data['undecodable']} undecodable)")
    for column in ("formation", "version", "from s", "to s", "final error", "final deg",
                   "time to 5 deg"):
        flight.add_column(column, justify="right")
    for f in data["formations"]:
        flight.add_row(f["name"], str(f["version"]), f"{max(f['start_s'], 0.0):.1f}",
                       f"{f['end_s']:.1f}", _fmt(f["final_error"], ".4f"),
                       _fmt(f["final_error_deg"], ".2f"), _fmt(f["time_to_5deg_s"], ".1f", " s"))
    agents = Table(title="agents")
    for column in ("agent", "solve p50 ms", "solve p95 ms", "solve max ms", "deadline misses",
                   "rejected", "last mode"):
        agents.add_column(column, justify="right")
    for agent_id, a in data["agents"].items():
        agents.add_row(agent_id, _fmt(a["solve_ms_p50"], ".2f"), _fmt(a["solve_ms_p95"], ".2f"),
                       _fmt(a["solve_ms_max"], ".2f"), str(a["deadline_misses"]),
                       str(a["rejected_messages"]), str(a["last_mode"]))
    return [flight, agents]


def report(
    recording: Path = typer.Argument(..., help="An MCAP file from `formation gs --record`."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the summary JSON."),
) -> None:
    """Print a summary of a recorded flight: formations flown, errors, solve times, rejects."""
    data = summary(_load(recording))
    console = Console()
    for table in report_tables(data):
        console.print(table)
    if json_out is not None:
        json_out.write_text(json.dumps(data, indent=1))
        console.print(f"wrote {json_out}")
