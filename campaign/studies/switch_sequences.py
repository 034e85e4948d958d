"""Formation switches with and without collision avoidance: three formations per run.

    python -m campaign.studies.switch_sequences --seeds 0:30 --variants off,on_shape_plans \\
        --out runs/s6-sequences.json

`--kind random`: three random desired formations on the Fig. 4 graph of each agent count
(the paper's Fig. 5 draws, simulator/starts.py: poses uniform in a box, pairs 0.5 m apart at
least), otherwise (`shipped`) per agent count, a sequence of three shipped formations (3:
fig4-3, triangle, vertical3; 4: fig4-4, square, tetra4; 5: fig4-5, pyramid, fig4-5 again),
in an order the seed picks. Each run starts hovering at the first formation's desired poses,
each agent moved by a normal draw of 0.3 m per axis, redrawn until no pair is in contact
(the seed's perturbed start, simulator/starts.py, lifted 20 m), flies the second
formation's bearings for SEGMENT_S and then the third's for SEGMENT_S
(lock-step, 30 Hz, 5 ms physics, noise on: the campaigns' settings). Recorded: contacts
(time, pair), the closest approach (with its time and pair, the start's closest pair, and
each flown formation's closest desired pair at the flown scale: the formation's true mean
pair distance when it is left), the error 2 s and 5 s (the first switch: 4.9 s) after
each switch, failures, and the share of the edges' bearings a camera did not see (0 without
one: the `fov120_*` variants give a 120 deg camera). For every contact and for the closest
approach, campaign.studies.collision_ablation's trace on the formation flown then: whether
the pair is an edge, distance and closing speed 0.2 s before, and over those 0.2 s which
slot each agent held the other in and its d_hat over the true distance; and the share of
steps with a shape estimate. A variant changes the
collision-avoidance set-up (VARIANTS, as campaign.studies.collision_ablation's).
Two processes on disjoint seed ranges write two files; `--merge A.json B.json --out C.json
--seeds 0:40,50:89` joins them (one row per kind, agents, seed and variant, only the seeds
given: campaigns stopped mid-range keep their whole seeds) and prints the report.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import replace
from itertools import permutations
from pathlib import Path

import numpy as np

from campaign.flight import run_flight
from campaign.montecarlo import (
    FIG4_FORMATIONS,
    CampaignConfig,
    RunTask,
    _nmpc_pool,
    campaign_nmpc_config,
    task_flight,
)
from campaign.studies.collision_ablation import (
    TRACE_BEFORE_S,
    VARIANTS,
    contact_slots,
    contact_trace,
    slot_kinds,
    slot_summary,
    with_changes,
)
from formation.metrics import error_to_angle_deg
from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.trivial import closest_pair, formation_scale
from simulator.starts import initial_poses, random_desired
from simulator.world import SimulatedSwarm

SEQUENCES = {3: ("fig4-3", "triangle", "vertical3"), 4: ("fig4-4", "square", "tetra4"),
             5: ("fig4-5", "pyramid")}
SEGMENT_S = 5.0
PERTURB_M = 0.3


def sequence_for(agents: int, seed: int) -> tuple[str, str, str]:
    """The seed's order: one of the permutations of the pool (5 agents: A, B, A)."""
    pool = SEQUENCES[agents]
    if len(pool) == 2:
        a, b = pool if seed % 2 == 0 else pool[::-1]
        return a, b, a
    orders = list(permutations(pool))
    first, second, third = orders[seed % len(orders)]
    return first, second, third


def random_sequence(agents: int, seed: int) -> list[FormationSpec]:
    """Three random desired formations on the Fig. 4 graph (the paper's Fig. 5 draws)."""
    graph = load_formation(resolve_formation(FIG4_FORMATIONS[agents]))
    rng = np.random.default_rng([seed, agents, 19])
    return [replace(random_desired(graph, rng), name=f"random{k}") for k in range(3)]


def desired_gap_m(spec: FormationSpec, scale_m: float) -> float:
    """The desired formation's closest pair at a flown scale (mean pair distance scale_m)."""
    return closest_pair(spec.positions)[0] * scale_m / formation_scale(spec.positions)


def merge_rows(*row_lists: list[dict]) -> list[dict]:
    """Rows of several outputs, one per (kind, agents, seed, variant): the first one wins."""
    merged: dict[tuple, dict] = {}
    for rows in row_lists:
        for r in rows:
            merged.setdefault((r.get("kind", "shipped"), r["agents"], r["seed"], r["variant"]),
                              r)
    return sorted(merged.values(), key=lambda r: (r.get("kind", "shipped"), r["seed"],
                                                   r["variant"], r["agents"]))


def parse_seeds(text: str) -> list[int]:
    """'0:40,50:89' -> the seeds 0-39 and 50-88, in order."""
    return [seed for part in text.split(",")
            for seed in range(*map(int, part.split(":")))]


