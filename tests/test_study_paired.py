"""campaign/studies/paired.py: two campaigns of one controller compared draw by draw, and
their outcomes' paired changes with exact sign tests."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import pytest

from campaign.montecarlo import RunRecord
from campaign.studies.paired import _runs, markdown, sign_test_p


def _record(seed: int, t5: float | None, tilt: float, min_pair_distance_m: float = 1.0,
            collisions: list[list] | None = None) -> RunRecord:
    """collisions None: a record from before the simulator counted contacts."""
    return RunRecord(seed=seed, agents=3, controller="mpc", converged=t5 is not None,
                     reason=None, error_at=[0.3, 0.05], time_to_5deg=t5, formation="fig4-3",
                     final_error=0.01, peak_speed_m_s=4.0, peak_tilt_deg=tilt,
                     min_pair_distance_m=min_pair_distance_m, collisions=collisions)


def _write(path: Path, records: list[RunRecord]) -> str:
    path.write_text(json.dumps({"runs": [asdict(r) for r in records]}))
    return str(path)


def test_only_shared_draws_are_paired_and_contacts_fall_back_to_the_distance(tmp_path: Path):
    first = _write(tmp_path / "a.json", [
        _record(0, 1.0, 60.0, min_pair_distance_m=0.2),  # an old record: contact by distance
        _record(1, 2.0, 70.0, min_pair_distance_m=1.0),
        _record(2, None, 80.0, min_pair_distance_m=1.0),  # never settles
        _record(9, 1.0, 50.0, min_pair_distance_m=1.0)])  # not in the second: left out
    second = _write(tmp_path / "b.json", [
        _record(0, 1.5, 35.0, collisions=[]),
        _record(1, 1.0, 36.0, collisions=[[0.5, 0, 1]]),
        _record(2, 3.0, 37.0, collisions=[])])
    text = markdown(_runs(first, "mpc"), _runs(second, "mpc"), ("off", "on"))
    rows = {line.split(" | ")[1]: line for line in text.splitlines()
            if line.startswith("| all ")}
    assert rows["off"].startswith("| all | off | 3 | 2 | 2.00 |")
    assert rows["on"].startswith("| all | on | 3 | 3 | 1.50 |")
    assert rows["off"].endswith("| 1 |") and rows["on"].endswith("| 1 |")
    assert "| 70 /" in rows["off"] and "| 36 /" in rows["on"]
    assert "Paired over 3 draws: on reaches 5 deg sooner in 2, later in 1" in text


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
