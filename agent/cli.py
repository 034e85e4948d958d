"""`formation agent`: one vehicle's control process."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

import agent.collision_flags as soft
from agent.core import AgentCore, AgentCoreConfig
from agent.modes import DHatMode, FovSearch
from agent.process import AgentLoopConfig, AgentProcess
from agent.rigidity_controller import RigidityConfig
from agent.vehicle import Vehicle, VehicleError
from agent.vehicle_config import (
    AgentConfig,
    ControllerSettings,
    load_agent_config,
    nmpc_config_with,
    rigidity_config_with,
    vehicle_params_with_limits,
)
from formation.errors import ConfigError
from formation.vehicle import VehicleParams, load_vehicle_params
from transport.bus import Bus
from transport.lifecycle import (
    REALTIME_PRIORITY_HELP,
    check_realtime_priority_or_exit,
    setup_logging,
    stop_on_signals,
    use_realtime_priority,
)
from transport.session import DEFAULT_SWARM, open_bus

VEHICLES = ("mavsdk", "zenoh")
DEFAULT_RATE_HZ = 50.0
DEFAULT_TAKEOFF_M = 1.5
START_TIMEOUT_S = {"mavsdk": 60.0, "zenoh": 10.0}
"""Connect, arm, take off and enter offboard (mavsdk); the simulator's first state (zenoh)."""


@dataclass(frozen=True)
class AgentFlags:
    """The `formation agent` flags a vehicle config may also set (None: not given)."""

    agent_id: int | None = None
    controller: str | None = None
    rate: float | None = None
    vehicle: str = "mavsdk"
    mavsdk_url: str | None = None
    takeoff_height: float | None = None
    swarm: str | None = None
    zenoh_config: Path | None = None
    vehicle_params: Path | None = None
    max_age: float = 0.3
    d_hat: float = 2.0
    collision_avoidance: str = "off"
    min_distance: float = soft.DEFAULT_MIN_DISTANCE_M
    fov_constraint: str = "off"
    fov_deg: float | None = None
    tilt_limit_deg: str | None = None
    """--tilt-limit-deg as given (degrees or off; None: not given)."""
    collision_penalty: float = soft.DEFAULT_COLLISION_PENALTY
    d_hat_source: str = "desired"
    neighbour_plans: str = "off"
    fov_search: str = "off"


@dataclass(frozen=True)
class AgentSettings:
    """The command line and the --config file, merged: what the agent runs with."""

    agent_id: int
    swarm: str
    controller: str
    rate_hz: float
    vehicle: str
    mavsdk_url: str | None
    takeoff_height_m: float
    zenoh_config: Path | None
    params: VehicleParams
    core: AgentCoreConfig
    nmpc_settings: ControllerSettings
    soft_constraints: soft.SoftConstraintFlags = soft.SoftConstraintFlags()


def _pick(config: AgentConfig | None, field: str, file_value: Any, flag: str,
          flag_value: Any, default: Any) -> Any:
    """One setting from the flag or the file (both, and different: an error), else the
    default."""
    if file_value is not None and flag_value is not None and file_value != flag_value:
        assert config is not None
        raise config.error(field, f"{_shown(file_value)} here, but {flag} "
                           f"{_shown(flag_value)}: set it in one place")
    if flag_value is not None:
        return flag_value
    return default if file_value is None else file_value


def _nmpc_tilt_limit(config: AgentConfig | None, file_tilt: float | None,
                     flag: str | None) -> float | None:
    """The NMPC's tilt bound: the file's [limits] max_tilt_deg or --tilt-limit-deg (both, and
    different: an error), else the default bound."""
    if flag is None:
        return soft.parse_tilt_limit(None) if file_tilt is None else file_tilt
    try:
        flag_limit = soft.parse_tilt_limit(flag)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--tilt-limit-deg") from None
    if file_tilt is not None and flag_limit != file_tilt:
        assert config is not None
        raise config.error("limits.max_tilt_deg", f"{file_tilt!r} here, but --tilt-limit-deg "
                           f"{flag}: set it in one place")
    return flag_limit


def _shown(value: Any) -> str:
    return str(value) if isinstance(value, Path) else repr(value)


def _refuse_unused(config: AgentConfig | None, vehicle: str) -> None:
    """A field the chosen vehicle would ignore is an error, not silence."""
    if config is None or vehicle == "mavsdk":
        return
    for field, value in (("mavsdk_url", config.mavsdk_url),
                         ("takeoff_height_m", config.takeoff_height_m)):
        if value is not None:
            raise config.error(field, f"only --vehicle mavsdk uses it (this is --vehicle "
                               f"{vehicle})")


