"""campaign/studies/paired.py: two campaigns on the same draws, their outcomes' paired changes
with exact sign tests."""

from __future__ import annotations

import pytest

from campaign.montecarlo import RunRecord
from campaign.studies.paired import markdown, sign_test_p


def test_sign_test_is_the_exact_two_sided_binomial() -> None:
    assert sign_test_p(0, 0) == 1.0
    assert sign_test_p(11, 0) == pytest.approx(2 / 2**11)  # section 5's relay: p = 0.001
    assert sign_test_p(1, 10) == sign_test_p(10, 1) == pytest.approx(2 * 12 / 2**11)
    assert sign_test_p(3, 3) == 1.0


def _run(seed: int, *, contact: bool = False, gap_m: float = 1.0, ok: bool = True) -> RunRecord:
    return RunRecord(seed, 4, "mpc", ok, None if ok else "local_minimum", [0.1] * 5,
                     1.0 if ok else None, formation="fig4-4", peak_speed_m_s=2.0,
                     peak_tilt_deg=30.0, min_pair_distance_m=gap_m, final_error=0.05,
                     collisions=[[1.0, 0, 1]] if contact else [],
                     factors={"min_distance_m": 0.6})


def test_paired_outcomes_count_each_way_on_the_common_draws() -> None:
    first = {("fig4-4", s): _run(s, contact=s < 3, gap_m=0.2 if s < 3 else 1.0) for s in range(6)}
    second = {("fig4-4", s): _run(s, contact=s == 5, gap_m=0.5 if s == 5 else 1.0, ok=s != 4)
              for s in range(7)}  # seed 6 is not in the first: left out
    text = markdown(first, second, ("a", "b"))
    assert "- runs with a contact: 3 -> 1 with b (3 fewer, 1 more; sign test p = 0.625)" in text
    assert "- runs closer than d_min - 0.05 m (0.55 m): 3 -> 1 with b (3 fewer, 1 more" in text
    assert "- failed runs: 0 -> 1 with b (0 fewer, 1 more; sign test p = 1)" in text
