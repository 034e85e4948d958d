"""campaign/studies/inner_loops.py: arms joined over files, paired on common draws."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from campaign.studies.inner_loops import load_arm, main, parse_seeds, table


def _write(path: Path, runs: list[tuple[int, int, bool]], journal: bool = False) -> str:
    records = [{"seed": s, "agents": a, "controller": "rigidity", "converged": ok,
                "reason": None if ok else "crash", "failure_class": None if ok else "diverged",
                "peak_tilt_deg": 30.0 if ok else 120.0} for s, a, ok in runs]
    if journal:
        path.write_text("\n".join(json.dumps(x) for x in [{"config": {}}, *records]) + "\n")
    else:
        path.write_text(json.dumps({"runs": records}))
    return str(path)


def test_arms_are_joined_paired_and_counted(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    first = _write(tmp_path / "a0.json", [(0, 3, True), (1, 3, True)])
    first_more = _write(tmp_path / "a1.jsonl", [(2, 3, False)], journal=True)
    second = _write(tmp_path / "b.json", [(0, 3, False), (1, 3, True), (2, 3, True),
                                          (9, 3, False)])
    arms = {"a": load_arm([first, first_more], "rigidity"), "b": load_arm([second], "rigidity")}
    text = table(arms, parse_seeds("0-59"))
    assert text.startswith("3 paired draws")  # seed 9 is not flown by arm a
    row_a, row_b = text.splitlines()[-2:]
    assert row_a.startswith("| a | 3 | 1 | 33.3 [6.1, 79.2] | 1 | 0 | 1 | 1 |")
    assert row_b.endswith("| 1 / 1 |")  # seed 0 fails only in b, seed 2 only in a
    main([f"a={first},{first_more}", f"b={second}", "--seeds", "0-1"])
    assert capsys.readouterr().out.startswith("2 paired draws")
    with pytest.raises(ValueError, match="flown twice"):
        load_arm([first, first], "rigidity")
