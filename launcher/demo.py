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
    """Check every shipped formation's rigidity, then fly the main job."""
    console = Console()
    console.rule("Shipped formations: infinitesimal bearing rigidity")
    if not check_shipped_formations(console):
        raise typer.Exit(1)
    console.rule("In-process flight: fig4-4, NMPC, 10 s")
    result = subprocess.run([sys.executable, "-m", "launcher", "fly", "--formation", "fig4-4",
                             "--controller", "mpc", "--duration", "10"])
    raise typer.Exit(result.returncode)
