"""`formation agent`: one vehicle's control process."""

from __future__ import annotations

from pathlib import Path

import typer

from agent.core import AgentCore, AgentCoreConfig
from agent.process import AgentLoopConfig, AgentProcess
from agent.vehicle import VehicleInterface
from formation.vehicle import VehicleParams, load_vehicle_params
from transport.bus import Bus
from transport.lifecycle import setup_logging, stop_on_signals
from transport.session import DEFAULT_SWARM, open_bus


def make_vehicle(kind: str, bus: Bus, agent_id: int, mavsdk_url: str | None,
                 params: VehicleParams, takeoff_height_m: float) -> VehicleInterface:
    if kind == "zenoh":
        from agent.vehicle_zenoh import ZenohVehicle

        return ZenohVehicle(bus, agent_id)
    if kind == "mavsdk":
        from agent.vehicle_mavsdk import MavsdkConfig, MavsdkVehicle, default_url

        url = mavsdk_url or default_url(agent_id)
        return MavsdkVehicle(params, MavsdkConfig(url=url, takeoff_height_m=takeoff_height_m))
    raise typer.BadParameter(f"unknown vehicle backend {kind!r} (zenoh or mavsdk)")


def agent(
    agent_id: int = typer.Option(..., "--id", help="This agent's id in the formation."),
    controller: str = typer.Option("mpc", help="mpc or rigidity."),
    rate: float = typer.Option(50.0, help="Control loop rate (Hz)."),
    vehicle: str = typer.Option("zenoh", help="Vehicle backend: zenoh (simulator) or mavsdk."),
    mavsdk_url: str | None = typer.Option(None, help="MAVSDK URL (default udpin://0.0.0.0:14540+id)."),
    takeoff_height: float = typer.Option(1.5, help="Take-off height for the mavsdk backend (m)."),
    swarm: str = typer.Option(DEFAULT_SWARM, help="Swarm name (the key-space prefix)."),
    zenoh_config: Path | None = typer.Option(None, help="Zenoh JSON5 config (deployment)."),
    zenoh_connect: list[str] = typer.Option([], help="Endpoint(s) to dial (peer mode)."),
    security_dir: Path | None = typer.Option(None, help="Certificates for *-secure configs."),
    max_age: float = typer.Option(0.3, help="Measurements older than this get weight 0 (s)."),
    d_hat: float = typer.Option(2.0, help="Constant distance estimate d_hat (m)."),
    gs_timeout: float = typer.Option(5.0, help="Hold after this long without the ground station."),
    autostart: bool = typer.Option(False, help="Fly on the first formation, without 'start'."),
    vehicle_params: Path | None = typer.Option(None, "--vehicle-params", help="Vehicle TOML."),
    log_level: str = typer.Option("INFO"),
) -> None:
    """Run one agent: bearings and neighbours in over Zenoh, NMPC at 50 Hz, commands out."""
    log = setup_logging(f"agent/{agent_id}", log_level)
    stop = stop_on_signals()
    params = load_vehicle_params(vehicle_params) if vehicle_params else VehicleParams()
    core_config = AgentCoreConfig(controller=controller, max_measurement_age_s=max_age,
                                  d_hat_m=d_hat)
    nmpc = None
    if controller == "mpc":
        from agent.nmpc import BearingNmpc, NmpcConfig

        nmpc = BearingNmpc(NmpcConfig(control_period_s=1.0 / rate), params)
    core = AgentCore(agent_id, params, core_config, nmpc)
    bus = open_bus(swarm, f"agent/{agent_id}", zenoh_config, zenoh_connect or None,
                   security_dir=security_dir)
    backend = None
    try:
        backend = make_vehicle(vehicle, bus, agent_id, mavsdk_url, params, takeoff_height)
        backend.start()
        log.info("vehicle ready (%s); control loop at %.0f Hz with %s", vehicle, rate,
                 controller)
        process = AgentProcess(core, bus, backend, AgentLoopConfig(
            rate_hz=rate, gs_timeout_s=gs_timeout, autostart=autostart))
        process.run(stop)
        log.info("control loop: %d ticks, %d deadline misses, %.2f s slipped",
                 process.loop.ticks, process.loop.overruns, process.loop.slipped_s)
    finally:
        if backend is not None:
            backend.shutdown()
        bus.close()
        log.info("stopped")
