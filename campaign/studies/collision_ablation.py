"""Collision avoidance, one factor at a time, on fixed seeds, with a trace of every contact.

    python -m campaign.studies.collision_ablation --formations fig4-3,fig4-4,fig4-5 \\
        --seeds 0:30 --variants off,on,on_plans --out runs/collide-ablation.json

Each run is a `formation montecarlo --desired shipped --controllers mpc` run (5 s, 30 Hz,
5 ms physics, noise on, the same draw for the same seed); a variant changes one thing
(VARIANTS). Per run: contacts, the closest approach after the start (t > 0.1 s: the draws
start 0.5 m apart), the error at 2 s and 5 s. Per contact, from the true states 0.2 s
before it: the pair's true distance, the shipped d_hat of that edge (desired distance at
the measured scale, docs/math.md item 16) over the true distance, and the closing speed;
and, over those 0.2 s, which slot each of the two held the other in (own, guarded,
unseen, observed, or none) and the d_hat that slot used over the true distance.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.core import AgentCore
from campaign.flight import FlightSetup, run_flight
from campaign.montecarlo import (
    CampaignConfig,
    RunTask,
    _nmpc_pool,
    campaign_nmpc_config,
    task_flight,
)
from formation.metrics import error_to_angle_deg
from formation.spec import load_formation, resolve_formation
from formation.trivial import closest_pair, formation_scale
from simulator.sensors import emulate_detections
from simulator.world import SimulatedSwarm

VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any], dict[str, Any]]] = {
    "off": ({}, {}, {}),
    "on": ({"collision_avoidance": True}, {}, {}),
    "on_true_velocities": ({"collision_avoidance": True}, {"ranging": True}, {}),
    "on_true_ranges": ({"collision_avoidance": True, "d_hat": "measured"},
                       {"ranging_velocities": False}, {}),
    "on_measured": ({"collision_avoidance": True, "d_hat": "measured"}, {}, {}),
    "on_plans": ({"collision_avoidance": True, "neighbour_plans": True}, {}, {}),
    "on_shape": ({"collision_avoidance": True, "d_hat": "shape"},
                 {"core": {"guard_others": False}}, {}),
    "on_shape_plans": ({"collision_avoidance": True, "d_hat": "shape", "neighbour_plans": True},
                       {"core": {"guard_others": False}}, {}),
    "on_shape_plans_guards": ({"collision_avoidance": True, "d_hat": "shape",
                               "neighbour_plans": True}, {}, {}),
    # Session 11, five agents seed 18 of the random switches at the old penalty, one factor
    # at a time (docs/results.md section 5, sixth pass):
    "on_shape_plans_guards_rho1e3": ({"collision_avoidance": True, "d_hat": "shape",
                                      "neighbour_plans": True}, {},
                                     {"collision_penalty": 1000.0}),
    "on_shape_plans_guards_rho1e4": ({"collision_avoidance": True, "d_hat": "shape",
                                      "neighbour_plans": True}, {},
                                     {"collision_penalty": 1e4}),
    "rho1e3_no_plans": ({"collision_avoidance": True, "d_hat": "shape"}, {},
                        {"collision_penalty": 1000.0}),
    "rho1e3_no_tilt": ({"collision_avoidance": True, "d_hat": "shape",
                        "neighbour_plans": True}, {},
                       {"collision_penalty": 1000.0, "tilt_limit_deg": None}),
    "rho1e3_ranging": ({"collision_avoidance": True, "d_hat": "shape",
                        "neighbour_plans": True}, {"ranging": True},
                       {"collision_penalty": 1000.0}),
    "off_shape": ({"d_hat": "shape"}, {}, {}),
    "fov120_off": ({"fov_deg": 120.0}, {}, {}),
    "fov120_on": ({"fov_deg": 120.0, "fov_constraint": True}, {}, {}),
    "fov120_on_no_yaw_tree": ({"fov_deg": 120.0, "fov_constraint": True}, {},
                              {"yaw_agreement_weight": 0.0}),
    "fov120_off_no_yaw_tree": ({"fov_deg": 120.0}, {}, {"yaw_agreement_weight": 0.0}),
    "fov120_on_p100": ({"fov_deg": 120.0, "fov_constraint": True}, {}, {"fov_penalty": 100.0}),
    "fov120_on_avoid": ({"fov_deg": 120.0, "fov_constraint": True, "collision_avoidance": True,
                         "d_hat": "shape", "neighbour_plans": True}, {}, {}),
    "fov120_on_search": ({"fov_deg": 120.0, "fov_constraint": True},
                         {"core": {"fov_search": "predicted"}}, {}),
    "fov120_on_search_nospin": ({"fov_deg": 120.0, "fov_constraint": True},
                                {"core": {"fov_search": "predicted",
                                          "search_yaw_rate_rad_s": 0.0}}, {}),
    "fov120_on_search_desired": ({"fov_deg": 120.0, "fov_constraint": True},
                                 {"core": {"fov_search": "desired"}}, {}),
    "fov120_on_margin100": ({"fov_deg": 120.0, "fov_constraint": True}, {}, {"fov_deg": 100.0}),
    "fov120_on_search_p100": ({"fov_deg": 120.0, "fov_constraint": True},
                              {"core": {"fov_search": "predicted"}}, {"fov_penalty": 100.0}),
    "fov120_on_avoid_search": ({"fov_deg": 120.0, "fov_constraint": True,
                                "collision_avoidance": True, "d_hat": "shape",
                                "neighbour_plans": True},
                               {"core": {"fov_search": "predicted"}}, {}),
    "fov120_on_avoid_search_shape1s": ({"fov_deg": 120.0, "fov_constraint": True,
                                        "collision_avoidance": True, "d_hat": "shape",
                                        "neighbour_plans": True},
                                       {"core": {"fov_search": "predicted",
                                                 "shape_max_age_s": 1.0}}, {}),
    "fov120_on_avoid_shape1s": ({"fov_deg": 120.0, "fov_constraint": True,
                                 "collision_avoidance": True, "d_hat": "shape",
                                 "neighbour_plans": True},
                                {"core": {"shape_max_age_s": 1.0}}, {}),
    # Session 12 (docs/results.md section 5, seventh pass): true ranges under the camera.
    # The look-ahead variants (fov120_on_avoid_look*) need commit 1d81dcc's NmpcConfig, the
    # triangulated ranges (fov120_on_avoid*_motion*) commit 5d97fb7's DHatMode.MOTION.
    "fov120_on_avoid_search_ranges": ({"fov_deg": 120.0, "fov_constraint": True,
                                       "collision_avoidance": True, "d_hat": "measured",
                                       "neighbour_plans": True},
                                      {"ranging_velocities": False,
                                       "core": {"fov_search": "predicted"}}, {}),
    "fov120_on_avoid_ranges": ({"fov_deg": 120.0, "fov_constraint": True,
                                "collision_avoidance": True, "d_hat": "measured",
                                "neighbour_plans": True}, {"ranging_velocities": False}, {}),
    "fov120_on_avoid_detect": ({"fov_deg": 120.0, "fov_constraint": True,
                                "collision_avoidance": True, "d_hat": "shape",
                                "neighbour_plans": True}, {"camera_detections": True}, {}),
    "fov120_on_avoid_search_detect": ({"fov_deg": 120.0, "fov_constraint": True,
                                       "collision_avoidance": True, "d_hat": "shape",
                                       "neighbour_plans": True},
                                      {"camera_detections": True,
                                       "core": {"fov_search": "predicted"}}, {}),
    "on_dmin08": ({"collision_avoidance": True, "min_distance_m": 0.8}, {}, {}),
    "on_plans_dmin08": ({"collision_avoidance": True, "neighbour_plans": True,
                         "min_distance_m": 0.8}, {}, {}),
}
"""name -> (CampaignConfig changes, FlightSetup changes, NmpcConfig changes)."""
BASE = CampaignConfig(desired="shipped", formations=("fig4-3",), controllers=("mpc",))
TRACE_BEFORE_S = 0.2


def with_changes(setup: FlightSetup, changes: dict[str, Any]) -> FlightSetup:
    """FlightSetup changes; "core" holds AgentCoreConfig changes."""
    core = changes.get("core", {})
    rest = {k: v for k, v in changes.items() if k != "core"}
    return replace(setup, core=replace(setup.core, **core), **rest)


def fly(formation: str, seed: int, variant: str) -> dict:
    config_changes, setup_changes, nmpc_changes = VARIANTS[variant]
    config = replace(BASE, formations=(formation,), **config_changes)
    spec = load_formation(resolve_formation(formation))
    task = RunTask(seed, spec.n, "mpc", formation)
    desired, positions, yaws, prephase, setup = task_flight(task, config)
    setup = with_changes(setup, setup_changes)
    params = config.vehicle()
    pool = _nmpc_pool(params, replace(campaign_nmpc_config(config), **nmpc_changes))
    trace: list[tuple[float, np.ndarray, np.ndarray]] = []
    yaws_trace: list[np.ndarray] = []
    quaternions_trace: list[np.ndarray] = []

    shape_steps = [0, 0]
    slots: list[dict[int, dict[int, tuple[str, float]] | None]] = []

    def record(swarm: SimulatedSwarm, cores: list[AgentCore]) -> None:
        trace.append((swarm.time_s, swarm.positions_world.copy(),
                      swarm.velocities_world.copy()))
        yaws_trace.append(swarm.yaws_rad.copy())
        quaternions_trace.append(swarm.quaternions.copy())
        slots.append({core.agent_id: slot_kinds(core) if core.slot_assignment else None
                      for core in cores})  # None: a hold (AgentCore._forget_plan)
        shape_steps[0] += sum(core.shape_estimate is not None for core in cores)
        shape_steps[1] += len(cores)

    result = run_flight(desired, positions, yaws, setup, params, pool, prephase, record)
    times = np.array([t for t, _, _ in trace])
    gaps = [closest_pair(p)[0] for _, p, _ in trace]
    later = [g for t, g in zip(times, gaps) if t > 0.1]
    closest = closest_approach(spec, times, trace)
    if closest is not None:  # which slots the pair held each other in, up to that moment
        closest["slots"] = contact_slots(spec, (closest["t_s"], *closest["pair"]), times,
                                         trace, slots)
    return {"formation": formation, "seed": seed, "variant": variant,
            "failure": result.failure, "contacts": [list(c) for c in result.collisions],
            "traces": [{**contact_trace(spec, c, times, trace, yaws_trace),
                        "slots": contact_slots(spec, c, times, trace, slots),
                        **({"sightings": contact_sightings(spec, c, times, trace,
                                                           quaternions_trace, config.fov_deg)}
                           if config.fov_deg is not None else {})}
                       for c in result.collisions],
            "min_gap_after_start_m": float(min(later)) if later else None,
            "out_of_view_share": result.out_of_view_share, "closest": closest,
            "shape_share": shape_steps[0] / max(shape_steps[1], 1),
            "e2_deg": float(error_to_angle_deg(result.error_at(2.0))),
            "e5_deg": float(error_to_angle_deg(result.error_at(5.0)))}


def slot_kinds(core: AgentCore) -> dict[int, tuple[str, float]]:
    """Other agent id -> (slot kind, d_hat m) of the core's last NMPC step (AgentCore.
    slot_assignment; an agent in an own and an observed slot: the own one)."""
    out: dict[int, tuple[str, float]] = {}
    for kind in ("observed", "unseen", "guarded", "own"):
        for agent_id, d_hat in core.slot_assignment.get(kind, []):
            out[agent_id] = (kind, d_hat)
    return out


def contact_slots(spec: Any, contact: tuple[float, int, int], times: np.ndarray,
                  trace: list[tuple[float, np.ndarray, np.ndarray]],
                  slots: list[dict[int, dict[int, tuple[str, float]] | None]]) -> dict:
    """For each side of a contact, over the TRACE_BEFORE_S before it: how many control steps
    the other agent was in which of its slots ("none": in no slot, so not separated from;
    "hold": the agent held, braking without the NMPC, for want of data), and the d_hat each
    slotted step used over the true distance (min / median / max)."""
    t_c, a, b = contact
    window = [k for k, t in enumerate(times) if t_c - TRACE_BEFORE_S <= t <= t_c]
    out = {}
    for i, j in ((a, b), (b, a)):
        kinds: dict[str, int] = {}
        ratios = []
        for k in window:
            assignment = slots[k].get(i, {})
            kind, d_hat = ("hold", math.nan) if assignment is None else \
                assignment.get(j, ("none", math.nan))
            kinds[kind] = kinds.get(kind, 0) + 1
            if kind not in ("none", "hold"):
                positions = trace[k][1]
                true = float(np.linalg.norm(positions[spec.ids.index(j)]
                                            - positions[spec.ids.index(i)]))
                ratios.append(d_hat / true)
        out[f"{i}->{j}"] = {"steps": kinds, "d_hat_over_true": (
            [float(np.min(ratios)), float(np.median(ratios)), float(np.max(ratios))]
            if ratios else None)}
    return out


def contact_sightings(spec: Any, contact: tuple[float, int, int], times: np.ndarray,
                      trace: list[tuple[float, np.ndarray, np.ndarray]],
                      quaternions: list[np.ndarray], fov_deg: float) -> dict[str, Any]:
    """Over the TRACE_BEFORE_S before a contact, in how many steps each camera saw what of the
    pair (true geometry, no noise: the cone and DETECTION_RANGE_M of emulate_detections):
    "a_sees_b", "b_sees_a", and "third_sees_both" (some other vehicle's camera had both in
    view: what a relay of its detections could tell them), out of "steps". And, over the
    whole flight up to the contact, how long before it each was last so
    ("a_saw_b_s_before", ...: None if never): what a memory of lost detections could use."""
    t_c, a, b = contact
    i, j = spec.ids.index(a), spec.ids.index(b)
    counts: dict[str, Any] = {"steps": 0, "a_sees_b": 0, "b_sees_a": 0, "third_sees_both": 0}
    last: dict[str, float | None] = {"a_sees_b": None, "b_sees_a": None,
                                     "third_sees_both": None}
    for k in (k for k, t in enumerate(times) if t <= t_c):
        seen = {(d.observer, d.target) for d in emulate_detections(
            trace[k][1], quaternions[k], fov_deg, range_noise=0.0)}
        now = {"a_sees_b": (i, j) in seen, "b_sees_a": (j, i) in seen,
               "third_sees_both": any((o, i) in seen and (o, j) in seen
                                      for o in range(spec.n) if o not in (i, j))}
        in_window = bool(times[k] >= t_c - TRACE_BEFORE_S)
        counts["steps"] += in_window
        for name, yes in now.items():
            counts[name] += yes and in_window
            if yes:
                last[name] = float(t_c - times[k])
    return {**counts, **{name.replace("_sees_", "_saw_") + "_s_before": value
                         for name, value in last.items()}}


def closest_approach(spec: Any, times: np.ndarray,
                     trace: list[tuple[float, np.ndarray, np.ndarray]]) -> dict | None:
    """The closest approach after the start (t > 0.1 s): time, pair (ids), distance, and
    the contact trace's quantities at it."""
    best = None
    for k, (t, p, _) in enumerate(trace):
        if t <= 0.1:
            continue
        gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(spec.n) * 1e9
        i, j = (int(v) for v in np.unravel_index(int(np.argmin(gaps)), gaps.shape))
        if best is None or gaps[i, j] < best[0]:
            best = (float(gaps[i, j]), k, int(min(i, j)), int(max(i, j)))
    if best is None:
        return None
    distance, k, i, j = best
    out = contact_trace(spec, (float(times[k]) + TRACE_BEFORE_S, spec.ids[i], spec.ids[j]),
                        times, trace)
    return {"t_s": float(times[k]), "pair": [spec.ids[i], spec.ids[j]], "distance_m": distance,
            "before": out}


