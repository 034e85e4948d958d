"""Why did a pair touch? One switch-sequence run, step by step, for one pair.

    python -m campaign.studies.contact_probe --kind random --agents 5 --seed 18 \\
        --variant on_shape_plans_guards --pair 0,2 --from 0.0 --to 0.6

For every control step in [from, to]: the pair's true distance and closing speed, and for
each of the two agents the slot it held the other in, whether its shape estimate was fixed
that step, that slot's d_hat over the true distance, and its NMPC plan's separation
margins (predicted distance minus d_min) against the other: at the first node (what the
next 0.1 s promises) and the smallest over the horizon, both as the agent predicted the
other (its model (15) or the other's plan), and the smallest distance between the agent's
predicted path and the other's *true* path over the same horizon (what the plan was worth).
`--ipopt` adds the margins of ipopt's converged solution of the same step. A plan margin
>= 0 with a true-path margin below 0 says the prediction of the other was wrong; a
negative plan margin that ipopt shares says the optimum trades the L1 slack for cost (the
penalty below the constraint's multiplier), one that ipopt does not, that the RTI step
had not converged.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from agent.nmpc import BearingNmpc, IpoptReference
from agent.nmpc_model import merge_variables
from campaign.studies.collision_ablation import VARIANTS, slot_kinds
from campaign.studies.switch_sequences import SEQUENCES, fly
from formation.quaternion import rot_z
from simulator.world import SimulatedSwarm


def last_problem(nmpc: BearingNmpc) -> tuple[np.ndarray, float] | None:
    """The parameters and psi0 of the NMPC's latest solve (BearingNmpc.last_inputs), or None
    before its first."""
    return None if nmpc.last_inputs is None else nmpc.parameters_for(nmpc.last_inputs)


def slot_index(core: Any, other: int) -> int | None:
    """The NMPC slot holding `other` (own, guarded, unseen slots first, then observed)."""
    assignment = core.slot_assignment
    own = [j for kind in ("own", "guarded", "unseen") for j, _ in assignment.get(kind, [])]
    if other in own:
        return own.index(other)
    observed = [j for j, _ in assignment.get("observed", [])]
    if other in observed:
        return core.nmpc.config.slots + observed.index(other)
    return None


def plan_margins(core: Any, other: int,
                 references: dict[int, IpoptReference] | None = None) -> tuple[float, float]:
    """(first-node, smallest) separation margin of the core's plan against `other`'s slot;
    with `references`, of ipopt's converged solution of the same step instead (warm-started
    from the plan)."""
    nmpc = core.nmpc
    index = slot_index(core, other)
    problem = last_problem(nmpc)
    if index is None or nmpc.plan is None or problem is None:
        return math.nan, math.nan
    parameters, _ = problem
    w = merge_variables(nmpc.plan.states, nmpc.plan.inputs)
    if references is not None:
        reference = references.setdefault(id(nmpc), IpoptReference(nmpc))
        w = reference.solve(parameters, w).w
    h = np.asarray(nmpc.ocp.soft_constraints(w, parameters)[0]).ravel()
    width = nmpc.config.slots + nmpc.config.observed_slots
    per_node = h[: nmpc.ocp.separation_count].reshape(-1, width)[:, index]
    return float(per_node[0]), float(np.min(per_node))


def predicted_world_path(core: Any, position: np.ndarray
                         ) -> np.ndarray | None:
    """The core's plan's positions in the world frame (nodes 0..Np)."""
    nmpc = core.nmpc
    problem = last_problem(nmpc)
    if nmpc.plan is None or problem is None:
        return None
    psi0 = problem[1]
    return position + nmpc.plan.states[:, 7:10] @ rot_z(psi0).T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="random", choices=("shipped", "random"))
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--seed", type=int, default=18)
    parser.add_argument("--variant", default="on_shape_plans_guards")
    parser.add_argument("--pair", default="0,2")
    parser.add_argument("--from", dest="start", type=float, default=0.0)
    parser.add_argument("--to", dest="end", type=float, default=1.0)
    parser.add_argument("--ipopt", action="store_true",
                        help="also print ipopt's converged margins of each step in range")
    args = parser.parse_args()
    try:
        a, b = (int(v) for v in args.pair.split(","))
    except ValueError:
        parser.error(f"--pair must be two agent ids, i,j; got {args.pair!r}")
    if args.agents not in SEQUENCES:
        parser.error(f"--agents must be one of {sorted(SEQUENCES)}")
    if a == b or not (0 <= a < args.agents and 0 <= b < args.agents):
        parser.error(f"--pair: two different ids in 0..{args.agents - 1}, got {args.pair!r}")
    if args.variant not in VARIANTS:
        parser.error(f"--variant {args.variant!r}: one of {', '.join(VARIANTS)}")
    steps: list[dict] = []
    references: dict[int, IpoptReference] = {}

    def probe(swarm: SimulatedSwarm, cores: list) -> None:
        p, v = swarm.positions_world, swarm.velocities_world
        ids = [core.agent_id for core in cores]
        ia, ib = ids.index(a), ids.index(b)
        row: dict = {"t": swarm.time_s, "p": p.copy(), "ia": ia, "ib": ib,
                     "d": float(np.linalg.norm(p[ia] - p[ib])),
                     "closing": float(-(p[ia] - p[ib]) @ (v[ia] - v[ib])
                                      / max(np.linalg.norm(p[ia] - p[ib]), 1e-9))}
        for side, (i, j) in (("a", (ia, b)), ("b", (ib, a))):
            core = cores[i]
            kind, d_hat = slot_kinds(core).get(j, ("none", math.nan))
            row[side] = {"kind": kind, "ratio": d_hat / row["d"],
                         "shape": core.shape_estimate is not None,
                         "margins": plan_margins(core, j),
                         "ipopt": (plan_margins(core, j, references)
                                   if args.ipopt and args.start <= swarm.time_s <= args.end
                                   else (math.nan, math.nan)),
                         "path": predicted_world_path(core, p[i]),
                         "horizon": (core.nmpc.structure.horizon_steps,
                                     core.nmpc.structure.interval_s,
                                     core.nmpc.config.min_distance_m)}
        steps.append(row)

    result = fly(args.agents, args.seed, args.variant, args.kind, probe=probe)
    print(f"contacts {result['contacts']}; closest {result['min_pair_distance_m']:.2f} m at "
          f"{result['closest_t_s']:.2f} s {result['closest_pair']}")
    times = np.array([s["t"] for s in steps])
    print(f"pair {a}-{b}: t  d  closing | {a}: slot, shape fixed, d_hat/d, plan margin at "
          f"node 1 and smallest, smallest true-path margin | {b}: the same")
    for k, row in enumerate(steps):
        if not args.start <= row["t"] <= args.end:
            continue
        cells = []
        for side, other in (("a", "ib"), ("b", "ia")):
            s = row[side]
            path = s["path"]
            true_gap = math.nan
            if path is not None:
                horizon, interval, d_min = s["horizon"]
                dt = (times[1] - times[0]) if len(times) > 1 else 1.0
                gaps = []
                for n in range(1, horizon + 1):
                    future = k + int(round(n * interval / dt))
                    if future < len(steps):
                        gaps.append(np.linalg.norm(path[n] - steps[future]["p"][row[other]]))
                true_gap = min(gaps) - d_min if gaps else math.nan
            first, least = s["margins"]
            ipopt = (" ipopt {:+.2f} {:+.2f}".format(*s["ipopt"]) if args.ipopt else "")
            shape = "shape" if s["shape"] else "  -  "
            cells.append(f"{s['kind']:8s} {shape} {s['ratio']:5.2f} {first:+.2f} {least:+.2f} "
                         f"{true_gap:+.2f}{ipopt}")
        print(f"{row['t']:5.2f} {row['d']:.2f} {row['closing']:+.2f} | " + " | ".join(cells))


if __name__ == "__main__":
    main()
