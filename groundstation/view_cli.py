"""`formation view`: see the swarm in Foxglove, live or from a recording (docs/view.md).

Live (no FILE): join the swarm with the same Zenoh options as every other process and serve
its 3D scene on a Foxglove WebSocket (open Foxglove, "Open connection", ws://HOST:PORT, and
the layout deploy/foxglove/formation-layout.json). With FILE.mcap: write FILE-view.mcap, the
raw recording with the scene channels added, which Foxglove and Rerun open.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer
from rich.console import Console

from formation.errors import ConfigError
from groundstation.view_live import DEFAULT_PORT
from groundstation.view_scene import arena_box
from transport.lifecycle import setup_logging, stop_on_signals
from transport.session import DEFAULT_SWARM, runtime_config


def _arena(path: Path | None) -> tuple[np.ndarray, np.ndarray] | None:
    if path is None:
        return None
    from groundstation.autopilot import load_arena

    config = load_arena(path)
    return arena_box(config.box_min_m, config.box_max_m)


def convert(recording: Path, out: Path | None, arena: tuple[np.ndarray, np.ndarray] | None,
            console: Console) -> None:
    from groundstation.view_convert import convert_recording, default_out

    target = out or default_out(recording)
    try:
        result = convert_recording(recording, target, arena)
    except FileNotFoundError:
        typer.echo(f"error: {recording}: no such file", err=True)
        raise typer.Exit(2) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line, exit 2
        typer.echo(f"error: {recording}: not a readable MCAP recording ({exc})", err=True)
        raise typer.Exit(2) from None
    console.print(f"wrote {target}: {result.raw_messages} raw messages, "
                  f"{result.scene_messages} scene messages "
                  f"({result.undecodable} undecodable dropped)", highlight=False)


def write_rerun(recording: Path, rrd: Path, arena: tuple[np.ndarray, np.ndarray] | None,
                console: Console) -> None:
    try:
        import rerun  # noqa: F401
    except ImportError:
        typer.echo("error: --rerun needs rerun-sdk: pip install rerun-sdk", err=True)
        raise typer.Exit(2) from None
    from groundstation.view_rerun import write_rrd

    console.print(f"wrote {rrd}: {write_rrd(recording, rrd, arena)} scenes", highlight=False)


def serve(swarm: str, zenoh_config: Path | None, zenoh_connect: list[str],
          security_dir: Path | None, host: str, port: int,
          arena: tuple[np.ndarray, np.ndarray] | None, duration: float | None,
          console: Console) -> None:
    from groundstation.view_live import LiveView
    from transport.zenoh_config import open_session

    stop = stop_on_signals()
    session = open_session(runtime_config(zenoh_config, zenoh_connect or None,
                                          security_dir=security_dir))
    try:
        view = LiveView(session, swarm, host=host, port=port, arena=arena)
    except Exception as exc:  # noqa: BLE001 - a port in use is one line, exit 2
        session.close()
        typer.echo(f"error: cannot serve on {host}:{port} ({exc})", err=True)
        raise typer.Exit(2) from None
    console.print(f"\\[view] swarm {swarm!r}: Foxglove WebSocket on {view.address}",
                  highlight=False)
    started = time.monotonic()
    try:
        while not stop.wait(1.0):
            if duration is not None and time.monotonic() - started >= duration:
                break
    finally:
        view.close()
        session.close()
        console.print(f"\\[view] {view.received} samples, {view.dropped} dropped (queue full), "
                      f"{view.feed.undecodable} undecodable, {view.feed.written} scene "
                      "messages", highlight=False)


def view(
    recording: Path | None = typer.Argument(
        None, help="A recording (FILE.mcap) to convert; without it, serve the live swarm."),
    out: Path | None = typer.Option(None, help="Converted recording (default FILE-view.mcap)."),
    rerun: Path | None = typer.Option(
        None, help="With FILE: also log the scene with rerun-sdk to this .rrd (open it with "
        "`rerun FILE.rrd`; needs `pip install rerun-sdk`; a picture of it: `python -m "
        "groundstation.view_screenshot FILE.mcap OUT.png`, docs/view.md)."),
    port: int = typer.Option(DEFAULT_PORT, help="Live: the Foxglove WebSocket port."),
    host: str = typer.Option("127.0.0.1", help="Live: the address to serve on (0.0.0.0: "
                             "every interface)."),
    arena: Path | None = typer.Option(None, help="Arena autopilot TOML: draw its box."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    zenoh_config: Path | None = typer.Option(None),
    zenoh_connect: list[str] = typer.Option([]),
    security_dir: Path | None = typer.Option(None),
    duration: float | None = typer.Option(None, help="Live: stop after this many seconds."),
    log_level: str = typer.Option("WARNING"),
) -> None:
    """Show the swarm in Foxglove: live over a WebSocket, or a recording with its scene."""
    setup_logging("view", log_level)
    console = Console()
    try:
        box = _arena(arena)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if recording is not None and duration is not None:
        typer.echo("error: --duration is for the live view, not a recording FILE", err=True)
        raise typer.Exit(2)
    if recording is not None:
        convert(recording, out, box, console)
        if rerun is not None:
            write_rerun(recording, rerun, box, console)
        return
    if rerun is not None or out is not None:
        typer.echo("error: --rerun and --out need a recording FILE", err=True)
        raise typer.Exit(2)
    serve(swarm, zenoh_config, zenoh_connect, security_dir, host, port, box, duration, console)
