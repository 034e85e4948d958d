"""The yaw tree (formation/yaw_tree.py) and the NMPC's yaw-agreement residual it feeds."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np

from agent.nmpc_model import STATE_SIZE, yaw_agreement_residual_symbolic
from formation.quaternion import quat_from_euler
from formation.spec import load_formation, resolve_formation
from formation.yaw_tree import yaw_tree_parents

SHIPPED = ("fig4-3", "fig4-4", "fig4-5", "square", "pyramid", "triangle", "vertical3", "tetra4")


def _is_spanning_tree(ids: list[int], parents: dict[int, int]) -> bool:
    """n - 1 links, and every agent reaches the root by following parents (no cycle)."""
    if len(parents) != len(ids) - 1:
        return False
    for agent in ids:
        seen = {agent}
        while agent in parents:
            agent = parents[agent]
            if agent in seen:
                return False
            seen.add(agent)
        if agent != min(ids):
            return False
    return True


def test_every_shipped_graph_gets_a_spanning_tree_of_its_own_edges():
    for name in SHIPPED:
        spec = load_formation(resolve_formation(name))
        edges = set(spec.edge_ids())
        parents = yaw_tree_parents(spec.ids, edges)
        assert _is_spanning_tree(list(spec.ids), parents), name
        for child, parent in parents.items():
            assert (child, parent) in edges or (parent, child) in edges, (name, child, parent)


def test_tree_prefers_mutual_edges_and_ignores_edge_order():
    # ring 0-1-2-3-4 mutual, plus one-way chords 0->2 and 3->1 (fig4-5's pattern)
    ring = [(i, (i + 1) % 5) for i in range(5)] + [((i + 1) % 5, i) for i in range(5)]
    edges = ring + [(0, 2), (3, 1)]
    parents = yaw_tree_parents(range(5), edges)
    for child, parent in parents.items():
        assert (child, parent) in edges and (parent, child) in edges   # mutual only
    rng = np.random.default_rng(0)
    for _ in range(5):
        shuffled = [edges[k] for k in rng.permutation(len(edges))]
        assert yaw_tree_parents([4, 2, 0, 3, 1], shuffled) == parents


def test_disconnected_graph_gets_one_tree_per_component():
    parents = yaw_tree_parents([0, 1, 2, 3], [(0, 1), (2, 3), (3, 2)])
    assert parents == {1: 0, 3: 2}


def test_agreement_residual_is_flat_at_the_target_and_smooth_across_pi():
    x, a = ca.SX.sym("x", STATE_SIZE), ca.SX.sym("a", 2)
    w, rate, t = ca.SX.sym("w"), ca.SX.sym("rate"), ca.SX.sym("t")
    r = yaw_agreement_residual_symbolic(x, a, w, rate, t)
    f = ca.Function("r", [x, a, w, rate, t], [r, ca.jacobian(r, x)])
    for yaw, offset, yaw_rate, time in itertools.product(
            (0.3, math.pi - 0.01, -math.pi + 0.01), (-3.1, 0.2), (0.0, 0.5), (0.0, 0.7)):
        state = np.zeros(STATE_SIZE)
        state[:4] = quat_from_euler(0.0, 0.0, yaw)   # level: l = 1
        target = yaw - yaw_rate * time   # offset + rate t = yaw: on target
        value, _ = f(state, [target, 1.0], 4.0, yaw_rate, time)
        assert np.allclose(np.asarray(value), 0.0, atol=1e-5)
        value, jac = f(state, [offset, 1.0], 4.0, yaw_rate, time)
        off = math.atan2(math.sin(offset + yaw_rate * time - yaw),
                         math.cos(offset + yaw_rate * time - yaw))
        # sqrt(w) (1 - cos e) = 4 * 2 sin^2(e / 2)
        assert abs(float(value) - 8.0 * math.sin(off / 2.0) ** 2) < 1e-5
        # finite differences of the Jacobian with respect to the quaternion
        h = 1e-6
        for k in range(4):
            bumped = state.copy()
            bumped[k] += h
            numeric = (np.asarray(f(bumped, [offset, 1.0], 4.0, yaw_rate, time)[0])
                       - np.asarray(value)) / h
            assert np.allclose(numeric.ravel(), np.asarray(jac)[:, k], atol=1e-4)
        inactive, _ = f(state, [offset, 0.0], 4.0, yaw_rate, time)
        assert np.allclose(np.asarray(inactive), 0.0)
    for pitch in np.radians([60.0, 85.0, 89.9, 90.0]):   # bounded gradient at any attitude
        state = np.zeros(STATE_SIZE)
        state[:4] = quat_from_euler(0.0, pitch, 0.3)
        _, jac = f(state, [2.0, 1.0], 1.0, 0.0, 0.0)
        assert np.all(np.isfinite(np.asarray(jac))) and np.abs(np.asarray(jac)).max() < 10.0


def test_agreement_gain_fades_with_tilt():
    from agent.core import YAW_AGREEMENT_TILTS_DEG, yaw_agreement_gain
    full, off = YAW_AGREEMENT_TILTS_DEG
    assert yaw_agreement_gain(quat_from_euler(0.0, 0.0, 2.0)) == 1.0
    assert yaw_agreement_gain(quat_from_euler(math.radians(full - 1), 0.0, 0.5)) == 1.0
    middle = yaw_agreement_gain(quat_from_euler(0.0, math.radians((full + off) / 2), 0.5))
    assert 0.0 < middle < 1.0
    assert yaw_agreement_gain(quat_from_euler(0.0, math.radians(off + 1), -1.0)) == 0.0
    assert yaw_agreement_gain(quat_from_euler(math.pi, 0.0, 0.0)) == 0.0   # upside down
