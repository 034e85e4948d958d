"""One factor at a time: NMPC variants against the rigidity baseline from random starts.

    python -m campaign.studies.ablation --formation fig4-4 --seeds 0:20 --out ablation.json

Each run: `formation fly --random-start --seed S` (lifted 20 m as in the campaigns), 10 s,
50 Hz, 5 ms physics, noise on. Variants change one thing against `paper` (the paper's cost:
own bearings only) or `observed` (the shipped NMPC: own and observed bearings). Every variant
is flown without the tilt bound unless it names one, as these studies were (the bound is the
NMPC's default since session 7: `observed_tilt35` is the shipped NMPC).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from multiprocessing import Pool

import numpy as np

from agent.core import AgentCoreConfig
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig, RunTask, campaign_draw
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.vehicle import VehicleParams

PAPER = {"mpc_observed_bearings": False}
VARIANTS: dict[str, tuple[str, dict, dict]] = {
    "rigidity": ("rigidity", {}, {}),
    "paper": ("mpc", PAPER, {}),
    "observed": ("mpc", {}, {}),
    "paper_sqp10": ("mpc", PAPER, {"sqp_iterations": 10}),
    "paper_wb100": ("mpc", PAPER, {"bearing_weight": 100.0}),
    "paper_dhat_des": ("mpc", {**PAPER, "d_hat_mode": "desired"}, {}),
    "observed_dhat_des": ("mpc", {"d_hat_mode": "desired"}, {}),
    "paper_noreg": ("mpc", PAPER, {"input_weights": (1e-4,) * 4}),
    "observed_noreg": ("mpc", {}, {"input_weights": (1e-4,) * 4}),
    "observed_motion3": ("mpc", {}, {"motion_weight": 3.0}),
    "observed_wb5": ("mpc", {}, {"bearing_weight": 5.0}),
    "observed_rates02": ("mpc", {}, {"input_weights": (0.02, 0.2, 0.2, 0.2)}),
    "observed_w05": ("mpc", {"mpc_observed_weight": 0.5}, {}),
    "observed_dhat_des_w05": ("mpc", {"d_hat_mode": "desired", "mpc_observed_weight": 0.5}, {}),
    "observed_yaw1": ("mpc", {}, {"motion_q": (0.3, 0.3, 0.3, 1.0)}),
    "observed_yaw3": ("mpc", {}, {"motion_q": (0.3, 0.3, 0.3, 3.0)}),
    "observed_rates05": ("mpc", {}, {"input_weights": (0.02, 0.5, 0.5, 0.5)}),
    "observed_rates1": ("mpc", {}, {"input_weights": (0.05, 1.0, 1.0, 1.0)}),
    "observed_no_yaw_tree": ("mpc", {}, {"yaw_agreement_weight": 0.0}),
    "observed_yaw_tree03": ("mpc", {}, {"yaw_agreement_weight": 0.3}),
    "observed_yaw_tree3": ("mpc", {}, {"yaw_agreement_weight": 3.0}),
    "observed_yaw_tree10": ("mpc", {}, {"yaw_agreement_weight": 10.0}),
    "observed_yaw_tree30": ("mpc", {}, {"yaw_agreement_weight": 30.0}),
    "observed_yaw_tree100": ("mpc", {}, {"yaw_agreement_weight": 100.0}),
    "observed_tilt30": ("mpc", {}, {"tilt_limit_deg": 30.0}),
    "observed_tilt35": ("mpc", {}, {"tilt_limit_deg": 35.0}),
    "observed_tilt45": ("mpc", {}, {"tilt_limit_deg": 45.0}),
    "observed_tilt45_p10": ("mpc", {}, {"tilt_limit_deg": 45.0, "tilt_penalty": 10.0}),
    "observed_tilt45_p1000": ("mpc", {}, {"tilt_limit_deg": 45.0, "tilt_penalty": 1000.0}),
    "observed_tilt60": ("mpc", {}, {"tilt_limit_deg": 60.0}),
}
"""name -> (controller, AgentCoreConfig overrides, NmpcConfig overrides)."""
_POOLS: dict[str, NmpcPool] = {}


def fly(task: tuple[str, int, str, float]) -> dict:
    formation, seed, variant, duration = task
    controller, core_overrides, nmpc_overrides = VARIANTS[variant]
    params = VehicleParams()
    desired, positions, yaws = campaign_draw(RunTask(seed, 0, controller, formation),
                                             CampaignConfig.lift_m)
    setup = FlightSetup(controller=controller, duration_s=duration, seed=seed,
                        physics_dt_s=5e-3, core=replace(AgentCoreConfig(), **core_overrides))
    pool = None
    if controller == "mpc":
        if variant not in _POOLS:
            config = replace(lockstep_nmpc_config(50.0), **{"tilt_limit_deg": None,
                                                             **nmpc_overrides})
            _POOLS[variant] = NmpcPool(params, config)
        pool = _POOLS[variant]
    result = run_flight(desired, positions, yaws, setup, params, pool)
    return {"formation": formation, "seed": seed, "variant": variant,
            "final_deg": result.final_error_deg, "t5": result.time_to_5deg,
            "failure": result.failure, "peak_tilt_deg": result.peak_tilt_deg,
            "peak_speed_m_s": result.peak_speed_m_s,
            "min_pair_distance_m": result.min_pair_distance_m}


def summary_lines(rows: list[dict]) -> list[str]:
    lines = []
    for formation in dict.fromkeys(r["formation"] for r in rows):
        for variant in dict.fromkeys(r["variant"] for r in rows):
            group = [r for r in rows if r["formation"] == formation and r["variant"] == variant]
            if not group:
                continue
            finals = np.array([r["final_deg"] for r in group])
            times = [np.inf if r["t5"] is None else r["t5"] for r in group]
            settled = sum(r["t5"] is not None for r in group)
            tilts = [r.get("peak_tilt_deg", np.nan) for r in group]
            lines.append(f"{formation:10s} {variant:18s} settled below 5 deg {settled}/{len(group)}"
                         f"  median final {np.median(finals):5.1f} deg  median t5 "
                         f"{np.median(times):4.1f} s  peak tilt median/max "
                         f"{np.median(tilts):4.0f}/{np.max(tilts):4.0f} deg  failures "
                         f"{[r['failure'] for r in group if r['failure']]}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formation", default="fig4-4", help="comma-separated")
    parser.add_argument("--seeds", default="0:20",
                        help="first:end, or a comma-separated list of seeds")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="ablation.json")
    args = parser.parse_args()
    if ":" in args.seeds:
        first, end = map(int, args.seeds.split(":"))
        seeds = list(range(first, end))
    else:
        seeds = [int(s) for s in args.seeds.split(",")]
    tasks = [(f, s, v, args.duration) for f in args.formation.split(",")
             for v in args.variants.split(",") for s in seeds]
    with Pool(args.workers) as pool:
        rows = pool.map(fly, tasks, chunksize=1)
    with open(args.out, "w") as handle:
        json.dump(rows, handle, indent=1)
    print("\n".join(summary_lines(rows)))


if __name__ == "__main__":
    main()
