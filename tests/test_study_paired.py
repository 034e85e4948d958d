"""campaign/studies/paired.py: two campaigns of one controller compared draw by draw."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from campaign.montecarlo import RunRecord
from campaign.studies.paired import _runs, markdown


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
