"""`formation gs`: the ground station - steering, sequences, arena, monitor, recording.

Every file option is validated before the ground station joins the swarm; a bad file exits
with code 2 and one line naming the file and the field.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import typer
from rich.console import Console

from formation.errors import ConfigError
from formation.spec import FormationSpec, load_formation, resolve_formation
from groundstation.autopilot import ArenaConfig, load_arena
from groundstation.inputs import INPUT_KINDS, check_input_files, make_input
from groundstation.monitor import Monitor
from groundstation.pilot import FlightDirector
from groundstation.process import GroundStation
from groundstation.sequence import FormationSequence, load_sequence
from transport.lifecycle import (
    REALTIME_PRIORITY_HELP,
    check_realtime_priority_or_exit,
    setup_logging,
    stop_on_signals,
    use_realtime_priority,
)
from transport.session import DEFAULT_SWARM, open_bus


@dataclass(frozen=True)
class GsFiles:
    formations: list[FormationSpec]
    sequence: FormationSequence | None
    arena: ArenaConfig | None
    record: Path | None


def record_path(record: Path, now: datetime | None = None) -> Path:
    """FILE.mcap as given; a directory (existing, or without .mcap) gets a timestamped
    folder inside: DIR/YYYYmmdd-HHMMSS/flight.mcap."""
    if record.suffix == ".mcap" and not record.is_dir():
        return record
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    return record / stamp / "flight.mcap"


def load_files(formation: list[str], sequence: Path | None, input_kind: str,
               mapping: Path | None, script: Path | None, arena: Path | None,
               record: Path | None) -> GsFiles:
    """Everything the options name, validated (ConfigError names the file and the field)."""
    flight = load_sequence(sequence) if sequence is not None else None
    if flight is not None:
        formations = flight.formations
    else:
        formations = [load_formation(resolve_formation(name)) for name in formation]
        if any(sorted(f.ids) != sorted(formations[0].ids) for f in formations):
            raise ConfigError("formation gs", "--formation",
                              "the formations have different agent ids")
    check_input_files(input_kind, mapping, script)
    arena_config = load_arena(arena) if arena is not None else None
    return GsFiles(formations, flight, arena_config,
                   record_path(record) if record is not None else None)


def gs(
    formation: list[str] = typer.Option(
        ["fig4-4"], help="Formation TOML or a shipped name; repeat for a list that "
        "next/previous formation steps through."),
    sequence: Path | None = typer.Option(None, help="Fly a formation sequence TOML."),
    input_kind: str = typer.Option("none", "--input",
                                   help=f"Pilot input: {', '.join(INPUT_KINDS)}."),
    mapping: Path | None = typer.Option(None, help="Joystick mapping TOML (default: "
                                        "deploy/groundstation/joystick-default.toml)."),
    script: Path | None = typer.Option(None, help="Scripted input TOML (--input script)."),
    arena: Path | None = typer.Option(None, help="Arena autopilot TOML (20 Hz, per axis)."),
    monitor: bool = typer.Option(False, help="Live dashboard (plain lines when not a tty)."),
    record: Path | None = typer.Option(
        None, help="Record the swarm's key space: FILE.mcap, or a directory for a "
        "timestamped DIR/YYYYmmdd-HHMMSS/flight.mcap (raw channels and the 3D scene with "
        "Foxglove schemas, docs/view.md)."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    zenoh_config: Path | None = typer.Option(None),
    zenoh_connect: list[str] = typer.Option([]),
    security_dir: Path | None = typer.Option(None),
    start_when_alive: int = typer.Option(
        0, help="Send 'start' once this many agents are alive and ready (hovering in "
                "offboard with their own bearings; 0: never, wait for a pilot)."),
    duration: float | None = typer.Option(None, help="Stop after this many seconds."),
    realtime_priority: int = typer.Option(0, help=REALTIME_PRIORITY_HELP),
    log_level: str = typer.Option("WARNING"),
) -> None:
    """Publish the formation, M_d and commands from a pilot, a script or a sequence."""
    check_realtime_priority_or_exit(realtime_priority)
    setup_logging("gs", log_level)
    console = Console()
    try:
        files = load_files(formation, sequence, input_kind, mapping, script, arena, record)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    stop = stop_on_signals()
    pilot = make_input(input_kind, mapping, script)
    if pilot.reports_connection and not pilot.read(0.0).connected:
        console.print("[gs] no joystick: M_d is zero until one is plugged in", highlight=False)
    bus = open_bus(swarm, "gs", zenoh_config, zenoh_connect or None, security_dir=security_dir)
    station = GroundStation(bus, files.formations[0])
    director = FlightDirector(station, files.formations, pilot, sequence=files.sequence,
                              arena=files.arena, start_when_alive=start_when_alive)
    recorder = None
    if files.record is not None:
        from groundstation.recorder_process import SwarmRecorder
        from groundstation.view_scene import arena_box

        box = arena_box(files.arena.box_min_m, files.arena.box_max_m) if files.arena else None
        recorder = SwarmRecorder(bus.session, swarm, files.record, metadata={
            "formations": ",".join(f.name for f in files.formations),
            "sequence": files.sequence.name if files.sequence else "",
            "input": input_kind}, arena=box)
        console.print(f"[gs] recording to {files.record}", highlight=False)
    view = Monitor(station, director, live=monitor).start()
    started_at = time.monotonic()

    def on_tick(now: float) -> None:
        director.tick(now)
        if duration is not None and time.monotonic() - started_at >= duration:
            stop.set()

    try:
        use_realtime_priority(realtime_priority)
        station.run(stop, on_tick)
    finally:
        view.stop()
        pilot.close()
        console.print(f"[gs] real-time loop: {station.loop.overruns} overruns, "
                      f"{station.loop.slipped_s:.2f} s slipped", highlight=False)
        if recorder is not None:
            recorder.close()
            console.print(f"[gs] recorded {recorder.messages_written} messages "
                          f"({recorder.undecodable} undecodable) to {files.record}",
                          highlight=False)
        bus.close()
