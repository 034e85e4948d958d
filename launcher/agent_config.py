"""`formation agent-config FILE`: a vehicle's agent TOML as the equivalent `formation agent`
command line (printed, or exec'd with --exec, which is what formation-agent@.service runs).

`formation agent` has no --config option; this maps load_agent_config's fields onto its flags.
Fields without a flag (the NMPC horizon and step, RTI iterations, rigidity gain, [limits]) are
listed on stderr: the agent uses its built-in values for them.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

import typer

from formation.errors import ConfigError
from launcher.deploy_config import AgentConfig, load_agent_config

UNMAPPED = ("controller.horizon_steps", "controller.step_s", "controller.sqp_iterations",
            "controller.rigidity_gain", "limits.*")


def agent_arguments(config: AgentConfig) -> list[str]:
    """The `formation agent` arguments (after the subcommand) for a vehicle config."""
    args = ["--id", str(config.id), "--swarm", config.swarm,
            "--controller", config.controller.kind, "--rate", f"{config.controller.rate_hz:g}",
            "--vehicle", "mavsdk", "--mavsdk-url", config.mavsdk_url,
            "--takeoff-height", f"{config.takeoff_height_m:g}"]
    if config.zenoh_config is not None:
        args += ["--zenoh-config", str(config.zenoh_config)]
    return args


def agent_config(
    path: Path = typer.Argument(..., help="deploy/vehicles/agent-<id>.toml"),
    exec_: bool = typer.Option(False, "--exec", help="Replace this process with the agent."),
    extra: list[str] = typer.Option([], "--agent-arg", help="Extra `formation agent` argument."),
) -> None:
    """Print (or run, with --exec) the `formation agent` command a vehicle TOML describes."""
    try:
        config = load_agent_config(path)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    args = agent_arguments(config) + list(extra)
    typer.echo(f"note: not applied (no `formation agent` flag): {', '.join(UNMAPPED)}",
               err=True)
    if not exec_:
        typer.echo(shlex.join(["formation", "agent", *args]))
        return
    sys.stdout.flush()
    os.execv(sys.executable, [sys.executable, "-m", "launcher", "agent", *args])
