"""`formation mocap`: the motion-capture bridge, in place of `formation sim`'s sensing."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import typer

from formation.errors import ConfigError
from formation.spec import FormationSpec, load_formation, resolve_formation
from mocap.bridge import BridgeOptions, MocapBridge
from mocap.poses import PoseSource
from transport.lifecycle import (
    REALTIME_PRIORITY_HELP,
    check_realtime_priority_or_exit,
    setup_logging,
    stop_on_signals,
    use_realtime_priority,
)
from transport.session import DEFAULT_SWARM, open_bus

SOURCES = ("vicon", "qualisys", "optitrack", "vrpn", "nokov", "motionanalysis",
           "motioncapture-mock", "replay", "px4")


def parse_bodies(text: str) -> dict[int, str]:
    """'0=cf1,1=cf2' -> {0: 'cf1', 1: 'cf2'} (for px4: id=MAVSDK URL)."""
    bodies: dict[int, str] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        agent_id, sep, name = item.partition("=")
        if not sep or not agent_id.strip().isdigit() or not name.strip():
            raise typer.BadParameter(f"--bodies: expected id=name, got {item!r}")
        bodies[int(agent_id)] = name.strip()
    return bodies


def parse_ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated ids, got {text!r}") from None


def parse_origin(text: str | None) -> tuple[float, float, float] | None:
    if not text:
        return None
    values = [float(v) for v in text.split(",")]
    if len(values) != 3:
        raise typer.BadParameter("--px4-origin: expected lat,lon,alt")
    return values[0], values[1], values[2]


def make_source(source: str, spec: FormationSpec, names: dict[int, str], *, host: str | None,
                rate: float, replay: Path | None, replay_loop: bool, replay_speed: float,
                mock_bodies: str | None, mock_omit: tuple[int, ...], px4_base_port: int,
                px4_position: str, px4_origin: str | None) -> tuple[PoseSource, dict[int, str]]:
    """The PoseSource and the body names the bridge looks up (px4: one per vehicle URL)."""
    from mocap import sources

    if source == "motioncapture-mock":
        bodies = mock_bodies or sources.mock_rigid_bodies(spec, names, mock_omit)
        return sources.connect_mock(bodies, rate), names
    if source == "replay":
        from mocap.replay import ReplayMotionCapture, load_recording

        if replay is None:
            raise typer.BadParameter("--source replay needs --replay FILE")
        frames = load_recording(replay)
        mocap = ReplayMotionCapture(frames, loop=replay_loop, speed=replay_speed)
        return sources.MotionCaptureSource(mocap), names
    if source == "px4":
        from mocap.px4_source import Px4Source, default_px4_url

        urls = {i: names.get(i) or default_px4_url(i, host or "0.0.0.0", px4_base_port)
                for i in spec.ids}
        px4_names = {i: f"vehicle{i}" for i in spec.ids}
        px4 = Px4Source({px4_names[i]: url for i, url in urls.items()}, position=px4_position,
                        origin=parse_origin(px4_origin))
        return px4, px4_names
    return sources.connect_system(source, host), names


def mocap(
    formation: str = typer.Option("fig4-4", help="Formation TOML or a shipped name."),
    source: str = typer.Option("vicon", help="|".join(SOURCES)),
    host: str | None = typer.Option(None, help="Mocap server address (px4: udpin host)."),
    bodies: str = typer.Option("", help="id=rigid-body name,... (default cf<id>); "
                               "px4: id=MAVSDK URL."),
    rate: float = typer.Option(50.0, help="Bearings and sim/mocap rate (Hz): the agents' "
                               "control rate (each bearing sample releases a step)."),
    frame: str = typer.Option("yaw", help="yaw ((7), from each body's orientation) or body."),
    stale_after: float = typer.Option(0.2, help="A pose older than this is stale (s)."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    zenoh_config: Path | None = typer.Option(None),
    zenoh_connect: list[str] = typer.Option([]),
    security_dir: Path | None = typer.Option(None),
    replay: Path | None = typer.Option(None, help="--source replay: CSV or JSON recording."),
    replay_loop: bool = typer.Option(False, help="Repeat the recording."),
    replay_speed: float = typer.Option(1.0),
    mock_bodies: str | None = typer.Option(None, help="Mock: name(x,y,z,qw,qx,qy,qz);... "
                                           "(default: the formation's desired poses)."),
    mock_omit: str = typer.Option("", help="Mock: ids left out of the default bodies."),
    px4_base_port: int = typer.Option(14540, help="px4: vehicle <id> on udpin port + id."),
    px4_position: str = typer.Option("local", help="px4: local (shared EKF frame) or "
                                     "global (SITL: lat/lon projected to ENU)."),
    px4_origin: str | None = typer.Option(None, help="px4 global: lat,lon,alt of the origin."),
    duration: float | None = typer.Option(None, help="Stop after this long (s)."),
    status_interval: float = typer.Option(5.0, help="Status line every this many s (0: off)."),
    stats_out: Path | None = typer.Option(None, help="Write the counters JSON here at exit."),
    realtime_priority: int = typer.Option(0, help=REALTIME_PRIORITY_HELP),
    log_level: str = typer.Option("INFO"),
) -> None:
    """Publish bearings and mocap truth from a motion-capture system (or PX4 telemetry)."""
    check_realtime_priority_or_exit(realtime_priority)
    log = setup_logging("mocap", log_level)
    stop = stop_on_signals()
    if source not in SOURCES:
        raise typer.BadParameter(f"--source: one of {', '.join(SOURCES)}")
    try:
        spec = load_formation(resolve_formation(formation))
        explicit = parse_bodies(bodies)
        names = explicit if source == "px4" else {i: f"cf{i}" for i in spec.ids} | explicit
        pose_source, names = make_source(
            source, spec, names, host=host, rate=rate, replay=replay, replay_loop=replay_loop,
            replay_speed=replay_speed, mock_bodies=mock_bodies, mock_omit=parse_ids(mock_omit),
            px4_base_port=px4_base_port, px4_position=px4_position, px4_origin=px4_origin)
    except (ConfigError, RuntimeError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    bus = open_bus(swarm, "sim", zenoh_config, zenoh_connect or None, security_dir=security_dir)
    options = BridgeOptions(rate_hz=rate, stale_s=stale_after, frame=frame,
                            status_interval_s=status_interval)
    bridge = MocapBridge(bus, spec, names, options)
    log.info("bridging %s for %d bodies of %s at %.0f Hz (%s frame)", source, spec.n,
             spec.name, rate, frame)
    try:
        use_realtime_priority(realtime_priority)
        bridge.run(pose_source, stop, duration)
    finally:
        bus.close()
        bridge.print_status()
        if stats_out:
            stats_out.write_text(json.dumps(bridge.stats.as_dict()))
        log.info("stopped")
    if bridge.reader_alive:  # blocked inside the native library: do not wait for it
        sys.stdout.flush()
        os._exit(0)
