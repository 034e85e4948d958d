"""Where the paper's NMPC gets stuck, and why: docs/math.md ("Why the paper's NMPC gets stuck").

    python -m campaign.studies.stuck_states --seeds 0,2,4 [--centralised]

For each seed (fig4-4, `formation fly --random-start` draw lifted 20 m, 10 s, no noise, the
paper's cost: own bearings only), at the end of the flight:
- every edge's error, and each agent's own cost sum_{j in out(i)} ||beta_d - beta||^2;
- the gradient of the agent's own cost and of the whole formation's cost with respect to its
  position and yaw (central differences on the true poses);
- each agent's last problem solved to convergence by ipopt, warm-started from the RTI plan:
  its cost and predicted displacement against the RTI plan's (is it the solver?);
- the agents' mean speeds over the last 2 s (a moving equilibrium?);
- with --centralised: one ipopt NMPC over the whole formation (campaign/centralised.py) from
  the same start (is it the formulation?).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from agent.core import AgentCoreConfig
from agent.nmpc import BearingNmpc, IpoptReference
from agent.nmpc_model import merge_variables, split_variables
from campaign.centralised import CentralisedNmpc
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import CampaignConfig, RunTask, campaign_draw
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.bearings import edge_bearings
from formation.metrics import error_to_angle_deg
from formation.spec import FormationSpec
from formation.vehicle import VehicleParams


def edge_costs(positions: np.ndarray, yaws: np.ndarray, spec: FormationSpec) -> np.ndarray:
    bearings = edge_bearings(positions, yaws, spec.edges)
    return np.sum((spec.desired_bearings() - bearings) ** 2, axis=1)


def cost_gradients(positions: np.ndarray, yaws: np.ndarray, spec: FormationSpec,
                   step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """(own, total): (n, 4) gradients w.r.t. [p_i, psi_i] of i's own cost and of the total."""
    own, total = np.zeros((spec.n, 4)), np.zeros((spec.n, 4))
    for i in range(spec.n):
        for axis in range(4):
            plus_p, minus_p = positions.copy(), positions.copy()
            plus_y, minus_y = yaws.copy(), yaws.copy()
            if axis < 3:
                plus_p[i, axis] += step
                minus_p[i, axis] -= step
            else:
                plus_y[i] += step
                minus_y[i] -= step
            change = (edge_costs(plus_p, plus_y, spec) - edge_costs(minus_p, minus_y, spec)) \
                / (2 * step)
            own[i, axis] = change[spec.edges[:, 0] == i].sum()
            total[i, axis] = change.sum()
    return own, total


class Recorder:
    """Keeps each NMPC's last parameters (wraps BearingNmpc.solve for this study only)."""

    def __init__(self) -> None:
        self.last: dict[int, np.ndarray] = {}
        self._solve = BearingNmpc.solve

    def __enter__(self) -> Recorder:
        recorder, solve = self, self._solve

        def recording_solve(nmpc: BearingNmpc, inputs):  # type: ignore[no-untyped-def]
            result = solve(nmpc, inputs)
            recorder.last[id(nmpc)] = nmpc.parameters_for(inputs)[0]
            return result

        BearingNmpc.solve = recording_solve  # type: ignore[method-assign]
        return self

    def __exit__(self, *_: object) -> None:
        BearingNmpc.solve = self._solve  # type: ignore[method-assign]


def fly_paper(seed: int, duration_s: float, params: VehicleParams, pool: NmpcPool):
    spec, positions, yaws = campaign_draw(RunTask(seed, 4, "mpc", "fig4-4"),
                                          CampaignConfig.lift_m)
    setup = FlightSetup(controller="mpc", duration_s=duration_s, seed=seed, physics_dt_s=5e-3,
                        noise=False, core=replace(AgentCoreConfig(), mpc_observed_bearings=False))
    return spec, positions, yaws, run_flight(spec, positions, yaws, setup, params, pool)


def study(seed: int, centralised: bool) -> list[str]:
    params = VehicleParams()
    pool = NmpcPool(params, lockstep_nmpc_config(50.0))
    with Recorder() as recorder:
        spec, start, yaws0, result = fly_paper(seed, 10.0, params, pool)
    lines = [f"seed {seed}: paper NMPC final {result.final_error_deg:.1f} deg (no noise)"]
    costs = edge_costs(result.final_positions, result.final_yaws_rad, spec)
    angles = np.degrees(2 * np.arcsin(np.sqrt(costs) / 2))
    lines.append("  edge errors (deg): " + ", ".join(
        f"{i}->{j} {a:.1f}" for (i, j), a in zip(spec.edges, angles)))
    own, total = cost_gradients(result.final_positions, result.final_yaws_rad, spec)
    *_, earlier = fly_paper(seed, 8.0, params, pool)
    speeds = np.linalg.norm(result.final_positions - earlier.final_positions, axis=1) / 2.0
    for i in range(spec.n):
        mine = spec.edges[:, 0] == i
        nmpc = pool._solvers[i]
        parameters = recorder.last[id(nmpc)]
        plan = nmpc.plan
        w_rti = merge_variables(plan.states, plan.inputs)
        reference = IpoptReference(nmpc).solve(parameters, w_rti)
        states, _ = split_variables(reference.w, nmpc.structure.horizon_steps)
        lines.append(
            f"  agent {i}: out-degree {int(mine.sum())}, own cost {costs[mine].sum():.4f}, "
            f"|grad own| {np.linalg.norm(own[i, :3]):.4f} m^-1, |grad total| "
            f"{np.linalg.norm(total[i, :3]):.4f} m^-1; speed 8-10 s {speeds[i]:.2f} m/s; "
            f"last problem: RTI cost {nmpc.trajectory_cost(w_rti, parameters):.4f}, ipopt "
            f"{reference.cost:.4f}; predicted displacement RTI "
            f"{np.linalg.norm(plan.states[-1, 7:10]):.3f} m, ipopt "
            f"{np.linalg.norm(states[-1, 7:10]):.3f} m")
    if centralised:
        flown = CentralisedNmpc(spec).fly(start, yaws0, 10.0, 0.1)
        degrees = np.asarray(error_to_angle_deg(flown.errors))
        below = np.nonzero(degrees >= 5.0)[0]
        settle = flown.times_s[below[-1] + 1] if len(below) and below[-1] + 1 < len(degrees) \
            else (0.0 if not len(below) else None)
        lines.append(f"  centralised NMPC (ipopt, whole formation): final {degrees[-1]:.2f} deg, "
                     f"below 5 deg from {settle} s")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,2,4")
    parser.add_argument("--centralised", action="store_true")
    args = parser.parse_args()
    for seed in map(int, args.seeds.split(",")):
        print("\n".join(study(seed, args.centralised)), flush=True)


if __name__ == "__main__":
    main()
