"""`formation sim`: the simulated vehicles and their emulated bearings, in real time."""

from __future__ import annotations

from pathlib import Path

import typer

from formation.cli import load_inputs_or_exit
from simulator.process import SimOptions, SimProcess
from transport.lifecycle import (
    REALTIME_PRIORITY_HELP,
    check_realtime_priority_or_exit,
    setup_logging,
    stop_on_signals,
    use_realtime_priority,
)
from transport.session import DEFAULT_SWARM, open_bus


def parse_biases(text: str, n: int) -> tuple[float, ...]:
    """'' -> none; '10' -> the same for all; '10,-5,0' -> per agent (in formation order)."""
    if not text:
        return ()
    values = [float(v) for v in text.split(",")]
    if len(values) == 1:
        return tuple(values * n)
    if len(values) != n:
        raise typer.BadParameter(f"--yaw-bias-deg needs 1 or {n} values, got {len(values)}")
    return tuple(values)


def sim(
    formation: str = typer.Option("fig4-4", help="Formation TOML or a shipped name."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    zenoh_config: Path | None = typer.Option(None),
    zenoh_connect: list[str] = typer.Option([]),
    security_dir: Path | None = typer.Option(None),
    speed: float = typer.Option(1.0, help="Simulation speed (x real time)."),
    bearing_frame: str = typer.Option("yaw", help="yaw (mocap-derived, (7)) or body (camera)."),
    bearing_rate: float = typer.Option(50.0, help="Bearing rate (Hz); each bearing sample "
                                       "releases an agent's control step (50 Hz)."),
    bearing_noise: float | None = typer.Option(None, help="Bearing noise (default: vehicle's)."),
    dropout: float = typer.Option(0.0, help="Probability that a bearing is missing."),
    fov_deg: float | None = typer.Option(None, help="Camera field of view (deg), none = 360."),
    camera_detections: str = typer.Option("off", help=(
        "With --fov-deg: on: each sensor frame also carries every vehicle the camera sees, "
        "with a range from its apparent size (10 % noise; docs/math.md item 21).")),
    yaw_bias_deg: str = typer.Option("", help="Yaw-estimate bias: one value or one per agent."),
    perturb: float = typer.Option(0.5),
    perturb_yaw_deg: float = typer.Option(20.0),
    seed: int = typer.Option(0),
    random_start_: bool = typer.Option(False, "--random-start"),
    lift: float = typer.Option(0.0, help="Metres added to every start altitude."),
    noise: bool = typer.Option(True),
    command_timeout: float = typer.Option(0.5, help="Failsafe hold after this long (s)."),
    physics_dt: float = typer.Option(5e-3, help="Physics (RK4) step (s); 1 / 200 Hz (the "
                                     "rate loop) must be a multiple of it: 5 ms, 2.5 ms, 1 ms."),
    duration: float | None = typer.Option(None, help="Stop after this much simulated time."),
    stats_out: Path | None = typer.Option(None, help="Write command/latency stats JSON here."),
    mavlink: bool = typer.Option(False, help="PX4-compatible MAVLink endpoints (MAVSDK agents);"
                                 " vehicles start landed and wait for arm and takeoff."),
    mavlink_base_port: int = typer.Option(14540, help="Vehicle i sends to this port + i."),
    mavlink_local_base_port: int = typer.Option(14580, help="Vehicle i sends from port + i."),
    mavlink_host: list[str] = typer.Option(["127.0.0.1"], help="Where the agents listen "
                                           "(PX4's -t): one address, or one per vehicle."),
    mavlink_bind: str | None = typer.Option(None, help="Bind the vehicles' sockets here "
                                            "(default: --mavlink-host)."),
    vehicle_params: Path | None = typer.Option(None, "--vehicle-params"),
    realtime_priority: int = typer.Option(0, help=REALTIME_PRIORITY_HELP),
    log_level: str = typer.Option("INFO"),
) -> None:
    """Simulate the formation's vehicles in real time and emulate their bearings."""
    check_realtime_priority_or_exit(realtime_priority)
    log = setup_logging("sim", log_level)
    stop = stop_on_signals()
    spec, params = load_inputs_or_exit(formation, vehicle_params)
    from simulator.starts import initial_poses

    positions, yaws = initial_poses(spec, seed, perturb, perturb_yaw_deg, random_start_, lift)
    endpoint = None
    if mavlink:
        from simulator.mavlink_endpoint import EndpointConfig

        if len(mavlink_host) not in (1, spec.n):
            raise typer.BadParameter(f"give 1 or {spec.n} addresses, got {len(mavlink_host)}",
                                     param_hint="--mavlink-host")
        endpoint = EndpointConfig(host=mavlink_host[0], bind_host=mavlink_bind,
                                  hosts=tuple(mavlink_host) if len(mavlink_host) > 1 else None,
                                  remote_base_port=mavlink_base_port,
                                  local_base_port=mavlink_local_base_port)
        positions = positions.copy()
        positions[:, 2] = 0.0
    ratio = 1.0 / (200.0 * physics_dt) if physics_dt > 0 else 0.0
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6:
        raise typer.BadParameter(f"{physics_dt} s does not divide the 5 ms rate-loop tick",
                                 param_hint="--physics-dt")
    options = SimOptions(mavlink=endpoint, speed=speed, bearing_hz=bearing_rate,
                         bearing_frame=bearing_frame,
                         bearing_noise=bearing_noise, dropout=dropout, fov_deg=fov_deg,
                         camera_detections=_camera_detections(camera_detections, fov_deg),
                         yaw_bias_deg=parse_biases(yaw_bias_deg, spec.n),
                         command_timeout_s=command_timeout, noise=noise, seed=seed,
                         physics_dt_s=physics_dt)
    bus = open_bus(swarm, "sim", zenoh_config, zenoh_connect or None, security_dir=security_dir)
    process = SimProcess(spec, positions, yaws, bus, params, options)
    log.info("simulating %d vehicles of %s at %.1fx real time", spec.n, spec.name, speed)
    try:
        use_realtime_priority(realtime_priority)
        process.run(stop, duration, stats_out)
    finally:
        process.close()
        if stats_out:
            process.write_stats(stats_out)
        bus.close()
        summary = process.stats_summary()
        log.info("stopped (real-time loop: %d overruns, %.2f s slipped)", summary.overruns,
                 summary.slipped_s)


def _camera_detections(switch: str, fov_deg: float | None) -> bool:
    """--camera-detections on|off, which needs --fov-deg."""
    if switch not in ("on", "off"):
        raise typer.BadParameter(f"must be on or off, got {switch!r}",
                                 param_hint="--camera-detections")
    if switch == "on" and fov_deg is None:
        raise typer.BadParameter("needs --fov-deg (a camera)", param_hint="--camera-detections")
    return switch == "on"