def fly(agents: int, seed: int, variant: str, kind: str = "shipped",
        probe: Callable[[SimulatedSwarm, list], None] | None = None,
        until_s: float | None = None) -> dict:
    """One run's row; `probe(swarm, cores)` is called after every step (contact_probe);
    `until_s` stops the run early (tests)."""
    config_changes, setup_changes, nmpc_changes = VARIANTS[variant]
    if kind == "random":
        specs = random_sequence(agents, seed)
        names = tuple(s.name for s in specs)
    else:
        names = sequence_for(agents, seed)
        specs = [load_formation(resolve_formation(n)) for n in names]
    config = replace(CampaignConfig(desired="shipped", formations=(names[1],),
                                    controllers=("mpc",), duration_s=2 * SEGMENT_S),
                     **config_changes)
    _, _, _, _, setup = task_flight(RunTask(seed, agents, "mpc", FIG4_FORMATIONS[agents]),
                                    config)
    setup = with_changes(setup, setup_changes)
    if until_s is not None:
        setup = replace(setup, duration_s=until_s)
    positions, yaws = initial_poses(specs[0], seed, perturb_m=PERTURB_M,
                                    lift_m=config.lift_m)
    params = config.vehicle()
    pool = _nmpc_pool(params, replace(campaign_nmpc_config(config), **nmpc_changes))
    track: dict = {"closest": (np.inf, 0.0, 0, 0), "scales": {}}
    switch_step = int(round(SEGMENT_S * setup.control_rate_hz))
    trace: list[tuple[float, np.ndarray, np.ndarray]] = []
    slots: list[dict] = []
    shape_steps = [0, 0]

    def observe(swarm: SimulatedSwarm, cores: list) -> None:
        p = swarm.positions_world
        trace.append((swarm.time_s, p.copy(), swarm.velocities_world.copy()))
        slots.append({core.agent_id: slot_kinds(core) for core in cores})
        shape_steps[0] += sum(core.shape_estimate is not None for core in cores)
        shape_steps[1] += len(cores)
        gap, i, j = closest_pair(p)
        track.setdefault("start", gap)
        if gap < track["closest"][0]:
            track["closest"] = (gap, swarm.time_s, i, j)
        step = int(round(swarm.time_s * setup.control_rate_hz))
        track["scales"][1 if step < switch_step else 2] = formation_scale(p)
        if probe is not None:
            probe(swarm, cores)

    result = run_flight(specs[1], positions, yaws, setup, params, pool, on_step=observe,
                        switches=[(SEGMENT_S, specs[2])])
    gap, t_gap, i, j = track["closest"]
    ids = specs[0].ids
    times = np.array([t for t, _, _ in trace])

    def traced(event: tuple[float, int, int]) -> dict:
        """collision_ablation's contact trace and slots, on the formation flown then."""
        spec = specs[1] if event[0] < SEGMENT_S else specs[2]
        return {**contact_trace(spec, event, times, trace),
                "slots": contact_slots(spec, event, times, trace, slots)}
    errors = {}
    for segment, start in ((1, 0.0), (2, SEGMENT_S)):
        for after in (2.0, 5.0):
            t = start + min(after, SEGMENT_S - 0.1)  # the last sample before the next switch
            value = result.error_at(t) if t <= result.times_s[-1] + 1e-9 else float("nan")
            errors[f"e{segment}_{after:.0f}s_deg"] = float(error_to_angle_deg(value))
    return {"agents": agents, "seed": seed, "variant": variant, "kind": kind,
            "sequence": list(names),
            "failure": result.failure, "contacts": [list(c) for c in result.collisions],
            "min_pair_distance_m": result.min_pair_distance_m,
            "out_of_view_share": result.out_of_view_share,
            "traces": [traced((float(c[0]), int(c[1]), int(c[2]))) for c in result.collisions],
            "closest_t_s": float(t_gap), "closest_pair": [ids[i], ids[j]],
            "closest_trace": traced((float(t_gap), ids[i], ids[j])),
            "shape_share": shape_steps[0] / max(shape_steps[1], 1),
            "start_gap_m": float(track.get("start", np.nan)),
            "desired_gap_m": [desired_gap_m(specs[k], track["scales"].get(k, np.nan))
                              for k in (1, 2)], **errors}


