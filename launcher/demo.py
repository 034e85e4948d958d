"""`formation demo`: the most complete main job the project has (what `make demo` runs)."""

from __future__ import annotations

import subprocess
import sys

import typer
from rich.console import Console

from formation.rigidity import rigidity_report
from formation.spec import formations_dir, load_formation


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


def demo() -> None:
    """Check every shipped formation's rigidity, then fly a simulated swarm and report.

    The swarm: the simulator, four agent processes (NMPC, commanding their vehicles through
    MAVSDK offboard attitude-rate mode against PX4-compatible endpoints) and the ground
    station, all separate processes over Zenoh; 20 s of flight from a perturbed start.
    """
    console = Console()
    console.rule("Shipped formations: infinitesimal bearing rigidity")
    if not check_shipped_formations(console):
        raise typer.Exit(1)
    console.rule("Simulated swarm: fig4-4, 4 agent processes, NMPC, MAVSDK, 20 s")
    result = subprocess.run([sys.executable, "-m", "launcher", "swarm", "--agents", "4",
                             "--duration", "20", "--vehicle", "mavsdk",
                             "--report", "swarm-report.json"])
    raise typer.Exit(result.returncode)
