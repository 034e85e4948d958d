"""The `formation` command: one typer app whose subcommands delegate to each package."""

from collections.abc import Callable

import typer

from agent.bench_mpc import bench_mpc
from agent.cli import agent
from campaign.fly_cli import fly
from campaign.montecarlo_cli import bench_montecarlo, montecarlo
from campaign.switches import switches
from formation.cli import rigidity
from groundstation.cli import gs
from groundstation.view_cli import view
from launcher.bench_protocol import bench_protocol
from launcher.bench_swarm import bench_swarm
from launcher.demo import demo
from launcher.doctor import doctor
from launcher.plot_cli import plot, report
from launcher.swarm_cli import swarm
from mocap.cli import mocap
from simulator.cli import sim
from transport.zenoh_config import router

app = typer.Typer(no_args_is_help=True, help="Bearing-formation NMPC runtime.",
                  pretty_exceptions_show_locals=False)


@app.callback()
def main() -> None:
    """Fly quadrotor bearing formations with per-agent NMPC over Zenoh."""


COMMANDS: dict[str, Callable[..., None]] = {
    # the main job and the math
    "demo": demo, "rigidity": rigidity,
    # in-process, lock-step
    "fly": fly, "montecarlo": montecarlo, "switches": switches,
    # the processes of a swarm, and the swarm
    "sim": sim, "agent": agent, "gs": gs, "router": router, "mocap": mocap, "swarm": swarm,
    # recordings, deployment and preflight
    "plot": plot, "report": report, "view": view, "doctor": doctor,
}
BENCHMARKS: dict[str, Callable[..., None]] = {
    "mpc": bench_mpc, "montecarlo": bench_montecarlo, "swarm": bench_swarm,
    "protocol": bench_protocol}

for name, command in COMMANDS.items():
    app.command(name)(command)

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that print ratios and rates.")
for name, command in BENCHMARKS.items():
    bench_app.command(name)(command)
app.add_typer(bench_app, name="bench")