def closing_sides(positions: np.ndarray, velocities: np.ndarray, yaws: np.ndarray, i: int,
                  j: int) -> list[dict]:
    """Per side of a pair (row i, then j): its velocity's component towards the other (its
    share of the closing speed), its horizontal speed, and how far off its camera axis
    (body +x, level) its horizontal velocity and the other lie (deg, 0-180)."""
    out = []
    for me, other in ((i, j), (j, i)):
        towards = positions[other] - positions[me]
        towards /= max(float(np.linalg.norm(towards)), 1e-9)
        axis = np.array([math.cos(yaws[me]), math.sin(yaws[me])])
        velocity = velocities[me][:2]
        speed = float(np.linalg.norm(velocity))
        out.append({"closing_m_s": float(velocities[me] @ towards), "speed_xy_m_s": speed,
                    "velocity_off_axis_deg": _off_axis_deg(axis, velocity),
                    "other_off_axis_deg": _off_axis_deg(axis, towards[:2])})
    return out


def _off_axis_deg(axis: np.ndarray, direction: np.ndarray) -> float:
    norm = float(np.linalg.norm(direction))
    if norm < 1e-9:
        return 0.0
    return math.degrees(math.acos(float(np.clip(axis @ direction / norm, -1.0, 1.0))))


def contact_trace(spec: Any, contact: tuple[float, int, int], times: np.ndarray,
                  trace: list[tuple[float, np.ndarray, np.ndarray]],
                  yaws: list[np.ndarray] | None = None) -> dict:
    """The pair TRACE_BEFORE_S before the contact: distance, the shipped d_hat, closing speed,
    speeds, and (given the yaws) closing_sides."""
    t_c, a, b = contact
    i, j = spec.ids.index(a), spec.ids.index(b)
    k = int(np.argmin(np.abs(times - max(t_c - TRACE_BEFORE_S, 0.0))))
    _, positions, velocities = trace[k]
    delta = positions[j] - positions[i]
    distance = float(np.linalg.norm(delta))
    closing = float(-np.dot(velocities[j] - velocities[i], delta) / distance)
    edges = {tuple(e) for e in np.asarray(spec.edges).tolist()}
    desired = spec.positions
    d_desired = float(np.linalg.norm(desired[j] - desired[i]))
    d_hat = d_desired * formation_scale(positions) / formation_scale(desired)
    return {"edge": " ".join(([f"{a}->{b}"] if (i, j) in edges else [])
                          + ([f"{b}->{a}"] if (j, i) in edges else [])),
            "t_s": float(times[k]), "distance_m": distance, "d_hat_m": float(d_hat),
            "d_hat_over_true": float(d_hat / distance), "closing_m_s": closing,
            "speeds_m_s": [float(np.linalg.norm(velocities[i])),
                           float(np.linalg.norm(velocities[j]))],
            **({} if yaws is None else
               {"sides": closing_sides(positions, velocities, yaws[k], i, j)})}


