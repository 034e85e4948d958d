"""CLI commands of the math core: `formation rigidity`."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from formation.errors import ConfigError
from formation.rigidity import rigidity_report
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.vehicle import VehicleParams, load_vehicle_params

EXIT_RIGID, EXIT_NOT_RIGID, EXIT_BAD_FILE = 0, 1, 2


def rigidity(
    file: Path = typer.Argument(..., help="Formation TOML, or the name of a shipped one."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Check a formation's infinitesimal bearing rigidity: rank(B) = 4n - 5.

    Exits 0 when rigid, 1 when not rigid, 2 for a bad file.
    """
    console = Console()
    try:
        spec = load_formation(resolve_formation(file))
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_BAD_FILE) from None
    report = rigidity_report(spec.positions, spec.yaws_rad, spec.edges)
    if as_json:
        typer.echo(json.dumps(report.as_dict()))
    else:
        verdict = "rigid" if report.rigid else (
            f"not rigid ({report.flexible_dof} flexible degrees of freedom)")
        console.print(
            f"[bold]{spec.name}[/]: n={report.n} |E|={report.edges} rank={report.rank} "
            f"required={report.required_rank} lambda6={report.lambda6:.4g} -> {verdict}"
        )
    raise typer.Exit(EXIT_RIGID if report.rigid else EXIT_NOT_RIGID)


def load_inputs_or_exit(formation: str | Path, vehicle_params: Path | None = None
                        ) -> tuple[FormationSpec, VehicleParams]:
    """A formation (file or shipped name) and vehicle parameters for a command; a bad file is
    one line on stderr naming the file, the field and the value, and exit code 2."""
    try:
        spec = load_formation(resolve_formation(formation))
        params = load_vehicle_params(vehicle_params) if vehicle_params else VehicleParams()
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_BAD_FILE) from None
    return spec, params
