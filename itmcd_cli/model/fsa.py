"""The FSA graph: nodes (primitive ids), directed edges, and a virtual START whose children start.

Pure functions over ids; :func:`graph` gives the networkx view (networkx is imported there: scoring a
model needs only :func:`etas`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import networkx as nx

START = "START"


def graph(node_ids: Iterable[int], edges: Iterable[tuple[int, int]], start: Iterable[int]) -> nx.DiGraph:
    """A DiGraph over the node ids plus ``START`` with an edge to every start node."""
    import networkx as nx

    g = nx.DiGraph()
    g.add_node(START)
    g.add_nodes_from(int(i) for i in node_ids)
    g.add_edges_from((int(a), int(b)) for a, b in edges if a != b)
    g.add_edges_from((START, int(s)) for s in start)
    return g


def parents(g: nx.DiGraph, i: int) -> list:
    """Parents of node ``i`` (``START`` included for a start node)."""
    return sorted(g.predecessors(i), key=str)


def children(g: nx.DiGraph, i) -> list[int]:
    """Children of node ``i`` (or of ``START``), self excluded."""
    return sorted(j for j in g.successors(i) if j != i)


def etas(node_ids: Iterable[int], edges: Iterable[tuple[int, int]], start: Iterable[int]) -> dict[int, int]:
    """eta_i = |parent(i)| + 1(|children(i)| >= 1) (eq. 13) of each node, START counted as a parent of the
    start nodes; parents and children as :func:`parents` and :func:`children` give them (self edges and
    repeats left out)."""
    ids = [int(i) for i in node_ids]
    pars: dict[int, set] = {i: set() for i in ids}
    has_child = dict.fromkeys(ids, False)
    for a, b in edges:
        a, b = int(a), int(b)
        if a != b:
            pars.setdefault(b, set()).add(a)
            has_child[a] = True
    for s in start:
        pars.setdefault(int(s), set()).add(START)
    return {i: len(pars[i]) + int(has_child[i]) for i in ids}


def allowed_fsa(node_ids: Sequence[int], edges, start) -> np.ndarray:
    """T(i) = {i} ∪ children(i) as a mask ``(kappa + 1, kappa)``; the last row is START's children."""
    index = {int(n): k for k, n in enumerate(node_ids)}
    kappa = len(index)
    mask = np.zeros((kappa + 1, kappa), dtype=bool)
    mask[np.arange(kappa), np.arange(kappa)] = True
    for a, b in edges:
        mask[index[int(a)], index[int(b)]] = True
    for s in start:
        mask[kappa, index[int(s)]] = True
    return mask


def runs(seq: Iterable[int]) -> list[tuple[int, int, int]]:
    """The runs of equal consecutive values: ``(value, start, stop)``; ``1,1,2 -> (1,0,2), (2,2,3)``."""
    arr = np.asarray(seq if isinstance(seq, np.ndarray) else list(seq))
    if arr.size == 0:
        return []
    arr = arr.astype(np.int64)
    cuts = np.r_[0, np.flatnonzero(arr[1:] != arr[:-1]) + 1, arr.size]
    return [(int(arr[a]), int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def collapse(seq: Iterable[int]) -> list[int]:
    """Remove repeats: ``1,2,2,2,3,3 -> 1,2,3``."""
    return [x for x, _, _ in runs(seq)]


def merge(
    node_ids: Sequence[int], edges, start, sequences: Iterable[Sequence[int]]
) -> tuple[list[int], list[tuple[int, int]], list[int]]:
    """Merge phase sequences into an FSA (paper §IV-C, after Konidaris et al.).

    Each sequence is collapsed; its first element becomes a child of START, each consecutive pair an
    edge, and indices not yet in the FSA become nodes (``2,7,4`` with 7 new: node 7 with parent 2 and
    child 4). Returns sorted ``(node_ids, edges, start)``.
    """
    nodes = {int(n) for n in node_ids}
    new_edges = {(int(a), int(b)) for a, b in edges}
    new_start = {int(s) for s in start}
    for seq in sequences:
        c = collapse(seq)
        if not c:
            continue
        nodes.update(c)
        new_start.add(c[0])
        new_edges.update(zip(c[:-1], c[1:], strict=False))
    return sorted(nodes), sorted(new_edges), sorted(new_start)
