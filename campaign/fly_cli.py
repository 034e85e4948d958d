"""`formation fly`: one decentralised flight in the in-process simulator, lock-step."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

import agent.collision_flags as soft
from agent.modes import FovSearch
from agent.nmpc import NmpcConfig
from campaign.figures import pyplot
from campaign.flight import FlightResult, FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.cli import load_inputs_or_exit
from formation.metrics import error_to_angle_deg
from simulator.starts import initial_poses


def flight_summary(result: FlightResult) -> dict:
    solve = result.solve_ms[result.solve_ms > 0] if len(result.solve_ms) else np.zeros(1)
    solve = solve if len(solve) else np.zeros(1)
    return {
        "final_error": result.final_error,
        "final_error_deg": result.final_error_deg,
        "time_to_5deg": result.time_to_5deg,
        "solve_ms_p50": float(np.percentile(solve, 50)),
        "solve_ms_p95": float(np.percentile(solve, 95)),
        "failure": result.failure,
        "fallbacks": result.fallbacks,
        "collisions": [list(c) for c in result.collisions],
        "out_of_view_share": result.out_of_view_share,
        "min_pair_distance_m": (result.min_pair_distance_m
                                if np.isfinite(result.min_pair_distance_m) else None),
        "peak_tilt_deg": result.peak_tilt_deg,
        "peak_speed_m_s": result.peak_speed_m_s,
        "error_series": [[round(float(t), 3), float(e)]
                         for t, e in zip(result.times_s, result.errors)],
    }


def print_flight(console: Console, name: str, controller: str, summary: dict) -> None:
    table = Table(title=f"{name} with {controller}: normalised bearing error (true state)")
    table.add_column("t (s)", justify="right")
    table.add_column("error", justify="right")
    table.add_column("deg", justify="right")
    series = summary["error_series"]
    for t, e in series[:: max(len(series) // 12, 1)] + [series[-1]]:
        table.add_row(f"{t:.1f}", f"{e:.4f}", f"{float(error_to_angle_deg(e)):.2f}")
    console.print(table)
    t5 = summary["time_to_5deg"]
    console.print(
        f"final error {summary['final_error']:.4f} ({summary['final_error_deg']:.2f} deg), "
        f"time to 5 deg {'never' if t5 is None else f'{t5:.1f} s'}, solve ms p50 "
        f"{summary['solve_ms_p50']:.2f} p95 {summary['solve_ms_p95']:.2f}"
        + (f", FAILED: {summary['failure']}" if summary["failure"] else ""))
    gap = summary["min_pair_distance_m"]
    console.print(f"vehicle collisions {len(summary['collisions'])}"
                  + "".join(f" (t={t:.2f} s: {a}-{b})" for t, a, b in summary["collisions"])
                  + ("" if gap is None else f", minimum pair distance {gap:.2f} m")
                  + f"; peak tilt {summary['peak_tilt_deg']:.0f} deg, peak speed "
                  f"{summary['peak_speed_m_s']:.1f} m/s")


def plot_error(result: FlightResult, title: str, out: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(result.times_s, result.errors)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normalised bearing error")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


_SOFT = soft.typer_options("With a camera, use --bearing-frame body.")
_PREDICTION = soft.lockstep_prediction_options()


def flight_config(setup: FlightSetup, nmpc_config: NmpcConfig) -> dict:
    """What the flight's controllers ran with (the summary's "config"), read back from the
    objects flown, so that the JSON shows what reached them."""
    return {"controller": setup.controller, "rate_hz": setup.control_rate_hz,
            "bearing_frame": setup.bearing_frame, "fov_deg": setup.fov_deg,
            "collision_avoidance": nmpc_config.collision_avoidance,
            "min_distance_m": nmpc_config.min_distance_m,
            "collision_penalty": nmpc_config.collision_penalty,
            "fov_constraint": nmpc_config.fov_constraint,
            "tilt_limit_deg": nmpc_config.tilt_limit_deg,
            "d_hat": str(setup.core.d_hat_mode), "ranging": setup.ranging,
            "neighbour_plans": setup.core.neighbour_plans, "share_plans": setup.share_plans,
            "fov_search": str(setup.core.fov_search),
            "camera_detections": setup.camera_detections}


def fly(
    formation: str = typer.Option("fig4-4", help="Formation TOML or a shipped name."),
    controller: str = typer.Option("mpc", help="mpc or rigidity."),
    duration: float = typer.Option(10.0, help="Simulated seconds."),
    seed: int = typer.Option(0),
    perturb: float = typer.Option(0.5, help="Std of the start position perturbation (m)."),
    perturb_yaw_deg: float = typer.Option(20.0, help="Std of the start yaw perturbation."),
    random_start_: bool = typer.Option(False, "--random-start",
                                       help="The Monte Carlo's random start instead."),
    lift: float | None = typer.Option(None, help=(
        "Metres added to every start altitude (default: 20 with --random-start, as in the "
        "campaigns: bearings do not see altitude, so a formation may sink; this keeps the "
        "ground out of reach; 0 otherwise).")),
    rate: float = typer.Option(50.0, help="Formation controller rate (Hz): the vehicle command"
                               " (rigidity: its velocity converted) is made at it."),
    noise: bool = typer.Option(True, help="Sensor and bearing noise."),
    bearing_frame: str = typer.Option("yaw", help="yaw (mocap, (7)) or body (camera)."),
    vehicle: Path | None = typer.Option(None, help="Vehicle parameter TOML."),
    plot: Path | None = typer.Option(None, help="Write the error curve PNG."),
    json_file: Path | None = typer.Option(None, "--json", help="Write the summary JSON."),
    collision_avoidance: str = _SOFT["collision_avoidance"],
    min_distance: float = _SOFT["min_distance"],
    fov_deg: float | None = _SOFT["fov_deg"],
    fov_constraint: str = _SOFT["fov_constraint"],
    tilt_limit_deg: str | None = _SOFT["tilt_limit_deg"],
    collision_penalty: float = _SOFT["collision_penalty"],
    d_hat: str = _PREDICTION["d_hat"],
    neighbour_plans: str = _PREDICTION["neighbour_plans"],
    fov_search: str = soft.fov_search_option(),
    camera_detections: str = soft.camera_detections_option(),
) -> None:
    """Fly a formation in the in-process simulator (lock-step, no Zenoh)."""
    console = Console()
    spec, params = load_inputs_or_exit(formation, vehicle)
    if controller not in ("mpc", "rigidity"):
        raise typer.BadParameter("controller must be mpc or rigidity")
    try:
        flags = soft.SoftConstraintFlags.parse(collision_avoidance, min_distance,
                                               fov_constraint, fov_deg,
                                               soft.parse_tilt_limit(tilt_limit_deg),
                                               collision_penalty)
        d_hat_source = soft.parse_d_hat_source(d_hat, "--d-hat", soft.D_HAT_SOURCES_LOCKSTEP)
        plans = soft.parse_on_off(neighbour_plans, "--neighbour-plans")
        search = FovSearch(soft.parse_fov_search(fov_search))
        detections = soft.parse_on_off(camera_detections, "--camera-detections")
        if detections and flags.fov_deg is None:
            raise ValueError("--camera-detections on needs --fov-deg (a camera)")
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    nmpc_config = replace(lockstep_nmpc_config(rate), **flags.nmpc_changes())
    lift_m = (CampaignConfig.lift_m if random_start_ else 0.0) if lift is None else lift
    start = initial_poses(spec, seed, perturb, perturb_yaw_deg, random_start_, lift_m)
    setup = FlightSetup(controller=controller, duration_s=duration, control_rate_hz=rate,
                        seed=seed, noise=noise, bearing_frame=bearing_frame,
                        fov_deg=flags.fov_deg, camera_detections=detections
                        ).with_prediction(d_hat_source, plans)
    setup = replace(setup, core=replace(setup.core, fov_search=search))
    factory = None
    if controller == "mpc":
        with console.status("building the NMPC solver (cached after the first build)"):
            factory = NmpcPool(params, nmpc_config)
            factory(0)
    with console.status(f"flying {spec.name} for {duration:.0f} s"):
        result = run_flight(spec, *start, setup, params, factory)
    summary = {"config": flight_config(setup, nmpc_config), **flight_summary(result)}
    print_flight(console, spec.name, controller, summary)
    if plot:
        plot_error(result, f"{spec.name}, {controller}", plot)
        console.print(f"wrote {plot}")
    if json_file:
        json_file.write_text(json.dumps(summary, indent=1))
        console.print(f"wrote {json_file}")
    if result.failure:
        raise typer.Exit(1)
