"""User-defined init: which goal states each node's initiation classifier learns from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from itmcd_cli import api
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.learn import init_user as iu
from itmcd_cli.model import classifiers

TASKS = Path(__file__).resolve().parents[1] / "data" / "blocksort" / "tasks"


@pytest.fixture(scope="module")
def red_green(tmp_path_factory):
    """Two red and two green block-sorting demos, ingested."""
    root = tmp_path_factory.mktemp("initu")
    recs = [api.simulate("blocksort", c, n=2, seed=7 + i, out=root / c) for i, c in enumerate(("red", "green"))]
    api.ingest(sorted(p for r in recs for p in r.glob("*.mcap")), mapping=recs[0] / "mapping.yaml",
               out=root / "demos")
    return read_demoset(root / "demos")


def _grasp_ends(ds) -> dict[str, list[np.ndarray]]:
    """The state each demo's grasp segment ends in (its goal), keyed by the sort that followed it."""
    names = list(ds.label_names)
    out: dict[str, list[np.ndarray]] = {}
    for d in ds.demos:
        lab = [names[i] for i in d.labels]
        b = max(t for t, x in enumerate(lab[:-1]) if x == "grasp")
        out.setdefault(lab[b + 1], []).append(d.states[b + 1])
    return out


def _positives(monkeypatch, ds, followed: bool):
    """(positive sets of every ``fit_pu`` call of one user init of RG, in call order: term, init per node;
    the model)."""
    seen = []
    fit_pu = classifiers.fit_pu

    def spy(pos, unl, **kw):
        seen.append(np.asarray(pos))
        return fit_pu(pos, unl, **kw)

    monkeypatch.setattr(classifiers, "fit_pu", spy)
    spec = iu.read_task(TASKS / "RG.yaml")
    model, _, _ = iu.init_user(ds, spec, "RG", rng=np.random.default_rng(0), refine=False,
                               hyper={"initiation_followed": followed})
    return seen, model


@pytest.mark.parametrize("followed", [True, False])
def test_initiation_positives_are_the_parent_goals_this_node_followed(monkeypatch, red_green, followed):
    seen, model = _positives(monkeypatch, red_green, followed)
    phi = model.features.phi
    ends = _grasp_ends(red_green)
    every = np.vstack([phi(np.array(v)) for v in ends.values()])
    names = [nd.name for nd in model.nodes]
    for sort in ("sort_red", "sort_green"):
        init_pos = seen[2 * names.index(sort) + 1]  # fit_pu: termination first, then initiation
        want = phi(np.array(ends[sort])) if followed else every
        assert sorted(map(tuple, init_pos.round(12))) == sorted(map(tuple, want.round(12)))


def test_followed_positives_choose_the_sort_of_the_block_colour(monkeypatch, red_green):
    """At each grasp goal, grasp's normalised initiation over its children prefers the sort the demo did."""
    _, model = _positives(monkeypatch, red_green, True)
    idx = {nd.name: i for i, nd in enumerate(model.nodes)}
    W = np.array([nd.init for nd in model.nodes])
    for sort, states in _grasp_ends(red_green).items():
        other = "sort_green" if sort == "sort_red" else "sort_red"
        z = model.features.phi(np.array(states)) @ W.T
        sig = 1 / (1 + np.exp(-z))
        assert np.all(sig[:, idx[sort]] > sig[:, idx[other]]), (sort, sig[:, [idx[sort], idx[other]]])


def test_the_choice_among_children_ignores_what_the_hand_overs_do_not_tell_apart():
    """Two children of node 0 (1: red blocks, 2: others), 4 hand-overs each; the features are the bias, the
    colour (1 or 0, +-0.05) and the block's x, which the 8 hand-overs do not tell apart (drawn alike for both),
    but in which the priors (the positive-unlabeled fits) carry a chance preference (child 1 to the right).
    The colour is the one feature chosen (:func:`choice_features`); on x the children share their mean weight,
    so a red block goes to child 1 and another to child 2 wherever it lies (centring on each child's own prior,
    as before, sent far-left red blocks to child 2)."""
    from itmcd_cli.model.task import Dynamics, Node

    K = 3
    rng = np.random.default_rng(4)
    dyn = Dynamics(np.eye(1), np.zeros((1, 1)), np.eye(1))
    prior = np.array([[0.0, 0.0, 0.0], [-1.0, 1.0, 1.2], [0.0, -1.0, -1.2]])
    nodes = [Node(i, f"n{i}", prior[i], np.zeros(3), dyn) for i in range(K)]
    allowed = np.zeros((K + 1, K), bool)
    allowed[np.arange(K), np.arange(K)] = True
    allowed[0, [1, 2]] = allowed[K, 0] = True
    red = np.repeat([1.0, 0.0], 4)
    Phi = np.column_stack([np.ones(8), red + rng.normal(0, 0.05, 8), rng.uniform(-1, 1, 8)])
    enter = np.eye(K)[np.where(red > 0, 1, 2)]
    rows = np.eye(K + 1)[np.zeros(8, int)]
    assert iu.choice_features(Phi, np.argmax(enter, axis=1)).tolist() == [True, True, False]
    Wt = np.array([nd.init for nd in iu.handover_initiations(nodes, allowed, (Phi, enter, rows), l2=1.0)])
    assert Wt[1, 2] == Wt[2, 2] == 0.0
    x = np.linspace(-3, 3, 61)
    for colour, child in ((1.0, 1), (0.0, 2)):
        logit = np.column_stack([np.ones_like(x), np.full_like(x, colour), x]) @ Wt.T
        assert np.all(np.argmax(logit[:, 1:], axis=1) + 1 == child), colour


def test_handover_initiations_learn_the_choice_among_children():
    """A parent (0) with two children (1, 2) and a chain node (3, the only child of 2): the hand-overs say
    child 1 follows where x > 0, child 2 where x < 0, which the priors (the positive-unlabeled fits, here
    indifferent) do not. Only the children move; each then wins where the labels put it, and the fit is the
    prior-centred M-step optimum."""
    from itmcd_cli.model.task import Dynamics, Node

    K, d = 4, 2
    dyn = Dynamics(np.eye(1), np.zeros((1, 1)), np.eye(1))
    prior = np.array([[0.3, 0.1], [1.0, 0.0], [1.0, 0.0], [-0.5, 0.2]])
    nodes = [Node(i, f"n{i}", prior[i], np.zeros(d), dyn) for i in range(K)]
    allowed = np.zeros((K + 1, K), bool)
    allowed[np.arange(K), np.arange(K)] = True
    allowed[0, [1, 2]] = allowed[1, 3] = allowed[2, 3] = allowed[K, 0] = True
    x = np.linspace(-2, 2, 40)
    Phi = np.column_stack([np.ones_like(x), x])
    enter = np.eye(K)[np.where(x > 0, 1, 2)]
    rows = np.eye(K + 1)[np.zeros(len(x), int)]
    out = iu.handover_initiations(nodes, allowed, (Phi, enter, rows), l2=1.0)
    moved = [i for i in range(K) if not np.array_equal(out[i].init, nodes[i].init)]
    assert moved == [1, 2]
    Wt = np.array([nd.init for nd in out])
    s = 1 / (1 + np.exp(-(Phi @ Wt.T)))
    assert np.all((s[:, 1] > s[:, 2]) == (x > 0))
    _, g = classifiers.initiation_objective(Wt, Phi, enter, rows, allowed.astype(float), 1.0,
                                            np.array([False, True, True, False]), prior)
    assert np.abs(g).max() < 1e-5
