"""Formation switches in lock-step: from one shipped formation, converged, to another of its size.

A switch starts from formation A's own desired poses (hovering, lifted like the campaigns) and
flies formation B's desired bearings: what a ground station's formation change asks of a
converged swarm (the agents' NMPCs are reset at a switch, as `AgentCore.set_reference` does).
`formation switches` flies every ordered pair of same-size shipped formations.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from itertools import permutations
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

import agent.collision_flags as soft
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.metrics import error_to_angle_deg
from formation.spec import FormationSpec, load_formation, resolve_formation, shipped_formation_names
from formation.vehicle import VehicleParams


@dataclass(frozen=True)
class SwitchResult:
    source: str
    target: str
    controller: str
    seed: int
    final_error_deg: float
    time_to_5deg_s: float | None
    """First time after the switch from which the error stays below 5 deg; None: never."""
    failure: str | None

    @property
    def converged(self) -> bool:
        return self.failure is None and self.time_to_5deg_s is not None


def same_size_pairs(names: list[str]) -> list[tuple[str, str]]:
    """Every ordered pair (A, B), A != B, of formations with the same number of agents."""
    sizes = {name: load_formation(resolve_formation(name)).n for name in names}
    return [(a, b) for a, b in permutations(names, 2) if sizes[a] == sizes[b]]


def fly_switch(source: FormationSpec, target: FormationSpec, controller: str, seed: int,
               duration_s: float, rate_hz: float, pool: NmpcPool | None,
               lift_m: float = CampaignConfig.lift_m) -> SwitchResult:
    if source.n != target.n:
        raise ValueError(f"{source.name} has {source.n} agents, {target.name} {target.n}")
    setup = FlightSetup(controller=controller, duration_s=duration_s, control_rate_hz=rate_hz,
                        seed=seed, physics_dt_s=5e-3)
    start = source.positions + np.array([0.0, 0.0, lift_m])
    result = run_flight(target, start, source.yaws_rad, setup, pool.params if pool else None,
                        pool if controller == "mpc" else None)
    return SwitchResult(source.name, target.name, controller, seed,
                        float(error_to_angle_deg(result.final_error)), result.time_to_5deg,
                        result.failure)


def switches(
    formations: str = typer.Option(",".join(shipped_formation_names()), help=(
        "Formations (names or TOML paths); every ordered same-size pair is flown.")),
    controllers: str = typer.Option("mpc,rigidity"),
    seeds: int = typer.Option(1, help="Noise seeds per switch."),
    duration: float = typer.Option(10.0, help="Seconds flown after the switch."),
    rate: float = typer.Option(50.0, help="Formation controller rate (Hz)."),
    json_file: Path | None = typer.Option(None, "--json", help="Write every result here."),
    tilt_limit_deg: str | None = typer.Option(None, help=soft.TILT_LIMIT_HELP),
) -> None:
    """Fly every formation switch between same-size formations; exit 1 if one does not settle
    below 5 deg within --duration."""
    try:
        tilt_limit = soft.parse_tilt_limit(tilt_limit_deg)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    console = Console(width=max(Console().width, 100))
    names = [x.strip() for x in formations.split(",") if x.strip()]
    specs = {name: load_formation(resolve_formation(name)) for name in names}
    params = VehicleParams()
    pool = NmpcPool(params, replace(lockstep_nmpc_config(rate), tilt_limit_deg=tilt_limit))
    results = []
    pairs = same_size_pairs(names)
    with console.status("flying switches") as status:
        for k, (a, b) in enumerate(pairs):
            for controller in [c.strip() for c in controllers.split(",") if c.strip()]:
                for seed in range(seeds):
                    status.update(f"switch {k + 1}/{len(pairs)}: {a} -> {b}, {controller}")
                    results.append(fly_switch(specs[a], specs[b], controller, seed, duration,
                                              rate, pool))
    table = Table(title=f"Formation switches, lock-step, {duration:.0f} s after the switch")
    for column in ("from", "to", "controller", "seed", "final deg", "t -> 5 deg", "settled"):
        table.add_column(column, justify="right")
    for r in results:
        t5 = "never" if r.time_to_5deg_s is None else f"{r.time_to_5deg_s:.1f}"
        table.add_row(r.source, r.target, r.controller, str(r.seed), f"{r.final_error_deg:.2f}",
                      t5, "yes" if r.converged else f"[red]no[/] {r.failure or ''}")
    console.print(table)
    if json_file:
        json_file.write_text(json.dumps([asdict(r) for r in results], indent=1))
        console.print(f"wrote {json_file}")
    if not all(r.converged for r in results):
        raise typer.Exit(1)
