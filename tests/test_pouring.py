"""The pouring protocol (paper §V-B): the result classifier on hand-made FSAs, the 25 datasets, and a
reduced protocol run end to end (simulate -> MCAP -> ingest -> init gmm -> correct -> select -> classify)."""

from __future__ import annotations

import json

import pytest

from itmcd_cli.experiments import pouring
from itmcd_cli.experiments.pouring import CORRECT, INCORRECT, PARTIAL, Graph, classify, is_correct, merged

# the original FSA: START -> 0 -> 1 -> 2
ORIG = Graph.make([0, 1, 2], [(0, 1), (1, 2)], [0])
GOOD = [3, 4, 0, 1, 2]  # a chain of new nodes 3 -> 4 leading into the original chain


def _update(seqs):
    return merged(ORIG, seqs)


def test_correct_chain_of_new_nodes():
    seqs = [GOOD] * 4
    up = _update(seqs)
    assert up == Graph.make([0, 1, 2, 3, 4], [(0, 1), (1, 2), (3, 4), (4, 0)], [0, 3])
    assert classify(ORIG, up, seqs) == (CORRECT, None)
    # a single new node entering the chain after its first node is also a chain "into it"
    assert classify(ORIG, _update([[3, 1, 2]] * 2), [[3, 1, 2]] * 2)[0] == CORRECT


def test_partial_when_one_sequence_spoils_it():
    bad = [3, 1, 4, 0, 1, 2]  # confusion: an old node inside the new chain (edges 3->1, 1->4)
    seqs = [GOOD, GOOD, bad, GOOD]
    up = _update(seqs)
    assert not is_correct(ORIG, up)
    assert classify(ORIG, up, seqs) == (PARTIAL, 2)


@pytest.mark.parametrize("seqs", [
    [[3, 0, 3, 0, 1, 2]] * 2,                     # loop between a new and an old node, in two sequences
    [[3, 4, 3, 4, 0, 1, 2]] * 2,                  # loop among new nodes (repetition)
    [[0, 1, 2, 0, 1, 2]] * 3,                     # no new node: old chain repeated (edge 2 -> 0)
    [[3, 4, 0, 1, 2], [5, 4, 0, 1, 2]] * 2,       # two new start nodes: not one chain
    [[3, 0, 2]] * 2,                              # a new edge between original nodes (0 -> 2)
])
def test_incorrect(seqs):
    up = _update(seqs)
    assert classify(ORIG, up, seqs) == (INCORRECT, None)


def test_no_update_is_incorrect():
    assert classify(ORIG, ORIG, []) == (INCORRECT, None)


def test_original_must_be_kept():
    # a node of the original missing from the update
    up = Graph.make([0, 1, 3], [(0, 1), (3, 0)], [0, 3])
    assert not is_correct(ORIG, up)
    # START moved from the original start node to another original node
    up = Graph.make([0, 1, 2, 3], [(0, 1), (1, 2), (3, 0)], [1, 3])
    assert not is_correct(ORIG, up)


def test_a_chain_may_enter_every_start_node_of_the_original():
    orig = Graph.make([0, 1, 2], [(0, 1), (1, 2)], [0, 1])  # the original is entered at 0 or at 1
    seqs = [[3, 0, 1, 2], [3, 1, 2]]
    assert classify(orig, merged(orig, seqs), seqs) == (CORRECT, None)
    # into two nodes of which one is no start node of the original: one demo enters the chain late
    assert classify(ORIG, _update(seqs), seqs)[0] == PARTIAL
    # the end's children are start nodes, but a new node has an old parent
    seqs = [[3, 0, 1, 2], [3, 1, 2, 3]]
    assert not is_correct(orig, merged(orig, seqs))


def test_loopy_original_kept_is_fine():
    orig = Graph.make([0, 1], [(0, 1), (1, 0)], [0])
    seqs = [[2, 0, 1, 0, 1]] * 2
    assert classify(orig, merged(orig, seqs), seqs)[0] == CORRECT


def test_em_drops_reports_only_real_drops():
    entries = {"a": {"em": {"objective_trace": [-10.0, -5.0, -5.0, -4.0]}},
               "b": {"em": {"objective_trace": [-10.0, -5.0, -7.5, -4.0, -4.5]}},
               "c": {"em": {"objective_trace": [-1e6, -1e6 - 0.5]}}}  # within 1e-6 relative: not a drop
    assert pouring.em_drops(entries) == {"b": 2.5}


