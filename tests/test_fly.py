"""In-process decentralised flights (`formation fly`): both controllers, 3-5 agents."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool
from formation.metrics import THRESHOLD_DEG
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses

POOL = NmpcPool(VehicleParams())


@pytest.mark.parametrize("controller", ["mpc", "rigidity"])
@pytest.mark.parametrize("name", ["fig4-3", "fig4-4", "fig4-5"])
def test_formation_converges_from_a_moderate_perturbation(name, controller):
    spec = load_formation(resolve_formation(name))
    setup = FlightSetup(controller=controller, duration_s=10.0, control_rate_hz=30.0, seed=4)
    start = initial_poses(spec, seed=4, perturb_m=0.4, perturb_yaw_deg=15.0)
    result = run_flight(spec, *start, setup, nmpc_factory=POOL)
    assert result.failure is None
    assert result.errors[0] > 0.1, "the start was not perturbed"
    assert result.final_error_deg < THRESHOLD_DEG, \
        f"{name} {controller}: {result.final_error_deg:.1f} deg"


def test_fly_cli_writes_json_and_plot(tmp_path):
    out, png = tmp_path / "fly.json", tmp_path / "fly.png"
    result = subprocess.run(
        [sys.executable, "-m", "launcher", "fly", "--formation", "triangle", "--controller",
         "rigidity", "--duration", "4", "--json", str(out), "--plot", str(png)],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads(out.read_text())
    assert {"final_error", "final_error_deg", "time_to_5deg", "solve_ms_p50", "solve_ms_p95",
            "error_series"} <= set(summary)
    times = [t for t, _ in summary["error_series"]]
    assert times[0] == 0.0 and abs(times[1] - 0.1) < 1e-6  # 10 Hz
    assert png.stat().st_size > 1000
