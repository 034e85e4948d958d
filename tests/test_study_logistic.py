"""The study's logistic fit (campaign/studies/logistic.py) against closed forms."""

from __future__ import annotations

import math

import pytest

from campaign.studies.logistic import fit


def _runs(cells: dict[tuple[str, int], tuple[int, int]]) -> list[dict]:
    """Run records with one factor (rotation) and agent count; (failed, converged) per cell."""
    runs, seed = [], 0
    for (rotation, agents), (failed, converged) in cells.items():
        for k in range(failed + converged):
            runs.append({"seed": seed, "agents": agents, "converged": k >= failed,
                         "factors": {"rigidity_yaw_rotation": rotation}})
            seed += 1
    return runs


def test_one_factor_fit_is_the_log_odds_ratio_with_woolf_standard_error() -> None:
    result = fit(_runs({("authors", 3): (12, 88), ("correct", 3): (3, 97)}))
    assert result.converged and result.names == ["intercept", "rigidity_yaw_rotation=correct"]
    assert result.beta[0] == pytest.approx(math.log(12 / 88), abs=1e-8)
    assert result.beta[1] == pytest.approx(math.log(3 * 88 / (97 * 12)), abs=1e-8)
    assert result.se[1] == pytest.approx(math.sqrt(1 / 12 + 1 / 88 + 1 / 3 + 1 / 97), abs=1e-6)
    assert result.separated() == [False, False]


def test_a_level_without_failures_is_reported_not_estimable() -> None:
    result = fit(_runs({("authors", 3): (10, 90), ("correct", 3): (0, 100),
                        ("authors", 4): (5, 95), ("correct", 4): (1, 99)}), interactions=1)
    assert not any(result.separated())  # pooled over agents: 1 failure, estimable
    cells = {("authors", 3): (10, 90), ("correct", 3): (0, 100), ("authors", 4): (5, 95),
             ("correct", 4): (0, 100)}
    separated = fit(_runs(cells))
    assert separated.separated()[1] and separated.beta[1] < -10.0


def test_a_factor_that_no_arm_separates_is_aliased() -> None:
    runs = _runs({("authors", 3): (12, 88), ("correct", 3): (3, 97)})
    for run in runs:  # the gain moves with the rotation in every arm
        run["factors"]["rigidity_gain"] = 1.0 if run["factors"][
            "rigidity_yaw_rotation"] == "authors" else 2.5
    result = fit(runs, interactions=2)
    assert result.aliased == ["rigidity_gain=2.5",
                              "rigidity_yaw_rotation=correct x rigidity_gain=2.5"]
    assert result.beta[1] == pytest.approx(math.log(3 * 88 / (97 * 12)), abs=1e-8)