def test_25_datasets():
    ds = pouring.datasets()
    assert len(ds) == 25 and len({nm for nm, _, _ in ds}) == 25
    for nm, ini, cor in ds:
        assert len(ini) == 4 and len(cor) == 4
        assert nm == f"i{(set(range(5)) - set(ini)).pop()}-c{(set(range(5)) - set(cor)).pop()}"


def test_reduced_protocol(tmp_path):
    """2 datasets of shortened demos, through MCAP recordings, ingest, init, correct and select; results written."""
    from itmcd_cli import api

    work = tmp_path / "work"
    recs = pouring.make_demo_sets(work, n=5, seed=3, max_samples=45)
    assert len(recs.initial) == 5 and len(recs.corrective) == 5
    assert (work / "recordings" / "corrective" / "closed_000.mcap").exists()
    ini = api.read_demoset(pouring.demo_set(recs, "initial", list(range(5)), tmp_path / "ini"))
    cor = api.read_demoset(pouring.demo_set(recs, "corrective", list(range(5)), tmp_path / "cor"))
    for a, b in zip(ini.demos, cor.demos, strict=True):
        assert a.steps < b.steps
    opts = pouring.Options(max_new=1, components=4, seed=0)
    records = pouring.run(recs, opts, work, jobs=1, only=["i0-c0", "i0-c1"])
    assert sorted(r["dataset"] for r in records) == ["i0-c0", "i0-c1"]
    for r in records:
        assert r["class"] in pouring.CLASSES
        assert len(r["corrective"]) == 4
    # every stage wrote its files (the pipeline, not library internals)
    d = work / "datasets" / "i0-c1"
    for f in ("initial/manifest.yaml", "model/model.yaml", "candidates/manifest.yaml", "select/report.json"):
        assert (d / f).exists(), f
    assert json.loads((d / "select" / "report.json").read_text())["selected"] == records[1]["selected"]
    doc = pouring.write_results(tmp_path / "results", records, opts, runtime_s=1.0)
    saved = json.loads((tmp_path / "results" / "pouring.json").read_text())
    assert saved["datasets"] == 2 and saved["correct"] + saved["partial"] + saved["incorrect"] == 2
    assert {r["dataset"] for r in doc["per_dataset"]} == {"i0-c0", "i0-c1"}
    # every rule's counts add up to the datasets, and the run's own rule counts as the run does
    assert set(saved["by_rule"]) == {f"{c}/{p}" for c in ("aic", "bic", "mixed") for p in ("paper", "refit", "laplace")}
    assert all(sum(c.values()) == 2 for c in saved["by_rule"].values())
    own = f"{saved['options']['criterion']}/{saved['options']['penalty']}"
    assert own == "mixed/refit" and saved["options"]["preset"] == "recommended"  # the default preset
    assert saved["by_rule"][own] == {c: saved[c] for c in pouring.CLASSES}
    d = tmp_path / "results" / "pouring" / "i0-c0"
    assert (d / "selected.dot").exists() and (d / "class").read_text().strip() == records[0]["class"]
    assert "merge_sequences" in json.loads((d / "sequences.json").read_text())


def test_heldout_leaves_each_initial_demo_out_in_turn(tmp_path):
    import numpy as np

    from itmcd_cli.io.demoset import read_demoset
    from itmcd_cli.learn.init_gmm import init_gmm
    from itmcd_cli.model import starhmm

    recs = pouring.make_demo_sets(tmp_path / "work", n=5, seed=3, max_samples=30)
    rep = pouring.heldout(recs, {"tol": 1e-3}, tmp_path / "work", components=3, keep=[0, 1, 2])
    assert len(rep["per_split"]["heldout"]) == 3 and rep["hyper"] == {"tol": 1e-3}
    # split 1: the model of demos 0 and 2 scores demo 1 (computed here with the library, not the runner)
    from itmcd_cli import api

    hyper = {**api.PRESETS["recommended"].hyper, "tol": 1e-3}  # the runner's hyper on top of the default preset
    three = read_demoset(pouring.demo_set(recs, "initial", [0, 1, 2], tmp_path / "three"))
    two = read_demoset(pouring.demo_set(recs, "initial", [0, 2], tmp_path / "two"))
    base, _, _ = init_gmm(two, "initial", rng=np.random.default_rng(0), components=3, hyper=hyper)
    steps = starhmm.prepare(base, [three.demos[1]], scoring=True)  # a score: with the policies where scored
    (_, lp), = starhmm.viterbi(base.nodes, starhmm.fsa_structure(base), steps)
    np.testing.assert_allclose(rep["per_split"]["heldout"][1], lp / steps[0].N, rtol=1e-9)
    assert rep["heldout"] == np.mean(rep["per_split"]["heldout"])