def summary(rows: list[dict]) -> list[str]:
    lines = ["| variant | runs | runs with contact | contacts | closest after start: min / 5 % "
             "/ median (m) | out of view (mean) | failed | e(2 s) median | e(5 s) median |",
             "|---|" + "---|" * 8]
    for variant in dict.fromkeys(r["variant"] for r in rows):
        group = [r for r in rows if r["variant"] == variant]
        gaps = np.array([r["min_gap_after_start_m"] for r in group])
        q = " / ".join(f"{v:.2f}" for v in np.quantile(gaps, [0, 0.05, 0.5]))
        lines.append(
            f"| {variant} | {len(group)} | {sum(bool(r['contacts']) for r in group)} | "
            f"{sum(len(r['contacts']) for r in group)} | {q} | "
            f"{100 * np.mean([r.get('out_of_view_share', 0.0) for r in group]):.1f} % | "
            f"{sum(r['failure'] is not None for r in group)} | "
            f"{np.median([r['e2_deg'] for r in group]):.2f} | "
            f"{np.median([r['e5_deg'] for r in group]):.2f} |")
    lines.append("")
    for r in rows:
        for c, tr in zip(r["contacts"], r["traces"]):
            lines.append(
                f"- {r['variant']} {r['formation']} seed {r['seed']}: {c[0]:.2f} s, {c[1]}-{c[2]}"
                f" ({tr['edge'] or 'no edge'}); {TRACE_BEFORE_S} s before: {tr['distance_m']:.2f}"
                f" m apart, d_hat {tr['d_hat_m']:.2f} m ({tr['d_hat_over_true']:.1f}x), closing"
                f" {tr['closing_m_s']:.2f} m/s, speeds {tr['speeds_m_s'][0]:.2f} /"
                f" {tr['speeds_m_s'][1]:.2f} m/s" + sides_summary(c, tr.get("sides"))
                + slot_summary(tr.get("slots")) + sightings_summary(tr.get("sightings")))
    return lines


