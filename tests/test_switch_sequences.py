"""campaign.studies.switch_sequences: the merge of two seed ranges and the report's parts."""

import numpy as np

from campaign.studies.switch_sequences import merge_rows, parse_seeds, summary
from formation.trivial import closest_pair


def row(seed: int, variant: str, agents: int = 3, gap: float = 1.0, **extra) -> dict:
    return {"agents": agents, "seed": seed, "variant": variant, "kind": "random",
            "sequence": ["random0", "random1", "random2"], "failure": None, "contacts": [],
            "min_pair_distance_m": gap, "out_of_view_share": 0.0, "e1_2s_deg": 2.0,
            "e1_5s_deg": 1.0, "e2_2s_deg": 3.0, "e2_5s_deg": 1.0, **extra}


def test_merge_keeps_one_row_per_run_and_sorts_by_seed():
    a = [row(1, "off"), row(0, "off")]
    b = [row(0, "off", gap=0.1), row(2, "off"), dict(row(0, "off"), kind="shipped")]
    merged = merge_rows(a, b)
    assert [(r["kind"], r["seed"]) for r in merged] == [("random", 0), ("random", 1),
                                                         ("random", 2), ("shipped", 0)]
    assert merged[0]["min_pair_distance_m"] == 1.0  # the first file's row wins


def test_closest_pair():
    positions = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 0.4, 0]])
    gap, i, j = closest_pair(positions)
    assert (i, j) == (1, 2) and np.isclose(gap, 0.4)


def test_summary_lists_guarded_runs_below_d_min():
    rows = [row(0, "off", gap=0.2), row(0, "on_shape_plans_guards", gap=0.5, closest_t_s=0.0,
                                         closest_pair=[1, 2], start_gap_m=0.5,
                                         desired_gap_m=[0.9, 0.7])]
    lines = summary(rows)
    below = [line for line in lines if line.startswith("- below")]
    assert below == ["- below d_min - 0.05 m: on_shape_plans_guards, 3 agents, seed 0: "
                     "0.50 m at 0.00 s, 1-2; start 0.50 m, desired 0.90 / 0.70 m"]


def test_summary_lists_a_contact_with_its_trace():
    trace = {"edge": "0->1", "distance_m": 0.9, "closing_m_s": 2.5,
             "slots": {"0->1": {"steps": {"own": 6}, "d_hat_over_true": [1.0, 1.1, 1.2]},
                       "1->0": {"steps": {"none": 6}, "d_hat_over_true": None}}}
    rows = [row(0, "on_shape_plans_guards", gap=0.3, contacts=[[1.5, 0, 1]], traces=[trace])]
    contact = [line for line in summary(rows) if line.startswith("- on_")]
    assert contact == ["- on_shape_plans_guards, 3 agents, seed 0 (random0 -> random1 -> "
                       "random2): 1.50 s, 0-1 (0->1); 0.2 s before: 0.90 m apart, closing "
                       "2.50 m/s; slots 0->1 own 6 (d_hat/true 1.00-1.20x), 1->0 none 6"]


def test_parse_seeds_takes_several_ranges():
    assert parse_seeds("0:3") == [0, 1, 2]
    assert parse_seeds("0:2,50:52") == [0, 1, 50, 51]
