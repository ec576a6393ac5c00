"""The FSA: collapse, merge (DESIGN §5, the paper's two examples), parents/children/eta with START, T(i) mask."""

from __future__ import annotations

import numpy as np
import pytest

from itmcd_cli.model.fsa import START, allowed_fsa, children, collapse, etas, graph, merge, parents


def test_collapse_paper_example():
    assert collapse([1, 2, 2, 2, 3, 3]) == [1, 2, 3]


def test_collapse_edge_cases():
    assert collapse([]) == []
    assert collapse([4]) == [4]
    assert collapse([5, 5, 5]) == [5]
    # a revisit is not a repeat: only consecutive duplicates go
    assert collapse([1, 1, 2, 1, 1]) == [1, 2, 1]
    assert collapse(np.array([0, 0, 1])) == [0, 1]


def test_merge_new_node_between_existing():
    # existing chain 1 -> 2 -> 3 -> 4, start 1; corrective sequence 2,7,4 with 7 new
    nodes, edges, start = merge([1, 2, 3, 4], [(1, 2), (2, 3), (3, 4)], [1], [[2, 2, 7, 7, 7, 4]])
    assert nodes == [1, 2, 3, 4, 7]
    # node 7 has parent 2 and child 4; the old edges stay
    assert edges == [(1, 2), (2, 3), (2, 7), (3, 4), (7, 4)]
    # the first element of the sequence becomes a child of START
    assert start == [1, 2]
    g = graph(nodes, edges, start)
    assert parents(g, 7) == [2]
    assert children(g, 7) == [4]


def test_merge_several_sequences_and_empty():
    nodes, edges, start = merge([0], [], [0], [[0, 0, 5], [], [6, 6, 0]])
    assert nodes == [0, 5, 6]
    assert edges == [(0, 5), (6, 0)]
    assert start == [0, 6]


def test_merge_is_pure():
    edges = [(1, 2)]
    start = [1]
    merge([1, 2], edges, start, [[2, 3]])
    assert edges == [(1, 2)] and start == [1]


def test_parents_children_eta_with_start():
    # START -> 0, START -> 3; 0 -> 1, 0 -> 2, 3 -> 2; a self edge 1 -> 1 is not a parent or child
    g = graph([0, 1, 2, 3], [(0, 1), (0, 2), (3, 2), (1, 1)], [0, 3])
    assert START in g
    assert parents(g, 0) == [START]
    assert parents(g, 2) == [0, 3]
    assert parents(g, 1) == [0]
    assert children(g, 0) == [1, 2]
    assert children(g, 1) == []
    assert children(g, START) == [0, 3]
    # eta_i = |parents| + 1(has children)
    assert etas([0, 1, 2, 3], [(0, 1), (0, 2), (3, 2), (1, 1)], [0, 3]) == {0: 1 + 1, 1: 1 + 0, 2: 2 + 0, 3: 1 + 1}


def test_eta_loop_counts_back_edge_parent():
    g = graph([0, 1, 2], [(0, 1), (1, 2), (2, 0)], [0])
    assert set(parents(g, 0)) == {2, START} and len(parents(g, 0)) == 2
    assert etas([0, 1, 2], [(0, 1), (1, 2), (2, 0)], [0]) == {0: 2 + 1, 1: 1 + 1, 2: 1 + 1}


@pytest.mark.parametrize("seed", range(20))
def test_etas_count_the_graphs_parents_and_children(seed):
    """etas (no graph) = |parents(g, i)| + 1(children(g, i)) on random FSAs with self edges, repeated edges
    and repeated start nodes."""
    rng = np.random.default_rng(seed)
    ids = sorted(rng.choice(50, size=int(rng.integers(1, 8)), replace=False).tolist())
    edges = [tuple(int(x) for x in rng.choice(ids, 2)) for _ in range(int(rng.integers(0, 15)))]
    start = [int(x) for x in rng.choice(ids, int(rng.integers(1, 4)))]
    g = graph(ids, edges, start)
    assert etas(ids, edges, start) == {i: len(parents(g, i)) + int(len(children(g, i)) >= 1) for i in ids}


def test_allowed_fsa_mask():
    # node ids need not be 0..k-1: ids 10, 20, 30 are phases 0, 1, 2
    mask = allowed_fsa([10, 20, 30], [(10, 20), (20, 30), (30, 10)], [20])
    expected = np.array([
        [1, 1, 0],  # 10: itself, 20
        [0, 1, 1],  # 20: itself, 30
        [1, 0, 1],  # 30: itself, 10
        [0, 1, 0],  # START: 20
    ], dtype=bool)
    assert mask.dtype == bool
    np.testing.assert_array_equal(mask, expected)


def test_allowed_fsa_two_starts_no_edges():
    mask = allowed_fsa([0, 1], [], [0, 1])
    np.testing.assert_array_equal(mask, np.array([[1, 0], [0, 1], [1, 1]], dtype=bool))