def sightings_summary(sightings: dict[str, Any] | None) -> str:
    """'; seen in steps: a->b 0, b->a 0, by a third 4 of 6; last seen before: a->b 1.20 s,
    b->a never, by a third 0.03 s' (empty without a camera)."""
    if not sightings:
        return ""
    def ago(name: str) -> str:
        value = sightings.get(f"{name}_s_before")
        return "never" if value is None else f"{value:.2f} s"

    return (f"; seen in steps: a->b {sightings['a_sees_b']}, b->a {sightings['b_sees_a']},"
            f" by a third {sightings['third_sees_both']} of {sightings['steps']}; last seen"
            f" before: a->b {ago('a_saw_b')}, b->a {ago('b_saw_a')},"
            f" by a third {ago('third_saw_both')}")


def sides_summary(contact: list, sides: list[dict] | None) -> str:
    """'; closing: a 2.59 m/s flying 171 deg off its camera axis (b at 147 deg), b ...'."""
    if not sides:
        return ""
    parts = [f"{me} {side['closing_m_s']:.2f} m/s flying {side['velocity_off_axis_deg']:.0f}"
             f" deg off its camera axis ({other} at {side['other_off_axis_deg']:.0f} deg)"
             for side, me, other in zip(sides, contact[1:3], contact[2:0:-1])]
    return "; closing: " + ", ".join(parts)


