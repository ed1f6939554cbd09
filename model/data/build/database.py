"""The database keyframes of a test scene: a dominating set of the scene's keyframe graph (spec 6, 11.7).

Every keyframe is then in the database or has a database neighbour, so every query that has a match in
the scene has one in the database, while near-duplicates are left out.

Graphs: "positive" (the paper) joins i and j when either is a positive of the other; "nonnegative" (the
authors' default) when either is not a negative of the other (the authors add edge i-j for every
j outside negatives(i) to an undirected graph). Unlike the authors' code, every keyframe is
a node, also one with no edge: such a frame can only be dominated by itself, so it joins the database,
where it is a distractor for other queries, as in a real map.
"""

from __future__ import annotations

from collections.abc import Sequence

import networkx as nx

from model.data.build.errors import BuildError


def keyframe_graph(
    positives: Sequence[Sequence[int]], negatives: Sequence[Sequence[int]], graph: str = "positive"
) -> nx.Graph:
    """The undirected graph on frames 0..K-1 (positives[i], negatives[i]: index lists of frame i)."""
    count = len(positives)
    g = nx.Graph()
    g.add_nodes_from(range(count))
    if graph == "positive":
        for i, js in enumerate(positives):
            g.add_edges_from((i, j) for j in js if j != i)
    elif graph == "nonnegative":
        negative = [set(js) for js in negatives]
        for i in range(count):
            g.add_edges_from(
                (i, j) for j in range(i + 1, count) if j not in negative[i] or i not in negative[j]
            )
    else:
        raise BuildError(f"database graph must be 'positive' or 'nonnegative', got {graph!r}")
    return g


def database_frames(
    positives: Sequence[Sequence[int]], negatives: Sequence[Sequence[int]], graph: str = "positive"
) -> list[int]:
    """Sorted frame indices of a dominating set (networkx's greedy one) of the chosen keyframe graph."""
    g = keyframe_graph(positives, negatives, graph)
    if g.number_of_nodes() == 0:
        return []
    return sorted(int(node) for node in nx.dominating_set(g))
