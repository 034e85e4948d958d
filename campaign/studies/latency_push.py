"""Latency sensitivity: a formation pushed through the air with every radio message late.

    python -m campaign.studies.latency_push --formation fig4-3 --seeds 0:4 --delay 0.05

Lock-step, the formation scaled to `--scale` metres (formation.trivial.formation_scale),
started 0.1 m from it, pushed at `--speed` m/s along x for `--duration` s with every radio
message `--delay` s late (campaign.flight.FlightSetup.radio_delay_s: own bearings once,
neighbours' data twice). Reports each variant's final error and its peak after the first
second, the numbers docs/math.md quotes ("What the fix costs: latency sensitivity").
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from rich.console import Console
from rich.table import Table

from agent.core import AgentCoreConfig
from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.metrics import error_to_angle_deg
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.trivial import TrivialMotion, formation_scale
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses

VARIANTS: dict[str, dict] = {
    "paper": {"mpc_observed_bearings": False},
    "observed (not to now)": {"bring_observed_bearings_to_now": False},
    "observed (shipped)": {},
    "observed weight 0.5": {"mpc_observed_weight": 0.5},
    "nothing brought to now": {"bring_bearings_to_now": False,
                               "bring_observed_bearings_to_now": False},
}
"""name -> AgentCoreConfig overrides (controller mpc)."""


def scaled(spec: FormationSpec, scale_m: float) -> FormationSpec:
    centroid = spec.positions.mean(axis=0)
    factor = scale_m / float(formation_scale(spec.positions))
    return spec.with_poses(centroid + (spec.positions - centroid) * factor, spec.yaws_rad)


def fly(spec: FormationSpec, seed: int, overrides: dict, args: argparse.Namespace,
        pool: NmpcPool) -> tuple[float, float]:
    """(final error, peak error after 1 s), degrees."""
    positions, yaws = initial_poses(spec, seed, 0.1, 5.0, False, lift_m=20.0)
    setup = FlightSetup(controller="mpc", duration_s=args.duration, seed=seed,
                        radio_delay_s=args.delay, motion=TrivialMotion((args.speed, 0.0, 0.0)),
                        core=replace(AgentCoreConfig(), **overrides))
    result = run_flight(spec, positions, yaws, setup, VehicleParams(), pool)
    late = result.errors[result.times_s >= 1.0]
    return result.final_error_deg, float(error_to_angle_deg(float(np.max(late))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formation", default="fig4-3")
    parser.add_argument("--seeds", default="0:4", help="first:end (noise and start seeds)")
    parser.add_argument("--delay", type=float, default=0.05, help="one-way radio delay, s")
    parser.add_argument("--speed", type=float, default=1.0, help="push along x, m/s")
    parser.add_argument("--scale", type=float, default=1.0, help="formation scale, m")
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args()
    spec = scaled(load_formation(resolve_formation(args.formation)), args.scale)
    first, end = map(int, args.seeds.split(":"))
    pool = NmpcPool(VehicleParams(), lockstep_nmpc_config(50.0))
    table = Table(title=f"{args.formation} at {args.scale} m, pushed {args.speed} m/s, "
                        f"radio {1000 * args.delay:.0f} ms, seeds {args.seeds}")
    for column in ("variant", "final deg (median, max)", "peak after 1 s (median, max)"):
        table.add_column(column)
    for name in args.variants.split(","):
        rows = np.array([fly(spec, s, VARIANTS[name], args, pool) for s in range(first, end)])
        table.add_row(name, f"{np.median(rows[:, 0]):.2f}, {rows[:, 0].max():.2f}",
                      f"{np.median(rows[:, 1]):.2f}, {rows[:, 1].max():.2f}")
    Console().print(table)


if __name__ == "__main__":
    main()
