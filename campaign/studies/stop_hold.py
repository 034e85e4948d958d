"""Where vehicles come down when their agents stop (the zenoh path), lock-step.

    python -m campaign.studies.stop_hold --seeds 0:3 --holds 0.5,0.3,0.2 [--lift -0.9]

A `formation swarm --vehicle zenoh` agent that stops sends nothing more; the simulator
flies each vehicle's last thrust and body rates until its command timeout
(SimOptions.command_timeout_s), then its failsafe hold (level, descend 0.4 m/s, land). This
study flies fig4-4 from the swarm's default start (`formation fly`'s: 0.5 m, 20 deg
perturbation; `--lift` moves it, to stand for a formation that has sunk), MPC at 50 Hz, 1 ms
physics, noise on, 10 s; every 0.5 s from 1 s on it copies the swarm just after the agents'
commands were applied and, in the copy, holds them for each `--holds` value, then puts every
vehicle in the failsafe and flies 6 s. It counts the vehicles that crashed (touched the
ground faster than crash_speed_m_s, 1.5 m/s) and lists each with its altitude at the stop.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np

from campaign.flight import FlightSetup, run_flight
from campaign.solvers import NmpcPool, lockstep_nmpc_config
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from simulator.starts import initial_poses
from simulator.world import SimulatedSwarm

RATE_HZ = 50.0
STOP_EVERY_STEPS = 25
"""A stop every 0.5 s at 50 Hz."""
AFTER_S = 6.0


class Stopper:
    """run_flight's on_step: at every stop, the held-command replays of a copy."""

    def __init__(self, seed: int, holds: tuple[float, ...]) -> None:
        self.seed, self.holds, self.steps, self.stops = seed, holds, 0, 0
        self.crashes: dict[float, list[tuple[int, float, int, float]]] = {h: [] for h in holds}

    def __call__(self, swarm: SimulatedSwarm, _cores: object) -> None:
        self.steps += 1
        if self.steps % STOP_EVERY_STEPS or self.steps < 2 * STOP_EVERY_STEPS:
            return
        self.stops += swarm.n
        z_stop = swarm.positions_world[:, 2]
        for hold in self.holds:
            replay = copy.deepcopy(swarm)
            replay.advance(hold)
            for index in range(replay.n):
                replay.command_failsafe_hold(index)
            replay.advance(AFTER_S)
            self.crashes[hold] += [(self.seed, self.steps / RATE_HZ, int(index),
                                    float(z_stop[index]))
                                   for index in np.flatnonzero(replay.crashed())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0:3", help="first:last+1")
    parser.add_argument("--holds", default="0.5,0.3,0.2", help="Command hold times (s).")
    parser.add_argument("--lift", type=float, default=0.0, help="Metres added to the start.")
    parser.add_argument("--formation", default="fig4-4")
    args = parser.parse_args()
    first, last = (int(x) for x in args.seeds.split(":"))
    holds = tuple(float(h) for h in args.holds.split(","))
    spec = load_formation(resolve_formation(args.formation))
    pool = NmpcPool(VehicleParams(), lockstep_nmpc_config(RATE_HZ))
    crashes: dict[float, list[tuple[int, float, int, float]]] = {h: [] for h in holds}
    stops = 0
    for seed in range(first, last):
        stopper = Stopper(seed, holds)
        setup = FlightSetup(duration_s=10.0, control_rate_hz=RATE_HZ, seed=seed)
        result = run_flight(spec, *initial_poses(spec, seed, lift_m=args.lift), setup,
                            nmpc_factory=pool, on_step=stopper)
        stops += stopper.stops
        for hold in holds:
            crashes[hold] += stopper.crashes[hold]
        print(f"seed {seed}: flight failure {result.failure}, final "
              f"{result.final_error_deg:.1f} deg, lowest z {result.lowest_z_m:.2f} m",
              flush=True)
    for hold in holds:
        listed = ", ".join(f"seed {s} t={t:.1f} s vehicle {i} at z={z:.2f} m"
                           for s, t, i, z in crashes[hold]) or "none"
        print(f"last command held {hold} s, then the failsafe: {len(crashes[hold])} of "
              f"{stops} vehicle-stops crashed ({listed})")


if __name__ == "__main__":
    main()