def resolve_settings(flags: AgentFlags, config_path: Path | None) -> AgentSettings:
    """Merge the flags with the --config file; raises ConfigError (exit 2)."""
    config = load_agent_config(config_path) if config_path is not None else None
    file = config or AgentConfig(id=-1)
    ctl = file.controller

    def pick(field: str, file_value: Any, flag: str, default: Any) -> Any:
        attr = "agent_id" if flag == "--id" else flag.removeprefix("--").replace("-", "_")
        return _pick(config, field, file_value, flag, getattr(flags, attr), default)

    agent_id = pick("id", config.id if config else None, "--id", None)
    if agent_id is None:
        raise typer.BadParameter("give --id, or --config with an id", param_hint="--id")
    vehicle = flags.vehicle
    if vehicle not in VEHICLES:
        raise typer.BadParameter(f"{vehicle!r}: expected one of {', '.join(VEHICLES)}",
                                 param_hint="--vehicle")
    _refuse_unused(config, vehicle)
    params = load_vehicle_params(flags.vehicle_params) if flags.vehicle_params \
        else VehicleParams()
    params = vehicle_params_with_limits(params, file.limits, file.source)
    controller = pick("controller.kind", ctl.kind, "--controller", "mpc")
    file_tilt = None if file.limits.max_tilt_rad is None else \
        round(math.degrees(file.limits.max_tilt_rad), 9)
    if controller != "mpc" and flags.tilt_limit_deg is not None:
        raise typer.BadParameter("only the mpc controller uses it (the rigidity baseline's "
                                 "tilt limit is [limits] max_tilt_deg)",
                                 param_hint="--tilt-limit-deg")
    tilt_limit = _nmpc_tilt_limit(config, file_tilt, flags.tilt_limit_deg) \
        if controller == "mpc" else None
    try:
        soft_constraints = soft.SoftConstraintFlags.parse(
            flags.collision_avoidance, flags.min_distance, flags.fov_constraint, flags.fov_deg,
            tilt_limit, flags.collision_penalty)
        neighbour_plans = soft.parse_on_off(flags.neighbour_plans, "--neighbour-plans")
        fov_search = FovSearch(soft.parse_fov_search(flags.fov_search))
        soft.parse_d_hat_source(flags.d_hat_source, "--d-hat-source",
                                soft.D_HAT_SOURCES_REALTIME)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    rigidity = rigidity_config_with(RigidityConfig(), ctl, file.limits)
    return AgentSettings(
        agent_id=agent_id, swarm=pick("swarm", file.swarm, "--swarm", DEFAULT_SWARM),
        controller=controller,
        rate_hz=pick("controller.rate_hz", ctl.rate_hz, "--rate", DEFAULT_RATE_HZ),
        vehicle=vehicle, mavsdk_url=pick("mavsdk_url", file.mavsdk_url, "--mavsdk-url", None),
        takeoff_height_m=pick("takeoff_height_m", file.takeoff_height_m, "--takeoff-height",
                              DEFAULT_TAKEOFF_M),
        zenoh_config=pick("zenoh_config", file.zenoh_config, "--zenoh-config", None),
        params=params,
        core=AgentCoreConfig(controller=controller, max_measurement_age_s=flags.max_age,
                             d_hat_m=flags.d_hat, rigidity=rigidity,
                             d_hat_mode=DHatMode(flags.d_hat_source),
                             neighbour_plans=neighbour_plans, fov_search=fov_search),
        nmpc_settings=ctl, soft_constraints=soft_constraints)


def make_vehicle(settings: AgentSettings, bus: Bus) -> Vehicle:
    if settings.vehicle == "zenoh":
        from agent.vehicle_zenoh import ZenohVehicle

        return ZenohVehicle(bus, settings.agent_id)
    from agent.vehicle_mavsdk import MavsdkConfig, MavsdkVehicle, default_url

    url = settings.mavsdk_url or default_url(settings.agent_id)
    return MavsdkVehicle(settings.params, MavsdkConfig(
        url=url, takeoff_height_m=settings.takeoff_height_m))


def make_core(settings: AgentSettings) -> AgentCore:
    nmpc = None
    if settings.controller == "mpc":
        from agent.nmpc import NmpcConfig
        from agent.solver_clock import CpuTimedNmpc

        base = NmpcConfig(control_period_s=1.0 / settings.rate_hz,
                          **settings.soft_constraints.nmpc_changes())
        nmpc = CpuTimedNmpc(nmpc_config_with(base, settings.nmpc_settings), settings.params)
    return AgentCore(settings.agent_id, settings.params, settings.core, nmpc)