def slot_summary(slots: dict | None) -> str:
    """'; slots a->b own 6 none 1 (d_hat/true 1.1-1.4x), b->a ...' (empty for old records)."""
    if not slots:
        return ""
    parts = []
    for side, info in slots.items():
        kinds = " ".join(f"{kind} {count}" for kind, count in info["steps"].items())
        ratio = info["d_hat_over_true"]
        parts.append(f"{side} {kinds}" + ("" if ratio is None else
                                          f" (d_hat/true {ratio[0]:.2f}-{ratio[2]:.2f}x)"))
    return "; slots " + ", ".join(parts)


def parse_cases(text: str, formations: list[str]) -> list[tuple[str, int]]:
    """'0:30' (every formation) or 'fig4-4:34,fig4-5:12' (formation:seed pairs)."""
    if all(part.count(":") == 1 and part.split(":")[0].isdigit() for part in text.split(",")):
        first, end = map(int, text.split(":"))
        return [(f, s) for s in range(first, end) for f in formations]
    return [(p.split(":")[0], int(p.split(":")[1])) for p in text.split(",")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--formations", default="fig4-3,fig4-4,fig4-5")
    parser.add_argument("--seeds", default="0:10",
                        help="first:end (every formation) or formation:seed,formation:seed")
    parser.add_argument("--variants", default="off,on")
    parser.add_argument("--out", type=Path, default=Path("runs/collide-ablation.json"))
    args = parser.parse_args()
    cases = parse_cases(args.seeds, args.formations.split(","))
    rows = json.loads(args.out.read_text()) if args.out.exists() else []
    done = {(r["formation"], r["seed"], r["variant"]) for r in rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for variant in args.variants.split(","):
        for formation, seed in cases:
            if (formation, seed, variant) in done:
                continue
            rows.append(fly(formation, seed, variant))
            args.out.write_text(json.dumps(rows, indent=1))
            print(variant, formation, seed, rows[-1]["contacts"], flush=True)
    print("\n".join(summary([r for r in rows if r["variant"] in args.variants.split(",")
                             and (r["formation"], r["seed"]) in set(cases)])))


if __name__ == "__main__":
    main()
