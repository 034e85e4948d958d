"""A spanning tree of a formation's graph, along which agents agree on their relative yaws.

A ring of n >= 5 agents can settle in a twisted state: the relative-yaw errors of its edges
add up to 2 pi, a local minimum of any cost built from the edges alone (docs/math.md item 19).
A tree has no cycle, so agreeing on relative yaws along one cannot twist. Each agent pulls its
yaw toward parent's yaw minus the desired relative yaw; the root pulls toward nothing.

The tree prefers mutual edges (both directions measured): their relative yaw comes from the
two bearings, free of the agents' yaw-estimate biases (agent/relative_yaw.py). Every agent
computes the same tree from the same edge list.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def yaw_tree_parents(ids: Sequence[int], edges: Iterable[tuple[int, int]]) -> dict[int, int]:
    """{agent: parent} of a spanning forest rooted at each component's smallest id.

    Mutual edges are taken first, then one-way edges, each group in sorted order (Kruskal
    with unit weights), so the result depends only on the graph.
    """
    directed = {(int(i), int(j)) for i, j in edges if i != j}
    undirected = {tuple(sorted(e)) for e in directed}
    mutual = sorted(e for e in undirected if (e[1], e[0]) in directed and e in directed)
    one_way = sorted(e for e in undirected if e not in set(mutual))
    root = {int(i): int(i) for i in ids}

    def find(a: int) -> int:
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    links: dict[int, list[int]] = {int(i): [] for i in ids}
    for a, b in mutual + one_way:
        if a not in root or b not in root:
            continue
        ra, rb = find(a), find(b)
        if ra != rb:
            root[max(ra, rb)] = min(ra, rb)
            links[a].append(b)
            links[b].append(a)
    parents: dict[int, int] = {}
    seen: set[int] = set()
    for start in sorted(links):
        if start in seen:
            continue
        seen.add(start)
        frontier = [start]
        while frontier:
            node = frontier.pop(0)
            for child in sorted(links[node]):
                if child not in seen:
                    seen.add(child)
                    parents[child] = node
                    frontier.append(child)
    return parents