def summary(rows: list[dict], d_min: float = 0.6) -> list[str]:
    lines = ["| agents | variant | runs | runs with contact | contacts | closest approach: min "
             "/ 5 % / median (m) | runs below d_min - 0.05 m (in flight) | failed | e 2 s / 5 "
             "s after switch 1 (deg) | after switch 2 (deg) | out of view (mean) |",
             "|---|" + "---|" * 10]
    for agents in sorted({r["agents"] for r in rows}):
        for variant in dict.fromkeys(r["variant"] for r in rows):
            group = [r for r in rows if r["agents"] == agents and r["variant"] == variant]
            if not group:
                continue
            gaps = np.array([r["min_pair_distance_m"] for r in group])
            q = " / ".join(f"{v:.2f}" for v in np.quantile(gaps, [0, 0.05, 0.5]))
            ok = [r for r in group if r["failure"] is None]

            def med(key: str, runs: list[dict] = ok) -> str:
                values = [r[key] for r in runs if np.isfinite(r[key])]
                return f"{np.median(values):.2f}" if values else "-"

            lines.append(
                f"| {agents} | {variant} | {len(group)} | "
                f"{sum(bool(r['contacts']) for r in group)} | "
                f"{sum(len(r['contacts']) for r in group)} | {q} | "
                f"{int(np.sum(gaps < d_min - 0.05))} ({in_flight_below(group, d_min)}) | "
                f"{sum(r['failure'] is not None for r in group)} | "
                f"{med('e1_2s_deg')} / {med('e1_5s_deg')} | "
                f"{med('e2_2s_deg')} / {med('e2_5s_deg')} | "
                f"{100 * np.mean([r.get('out_of_view_share', 0.0) for r in group]):.1f} % |")
    lines.append("")
    for r in rows:
        for k, c in enumerate(r["contacts"]):
            tr = r["traces"][k] if "traces" in r else None
            lines.append(f"- {r['variant']}, {r['agents']} agents, seed {r['seed']} "
                         f"({' -> '.join(r['sequence'])}): {c[0]:.2f} s, {c[1]}-{c[2]}"
                         + trace_text(tr))
    lines.append("")
    for r in rows:
        if r["variant"] != "off" and r["min_pair_distance_m"] < d_min - 0.05:
            where = (f" at {r['closest_t_s']:.2f} s, {r['closest_pair'][0]}-"
                     f"{r['closest_pair'][1]}; start {r['start_gap_m']:.2f} m, desired "
                     + " / ".join(f"{g:.2f}" for g in r["desired_gap_m"]) + " m"
                     if "closest_t_s" in r else "")
            lines.append(f"- below d_min - 0.05 m: {r['variant']}, {r['agents']} agents, "
                         f"seed {r['seed']}: {r['min_pair_distance_m']:.2f} m{where}"
                         + trace_text(r.get("closest_trace")))
    return lines


def in_flight_below(rows: list[dict], d_min: float) -> int:
    """Runs whose closest approach is below d_min - 0.05 m after the start (t > 0)."""
    return sum(r["min_pair_distance_m"] < d_min - 0.05 and r.get("closest_t_s", 1.0) > 0.0
               for r in rows)


def trace_text(tr: dict | None) -> str:
    """' (edge 0->1); 0.2 s before: 0.90 m apart, closing 2.10 m/s; slots ...' or ''."""
    if tr is None:
        return ""
    return (f" ({tr['edge'] or 'no edge'}); {TRACE_BEFORE_S} s before: "
            f"{tr['distance_m']:.2f} m apart, closing {tr['closing_m_s']:.2f} m/s"
            + slot_summary(tr.get("slots")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="3,4,5")
    parser.add_argument("--seeds", default="0:10",
                        help="first:end, or several: 0:40,50:89 (a merge keeps only these)")
    parser.add_argument("--variants", default="off,on_shape_plans")
    parser.add_argument("--out", type=Path, default=Path("runs/switch-sequences.json"))
    parser.add_argument("--kind", default="shipped", choices=("shipped", "random"),
                        help="shipped formations, or random desired ones on the Fig. 4 graphs")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--merge", type=Path, nargs="+", default=(),
                        help="join these outputs into --out, then report (no flight)")
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    if args.merge:
        merged = merge_rows(*(json.loads(f.read_text()) for f in args.merge))
        args.out.write_text(json.dumps([r for r in merged if r["seed"] in seeds], indent=1))
        args.report_only = True
    rows = json.loads(args.out.read_text()) if args.out.exists() else []
    rows = [r for r in rows if r.get("kind", "shipped") == args.kind]
    others = [r for r in (json.loads(args.out.read_text()) if args.out.exists() else [])
              if r.get("kind", "shipped") != args.kind]
    done = {(r["agents"], r["seed"], r["variant"]) for r in rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"--variants: unknown {unknown}; known: {', '.join(VARIANTS)}")
    agent_counts = [int(a) for a in args.agents.split(",")]
    if not args.report_only:
        for seed in seeds:
            for variant in variants:
                for agents in agent_counts:
                    if (agents, seed, variant) in done:
                        continue
                    rows.append(fly(agents, seed, variant, args.kind))
                    args.out.write_text(json.dumps(others + rows, indent=1))
                    print(variant, agents, seed, rows[-1]["contacts"], flush=True)
    print("\n".join(summary([r for r in rows if r["variant"] in variants
                             and r["seed"] in seeds and r["agents"] in agent_counts])))


if __name__ == "__main__":
    main()
