"""Initial conditions and desired formations for in-process flights and the Monte Carlo.

Random starts take their boxes from the first author's public model (MultiQuadInit.m,
equations.md), lifted 1 m so that no vehicle starts on the ground:
- initial positions uniform in x, y in [-2, 2] m and z in [1, 5] m;
- desired positions uniform in x, y in [-1.5, 1.5] m and z in [1, 4] m;
- initial and desired yaws uniform in +-30 deg (theirs: desired only, initial yaws 0);
- every pair of agents at least 0.5 m apart in both sets (rejection sampling; theirs: none).

The authors' draws (`authors_start`, `authors_desired`; the Monte Carlo's `--draws authors`)
follow their MultiQuadInit.m instead: the same boxes (lifted 1 m alike), every initial yaw 0
(q0 = identity), no minimum separation, and a 1 s pre-phase whose target is the start
positions with random yaws (+-30 deg) before the target switches to the random formation
(T = [0, 1, Tsim - 5] with 'step' interpolation, Tools/trajectory_interpolation.m).
"""

from __future__ import annotations

import numpy as np

from formation.spec import FormationSpec
from formation.trivial import closest_pair
from formation.vehicle import VehicleParams

MIN_SEPARATION_M = 0.5
INITIAL_BOX = (np.array([-2.0, -2.0, 1.0]), np.array([2.0, 2.0, 5.0]))
DESIRED_BOX = (np.array([-1.5, -1.5, 1.0]), np.array([1.5, 1.5, 4.0]))
YAW_RANGE_RAD = np.radians(30.0)
START_CLEARANCE_M = VehicleParams().contact_distance_m
"""A perturbed start keeps its pairs out of contact (two arm lengths; before session 11: 0.3
m, so that 1.7 % of the random switch study's starts began in contact)."""
DRAWS = ("project", "authors")


def separated_uniform(n: int, box: tuple[np.ndarray, np.ndarray], rng: np.random.Generator,
                      min_separation_m: float = MIN_SEPARATION_M) -> np.ndarray:
    """n points uniform in the box, redrawn until every pair is min_separation_m apart."""
    low, high = box
    for _ in range(10_000):
        points = rng.uniform(low, high, (n, 3))
        if closest_pair(points)[0] >= min_separation_m:
            return points
    raise RuntimeError("could not place agents with the minimum separation")


def random_start(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random initial positions and yaws (the Monte Carlo's distribution)."""
    return separated_uniform(n, INITIAL_BOX, rng), rng.uniform(-YAW_RANGE_RAD, YAW_RANGE_RAD, n)


def random_desired(spec: FormationSpec, rng: np.random.Generator) -> FormationSpec:
    """The same graph with desired poses drawn from the desired distribution."""
    positions = separated_uniform(spec.n, DESIRED_BOX, rng)
    return spec.with_poses(positions, rng.uniform(-YAW_RANGE_RAD, YAW_RANGE_RAD, spec.n))


def authors_start(n: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The authors' start: positions (no separation), yaws all 0, and the pre-phase's yaws."""
    positions = separated_uniform(n, INITIAL_BOX, rng, min_separation_m=0.0)
    return positions, np.zeros(n), rng.uniform(-YAW_RANGE_RAD, YAW_RANGE_RAD, n)


def authors_desired(spec: FormationSpec, rng: np.random.Generator) -> FormationSpec:
    """The authors' desired poses: the desired box, no separation, yaws +-30 deg."""
    positions = separated_uniform(spec.n, DESIRED_BOX, rng, min_separation_m=0.0)
    return spec.with_poses(positions, rng.uniform(-YAW_RANGE_RAD, YAW_RANGE_RAD, spec.n))


def perturbed_start(spec: FormationSpec, rng: np.random.Generator, perturb_m: float,
                    perturb_yaw_deg: float, min_gap_m: float = START_CLEARANCE_M
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The desired formation perturbed by a seeded normal draw, redrawn until no pair starts
    closer than min_gap_m (default: the vehicles' contact distance, two arm lengths)."""
    for _ in range(1000):
        positions = spec.positions + rng.normal(0.0, perturb_m, spec.positions.shape)
        if closest_pair(positions)[0] >= min_gap_m:
            break
    else:
        raise RuntimeError(f"could not perturb {spec.name!r} by {perturb_m} m keeping pairs "
                           f"{min_gap_m} m apart")
    yaws = spec.yaws_rad + rng.normal(0.0, np.radians(perturb_yaw_deg), spec.n)
    return positions, yaws


def initial_poses(spec: FormationSpec, seed: int, perturb_m: float = 0.5,
                  perturb_yaw_deg: float = 20.0, random: bool = False, lift_m: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The start `formation fly`, `formation sim` and the shipped campaign use for the same
    seed and options; `lift_m` is added to every altitude (bearings do not see it)."""
    rng = np.random.default_rng(seed)
    positions, yaws = (random_start(spec.n, rng) if random
                       else perturbed_start(spec, rng, perturb_m, perturb_yaw_deg))
    return positions + np.array([0.0, 0.0, lift_m]), yaws
