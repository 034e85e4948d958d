"""The `formation` command: one typer app whose subcommands delegate to each package."""

import typer

from agent.bench_mpc import bench_mpc
from agent.cli import agent
from campaign.fly_cli import fly
from campaign.montecarlo_cli import bench_montecarlo, montecarlo
from formation.cli import rigidity
from groundstation.cli import gs
from launcher.agent_config import agent_config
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


app.command("rigidity")(rigidity)
app.command("fly")(fly)
app.command("demo")(demo)
app.command("montecarlo")(montecarlo)

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that print ratios and rates.")
app.add_typer(bench_app, name="bench")
bench_app.command("montecarlo")(bench_montecarlo)
bench_app.command("mpc")(bench_mpc)
bench_app.command("swarm")(bench_swarm)
app.command("agent")(agent)
app.command("sim")(sim)
app.command("gs")(gs)
app.command("router")(router)
app.command("swarm")(swarm)
app.command("plot")(plot)
app.command("report")(report)

app.command("mocap")(mocap)
app.command("doctor")(doctor)
app.command("agent-config")(agent_config)
