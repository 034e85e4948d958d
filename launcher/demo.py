"""`formation demo`: the most complete main job the project has (what `make demo` runs)."""

from __future__ import annotations

import subprocess
import sys

import typer
from rich.console import Console

from formation.rigidity import rigidity_report
from formation.spec import formations_dir, load_formation

DEMO_ARENA = formations_dir().parent / "groundstation" / "arena-demo.toml"


def check_shipped_formations(console: Console) -> bool:
    ok = True
    for path in sorted(formations_dir().glob("*.toml")):
        spec = load_formation(path)
        report = rigidity_report(spec.positions, spec.yaws_rad, spec.edges)
        ok &= report.rigid
        verdict = "[green]rigid[/]" if report.rigid else "[red]NOT rigid[/]"
        console.print(f"  {spec.name:10s} n={report.n} |E|={report.edges:2d} "
                      f"rank={report.rank}/{report.required_rank} "
                      f"lambda6={report.lambda6:.3f} {verdict}")
    return ok


def demo(seed: int = typer.Option(1, help="The random start's seed.")) -> None:
    """Check every shipped formation's rigidity, then fly a simulated swarm and report.

    The swarm: the simulator, four agent processes (NMPC, commanding their vehicles through
    MAVSDK offboard attitude-rate mode against PX4-compatible endpoints) and the ground
    station, all separate processes over Zenoh; 20 s of the paper's fig4-4 formation from a
    random start (the Monte Carlo's distribution: x, y in [-2, 2] m, z in [1, 5] m, yaws
    +-30 deg, lifted 3 m; each vehicle takes off to its start first), with the ground
    station's arena autopilot holding the formation's altitude (bearings do not see it;
    deploy/groundstation/arena-demo.toml).
    """
    console = Console()
    console.rule("Shipped formations: infinitesimal bearing rigidity")
    if not check_shipped_formations(console):
        raise typer.Exit(1)
    console.rule(f"Simulated swarm: fig4-4 from random start {seed}, 4 agent processes, NMPC, "
                 "MAVSDK, 20 s")
    result = subprocess.run([sys.executable, "-m", "launcher", "swarm", "--formation", "fig4-4",
                             "--duration", "20", "--vehicle", "mavsdk", "--random-start",
                             "--seed", str(seed), "--lift", "3", "--arena", str(DEMO_ARENA),
                             "--report", "swarm-report.json"])
    raise typer.Exit(result.returncode)
