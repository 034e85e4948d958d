"""A logistic fit of a study's failures on its factors (issue 17: main effects, interactions).

    python -m campaign.studies.logistic docs/studies/rigidity-arms [--interactions 2]

Every run record of every ARM/results.json is one observation: failed (1) or converged (0),
on 0/1 codes of the factors that vary between the arms (the first level, sorted, is the
reference) and of the agent count (3 the reference). Fitted by iteratively reweighted least
squares (numpy), with the model's standard errors and, because every arm flies the same
draws (a draw that fails in one arm tends to fail in all), cluster-robust (sandwich)
standard errors clustered by draw (seed, agent count).

A coefficient is reported as not estimable when the data separate it: some level
combination its column depends on has no failure (or only failures), so the likelihood
keeps rising as the coefficient goes to -inf (or +inf) and IRLS does not settle. Detected
as |beta| > 10 (an odds ratio beyond e^10) or a model standard error above 10.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import typer

SEPARATION_BETA = 10.0
SEPARATION_SE = 10.0
FACTORS = ("rigidity_yaw_rotation", "rigidity_limits", "rigidity_gain", "draws",
           "noise_model", "inner_loop", "rate_hz")


@dataclass(frozen=True)
class Fit:
    names: list[str]
    beta: np.ndarray
    se: np.ndarray
    se_cluster: np.ndarray
    iterations: int
    converged: bool
    observations: int
    failures: int
    aliased: list[str]
    """Columns that are linear combinations of earlier ones (no arm separates them): left
    out of the fit, reported as aliased."""

    def separated(self) -> list[bool]:
        return [bool(abs(b) > SEPARATION_BETA or s > SEPARATION_SE or not math.isfinite(s))
                for b, s in zip(self.beta, self.se)]


def load_runs(directory: Path, controller: str = "rigidity") -> list[dict]:
    runs = []
    for path in sorted(directory.glob("*/results.json")):
        runs += [r for r in json.loads(path.read_text())["runs"] if r["controller"] == controller]
    if not runs:
        raise ValueError(f"no {controller} runs in {directory}/*/results.json")
    return runs


def design(runs: list[dict], interactions: int = 1) -> tuple[list[str], np.ndarray]:
    """Columns: intercept, one 0/1 code per non-reference level of each varying factor and
    of the agent count, and products of up to `interactions` factor codes (not the agents)."""
    main: list[tuple[str, np.ndarray]] = []
    for key in FACTORS:
        levels = sorted({json.dumps(r["factors"].get(key)) for r in runs})
        for level in levels[1:]:
            main.append((f"{key}={json.loads(level)}",
                         np.array([json.dumps(r["factors"].get(key)) == level for r in runs],
                                  float)))
    factor_columns = list(main)
    for n in sorted({r["agents"] for r in runs})[1:]:
        main.append((f"agents={n}", np.array([r["agents"] == n for r in runs], float)))
    columns = [("intercept", np.ones(len(runs)))] + main
    for order in range(2, interactions + 1):
        for combo in itertools.combinations(factor_columns, order):
            if len({name.split("=")[0] for name, _ in combo}) == order:
                columns.append((" x ".join(name for name, _ in combo),
                                np.prod([c for _, c in combo], axis=0)))
    return [name for name, _ in columns], np.column_stack([c for _, c in columns])


def irls(x: np.ndarray, y: np.ndarray, clusters: np.ndarray, max_iterations: int = 60,
         tolerance: float = 1e-10) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]:
    """Maximum-likelihood logistic regression: beta, model SE, cluster-robust SE."""
    beta = np.zeros(x.shape[1])
    converged, iterations = False, 0
    while iterations < max_iterations:
        iterations += 1
        eta = np.clip(x @ beta, -30.0, 30.0)
        p = 1.0 / (1.0 + np.exp(-eta))
        w = np.maximum(p * (1.0 - p), 1e-12)
        hessian = x.T @ (w[:, None] * x)
        step = np.linalg.lstsq(hessian, x.T @ (y - p), rcond=None)[0]
        beta = beta + step
        if np.max(np.abs(step)) < tolerance:
            converged = True
            break
    eta = np.clip(x @ beta, -30.0, 30.0)
    p = 1.0 / (1.0 + np.exp(-eta))
    w = np.maximum(p * (1.0 - p), 1e-12)
    bread = np.linalg.pinv(x.T @ (w[:, None] * x))
    se = np.sqrt(np.maximum(np.diag(bread), 0.0))
    scores = x * (y - p)[:, None]
    meat = np.zeros((x.shape[1], x.shape[1]))
    for cluster in np.unique(clusters):
        s = scores[clusters == cluster].sum(axis=0)
        meat += np.outer(s, s)
    g = len(np.unique(clusters))
    sandwich = bread @ meat @ bread * g / max(g - 1, 1)
    return beta, se, np.sqrt(np.maximum(np.diag(sandwich), 0.0)), iterations, converged


def _independent_columns(x: np.ndarray) -> list[int]:
    keep: list[int] = []
    for k in range(x.shape[1]):
        if np.linalg.matrix_rank(x[:, keep + [k]]) == len(keep) + 1:
            keep.append(k)
    return keep


def fit(runs: list[dict], interactions: int = 1) -> Fit:
    names, x = design(runs, interactions)
    keep = _independent_columns(x)
    y = np.array([not r["converged"] for r in runs], float)
    clusters = np.array([r["seed"] * 100 + r["agents"] for r in runs])
    beta, se, se_cluster, iterations, converged = irls(x[:, keep], y, clusters)
    return Fit([names[k] for k in keep], beta, se, se_cluster, iterations, converged,
               len(runs), int(y.sum()), [n for k, n in enumerate(names) if k not in keep])


def markdown(result: Fit) -> str:
    lines = [f"{result.observations} runs, {result.failures} failed; IRLS "
             f"{'converged' if result.converged else 'did not converge'} in "
             f"{result.iterations} iterations.", "",
             "| term | beta | SE | SE (clustered by draw) | odds ratio [95 %, clustered] |",
             "|---|---|---|---|---|"]
    for name, b, s, c, sep in zip(result.names, result.beta, result.se, result.se_cluster,
                                  result.separated()):
        if sep:
            lines.append(f"| {name} | not estimable (separation: IRLS stopped at {b:+.1f},"
                         f" SE {s:.0f}) | - | - | - |")
            continue
        ratio = (f"{math.exp(b):.2f} [{math.exp(b - 1.96 * c):.2f}, "
                 f"{math.exp(b + 1.96 * c):.2f}]") if name != "intercept" else "-"
        lines.append(f"| {name} | {b:+.2f} | {s:.2f} | {c:.2f} | {ratio} |")
    lines += [f"| {name} | aliased (no arm separates it from the terms above) | - | - | - |"
              for name in result.aliased]
    return "\n".join(lines)


def main(directory: Path = typer.Argument(..., help="A directory of campaign directories."),
         interactions: int = typer.Option(1, help="Highest order of factor products (1: "
                                                  "main effects only)."),
         controller: str = typer.Option("rigidity")) -> None:
    """Print the fit as a Markdown table."""
    print(markdown(fit(load_runs(directory, controller), interactions)))


if __name__ == "__main__":
    typer.run(main)
