"""`formation gs`: the ground station (headless by default)."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console

from formation.errors import ConfigError
from formation.metrics import describe_error
from formation.spec import load_formation, resolve_formation
from groundstation.process import GroundStation
from transport.lifecycle import setup_logging, stop_on_signals
from transport.session import DEFAULT_SWARM, open_bus


def gs(
    formation: str = typer.Option("fig4-4", help="Formation TOML or a shipped name."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    zenoh_config: Path | None = typer.Option(None),
    zenoh_connect: list[str] = typer.Option([]),
    security_dir: Path | None = typer.Option(None),
    start_when_alive: int = typer.Option(
        0, help="Send 'start' once this many agents are alive (0: never, wait for a pilot)."),
    duration: float | None = typer.Option(None, help="Stop after this many seconds."),
    log_level: str = typer.Option("WARNING"),
) -> None:
    """Publish the formation, M_d and commands; show who is alive and the bearing error."""
    setup_logging("gs", log_level)
    console = Console()
    stop = stop_on_signals()
    try:
        spec = load_formation(resolve_formation(formation))
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    bus = open_bus(swarm, "gs", zenoh_config, zenoh_connect or None, security_dir=security_dir)
    station = GroundStation(bus, spec)
    started_at = time.monotonic()
    state = {"started": False, "printed": 0.0}

    def on_tick(_now: float) -> None:
        view = station.view
        if start_when_alive and not state["started"] and len(view.alive) >= start_when_alive:
            station.command("start")
            state["started"] = True
        mono = time.monotonic()
        if mono - state["printed"] >= 1.0:
            state["printed"] = mono
            error = view.error
            text = describe_error(error)
            console.print(f"[gs] t={mono - started_at:5.1f}s alive={sorted(view.alive)} "
                          f"sim={'up' if view.sim_alive else 'down'} error={text} "
                          f"rejected={bus.rejects.total}", highlight=False)
        if duration is not None and mono - started_at >= duration:
            stop.set()

    try:
        station.run(stop, on_tick)
    finally:
        bus.close()
