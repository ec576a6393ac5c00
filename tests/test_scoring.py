"""k by eqs. 12-13 pinned by hand, AIC and BIC formulas, +inf for a model that cannot explain a demo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itmcd_cli.model.sample import example_chain
from itmcd_cli.model.task import Dynamics, Features, Model, Node, n_params
from itmcd_cli.select.scoring import DemoScore, ModelScore, aic, bic


def make_model(n: int, m: int, ids, edges, start, offset_on=()) -> Model:
    """A model with n states, m actions; nodes in ``offset_on`` carry an offset c."""
    d = n + 1
    nodes = tuple(
        Node(i, f"p{i}", np.zeros(d), np.zeros(d),
             Dynamics(np.eye(n), np.zeros((n, m)), np.eye(n), np.zeros(n) if i in offset_on else None))
        for i in ids)
    return Model("M", tuple(f"s{j}" for j in range(n)), tuple(f"a{j}" for j in range(m)),
                 Features(np.zeros(n), np.ones(n)), nodes, tuple(edges), tuple(start))


# n = 3 states, m = 1 action throughout: d = 4, |w_init| = |w_term| = 4,
# |A| = 9, |B| = 3, |Sigma| = 3*4/2 = 6, |c| = 3; dynamics per node = 9 + 3 + 6 = 18.


def test_k_chain():
    # START -> 0 -> 1 -> 2
    # eta_0 = |{START}| + 1 = 2, eta_1 = |{0}| + 1 = 2, eta_2 = |{1}| + 0 = 1; sum eta = 5
    # k = 5 * (4 + 4) + 3 * 18 = 40 + 54 = 94
    model = make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2)], [0])
    assert n_params(model) == 94


def test_k_chain_with_offset():
    # as above, plus |c| = 3 on node 1 only: 94 + 3 = 97; on all three: 94 + 9 = 103
    assert n_params(make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2)], [0], offset_on=(1,))) == 97
    assert n_params(make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2)], [0], offset_on=(0, 1, 2))) == 103


def test_k_branch_two_starts():
    # START -> 0, START -> 3; 0 -> 1, 0 -> 2, 3 -> 2
    # eta_0 = |{START}| + 1 = 2, eta_1 = |{0}| + 0 = 1, eta_2 = |{0, 3}| + 0 = 2, eta_3 = |{START}| + 1 = 2
    # sum eta = 7; k = 7 * 8 + 4 * 18 = 56 + 72 = 128
    model = make_model(3, 1, [0, 1, 2, 3], [(0, 1), (0, 2), (3, 2)], [0, 3])
    assert n_params(model) == 128
    # with c on nodes 2 and 3: + 2 * 3 = 134
    assert n_params(make_model(3, 1, [0, 1, 2, 3], [(0, 1), (0, 2), (3, 2)], [0, 3], offset_on=(2, 3))) == 134


def test_k_loop():
    # START -> 0 -> 1 -> 2 -> 0
    # eta_0 = |{START, 2}| + 1 = 3, eta_1 = |{0}| + 1 = 2, eta_2 = |{1}| + 1 = 2; sum eta = 7
    # k = 7 * 8 + 3 * 18 = 56 + 54 = 110; with c on node 0: 113
    assert n_params(make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2), (2, 0)], [0])) == 110
    assert n_params(make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2), (2, 0)], [0], offset_on=(0,))) == 113


def test_k_example_chain():
    # n = 2, m = 2: d = 3; dynamics 4 + 4 + 3 = 11 per node; eta = 2, 2, 1 (sum 5)
    # k = 5 * (3 + 3) + 3 * 11 = 30 + 33 = 63 (policies are not counted)
    assert n_params(example_chain()) == 63


def test_aic_bic_formulas():
    assert aic(-10.5, 7) == pytest.approx(2 * 7 + 21.0)
    assert aic(3.25, 2) == pytest.approx(4 - 6.5)
    assert bic(-10.5, 7, 100) == pytest.approx(7 * math.log(100) + 21.0)
    assert bic(0.0, 3, 1) == pytest.approx(0.0)


def test_aic_bic_infinite_when_loglik_minus_inf():
    assert aic(-math.inf, 5) == math.inf
    assert bic(-math.inf, 5, 10) == math.inf
    assert aic(float("nan"), 5) == math.inf


def test_model_score_text_prints_inf():
    sc = ModelScore("M", 4, [DemoScore("a", -1.0, -2.0, [0, 0, 1]), DemoScore("b", -math.inf, -math.inf, [0])])
    assert sc.n_steps == 4
    assert sc.viterbi_loglik == -math.inf
    text = sc.to_text()
    row_b = next(line for line in text.splitlines() if line.startswith("b "))
    assert row_b.split()[4] == "inf"
    total = next(line for line in text.splitlines() if line.startswith("total"))
    assert total.split()[-1] == "inf"
    row_a = next(line for line in text.splitlines() if line.startswith("a "))
    assert float(row_a.split()[4]) == pytest.approx(2 * 4 + 4.0)
    assert "0×2 1×1" in row_a


def test_score_names_the_nodes_in_the_path():
    sc = ModelScore("M", 4, [DemoScore("a", -1.0, -2.0, [0, 0, 1])], {0: "reach", 1: "push"})
    assert "reach×2 push×1" in sc.to_text()
    seg = sc.to_json()["demos"][0]["segments"]
    assert seg == [{"node": 0, "name": "reach", "transitions": 2}, {"node": 1, "name": "push", "transitions": 1}]


def test_label_agreement_against_hand_values():
    from itmcd_cli.select.scoring import label_agreement

    names = ("grasp", "sort", "return")
    # labels:  g g g g s s s s r r   (indices 0 0 0 0 1 1 1 1 2 2), -1 for the last (unused) sample
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, -1])
    # path: node 7 for 5 steps, node 3 for 3, node 9 for 2: one step of "sort" given to node 7
    path = [7, 7, 7, 7, 7, 3, 3, 3, 9, 9]
    ag = label_agreement(path, labels, names)
    assert ag.matching == {3: "sort", 7: "grasp", 9: "return"}
    assert ag.accuracy == pytest.approx(9 / 10)
    assert ag.boundary_errors == [1, 0]  # label changes at 4 (node change at 5) and 8 (node change at 8)
    # two nodes share one label: the best one-to-one matching leaves one of them unmatched
    ag2 = label_agreement([1, 1, 2, 2, 2, 2, 2, 2, 2, 2], labels, names)
    assert ag2.matching == {1: "grasp", 2: "sort"}
    assert ag2.accuracy == pytest.approx(6 / 10)
    assert ag2.boundary_errors == [2, 6]
    # no labelled step
    assert label_agreement([0, 0], np.array([-1, -1, -1]), names) is None