def agent(
    agent_id: int | None = typer.Option(None, "--id",
                                        help="This agent's id in the formation (or --config's)."),
    config: Path | None = typer.Option(
        None, "--config", help="Vehicle TOML (deploy/vehicles/agent-<id>.toml); every field "
        "acts (docs/vehicles.md); a flag may repeat a field's value, not change it."),
    controller: str | None = typer.Option(None, help="mpc or rigidity (default mpc)."),
    rate: float | None = typer.Option(None, help="Control loop rate (Hz) (default 50)."),
    vehicle: str = typer.Option(
        AgentFlags.vehicle, help="mavsdk (PX4 offboard through MAVLink, as on a real "
        "vehicle) or zenoh (the simulator's direct path)."),
    mavsdk_url: str | None = typer.Option(
        None, help="MAVSDK URL (default udpin://0.0.0.0:14540+id)."),
    takeoff_height: float | None = typer.Option(
        None, help="Take-off height for the mavsdk vehicle (m) (default 1.5)."),
    swarm: str | None = typer.Option(None, help="Swarm name, the key-space prefix "
                                     f"(default {DEFAULT_SWARM})."),
    zenoh_config: Path | None = typer.Option(None, help="Zenoh JSON5 config (deployment)."),
    zenoh_connect: list[str] = typer.Option([], help="Endpoint(s) to dial (peer mode)."),
    security_dir: Path | None = typer.Option(None, help="Certificates for *-secure configs."),
    max_age: float = typer.Option(AgentFlags.max_age,
                                  help="Measurements older than this get weight 0 (s)."),
    d_hat: float = typer.Option(AgentFlags.d_hat, help="Constant distance estimate d_hat (m)."),
    gs_timeout: float = typer.Option(5.0, help="Hold after this long without the ground station."),
    autostart: bool = typer.Option(False, help="Fly on the first formation, without 'start'."),
    vehicle_params: Path | None = typer.Option(None, "--vehicle-params",
                                               help="Vehicle model TOML (a vehicle table)."),
    log_level: str = typer.Option("INFO"),
    collision_avoidance: str = typer.Option(AgentFlags.collision_avoidance,
                                            help=soft.COLLISION_AVOIDANCE_HELP),
    min_distance: float = typer.Option(AgentFlags.min_distance, help=soft.MIN_DISTANCE_HELP),
    collision_penalty: float = typer.Option(AgentFlags.collision_penalty,
                                            help=soft.COLLISION_PENALTY_HELP),
    fov_constraint: str = typer.Option(AgentFlags.fov_constraint,
                                       help=soft.FOV_CONSTRAINT_HELP),
    fov_deg: float | None = typer.Option(AgentFlags.fov_deg, help=(
        "The camera's field of view (full cone about body +x, deg) for --fov-constraint.")),
    tilt_limit_deg: str | None = typer.Option(AgentFlags.tilt_limit_deg,
                                                help=soft.TILT_LIMIT_HELP),
    d_hat_source: str = typer.Option(AgentFlags.d_hat_source, help=soft.D_HAT_SOURCE_HELP),
    neighbour_plans: str = typer.Option(AgentFlags.neighbour_plans,
                                        help=soft.NEIGHBOUR_PLANS_HELP),
    fov_search: str = typer.Option(AgentFlags.fov_search, help=soft.FOV_SEARCH_HELP),
    realtime_priority: int = typer.Option(0, help=REALTIME_PRIORITY_HELP),
) -> None:
    """Run one agent: bearings and neighbours in over Zenoh, NMPC at 50 Hz, commands out."""
    check_realtime_priority_or_exit(realtime_priority)
    flags = AgentFlags(agent_id=agent_id, controller=controller, rate=rate, vehicle=vehicle,
                       mavsdk_url=mavsdk_url, takeoff_height=takeoff_height, swarm=swarm,
                       zenoh_config=zenoh_config, vehicle_params=vehicle_params,
                       max_age=max_age, d_hat=d_hat, collision_avoidance=collision_avoidance,
                       min_distance=min_distance, collision_penalty=collision_penalty,
                       fov_constraint=fov_constraint,
                       fov_deg=fov_deg, tilt_limit_deg=tilt_limit_deg,
                       d_hat_source=d_hat_source, neighbour_plans=neighbour_plans,
                       fov_search=fov_search)
    try:
        settings = resolve_settings(flags, config)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    run_agent(settings, zenoh_connect, security_dir, gs_timeout, autostart, log_level,
              realtime_priority)


def run_agent(settings: AgentSettings, zenoh_connect: list[str], security_dir: Path | None,
              gs_timeout_s: float, autostart: bool, log_level: str,
              realtime_priority: int = 0) -> None:
    log = setup_logging(f"agent/{settings.agent_id}", log_level)
    stop = stop_on_signals()
    core = make_core(settings)
    bus = open_bus(settings.swarm, f"agent/{settings.agent_id}", settings.zenoh_config,
                   zenoh_connect or None, security_dir=security_dir)
    backend: Vehicle | None = None
    try:
        backend = make_vehicle(settings, bus)
        try:
            backend.start(START_TIMEOUT_S[settings.vehicle], stop)
        except VehicleError:
            if not stop.is_set():
                raise
            log.info("stopped during start-up")
            return
        log.info("vehicle ready (%s); control loop on each own bearing, at most %.0f Hz, "
                 "with %s", settings.vehicle, settings.rate_hz, settings.controller)
        process = AgentProcess(core, bus, backend, AgentLoopConfig(
            rate_hz=settings.rate_hz, gs_timeout_s=gs_timeout_s, autostart=autostart))
        use_realtime_priority(realtime_priority)
        process.run(stop)
        log.info("control loop: %d ticks (%d by the timer fallback), %d deadline misses",
                 process.loop.ticks, process.loop.timer_ticks, process.loop.overruns)
        log.info("stop requested: releasing the vehicle")
    finally:
        if backend is not None:
            backend.shutdown()
        bus.close()
        log.info("stopped")
