"""`init --method gmm` (paper §IV-E-2): a GMM over (s, a) segments demos sampled from a known STARHMM.

The known chain is :func:`itmcd_cli.model.sample.example_chain` (right -> up -> left on a 2-D point); its
demos end when `left` terminates. Expectations come from that model, never from a run.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.demoset import write_demoset
from itmcd_cli.io.files import output_dir
from itmcd_cli.io.model_file import read_model
from itmcd_cli.learn.init_gmm import init_gmm, parse_components, per_step_nodes, smooth_labels, unroll
from itmcd_cli.model import starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo

CHAIN = example_chain()


@pytest.fixture(scope="module")
def chain_demos():
    st = starhmm.fsa_structure(CHAIN)
    rng = np.random.default_rng(7)
    demos, truth = [], []
    for i in range(5):
        s, a, ph = sample_demo(CHAIN, st, np.array([0.0, 0.0]), 300, rng, stop_at=2)
        demos.append(Demo(f"d{i}", np.arange(len(s)) * 0.05, s, a))
        truth.append(ph)
    return DemoSet(CHAIN.state_names, CHAIN.action_names, 20.0, tuple(demos)), truth


def _check_recovery(model, ds, truth):
    # structure: exactly the chain p0 -> p1 -> p2 from START
    assert model.kappa == 3
    assert set(model.edges) == {(0, 1), (1, 2)}
    assert model.start == (0,)
    paths = per_step_nodes(model, ds.demos)
    acc = np.mean(np.concatenate([p == t for p, t in zip(paths, truth, strict=True)]))
    assert acc >= 0.95, f"segmentation accuracy {acc:.3f}"
    assert model.gmm is not None


@pytest.mark.parametrize("components", [3, "auto"])
def test_recovers_known_chain(chain_demos, components):
    ds, truth = chain_demos
    model, _, summary = init_gmm(ds, "g", rng=np.random.default_rng(0), components=components)
    _check_recovery(model, ds, truth)
    assert summary["nodes"] == 3


def test_forward_structure_recovers_known_chain(chain_demos):
    ds, truth = chain_demos
    model, _, _ = init_gmm(ds, "g", rng=np.random.default_rng(0), components=3, structure="forward", unrolled=True)
    _check_recovery(model, ds, truth)
    with pytest.raises(ItmcdError):
        init_gmm(ds, "g", rng=np.random.default_rng(0), components=3, structure="sideways")


def test_unroll_splits_repeated_components():
    labs, comp = unroll([np.array([0, 0, 1, 1, 0, 0]), np.array([0, 1, 1, 0])])
    assert labs[0].tolist() == [0, 0, 1, 1, 2, 2] and labs[1].tolist() == [0, 1, 1, 2]
    assert comp.tolist() == [0, 1, 0]


def test_seeded(chain_demos):
    ds, _ = chain_demos
    a, _, _ = init_gmm(ds, "g", rng=np.random.default_rng(3), components=3)
    b, _, _ = init_gmm(ds, "g", rng=np.random.default_rng(3), components=3)
    for x, y in zip(a.nodes, b.nodes, strict=True):
        assert np.array_equal(x.dynamics.A, y.dynamics.A) and np.array_equal(x.init, y.init)
    assert np.array_equal(a.gmm.means, b.gmm.means)


def test_over_segmenting_gmm_still_gives_a_loop_free_fsa(chain_demos):
    """6 components for 3 phases: the demos never revisit a phase, so the merged FSA has no loop."""
    ds, _ = chain_demos
    model, _, _ = init_gmm(ds, "g", rng=np.random.default_rng(0), components=6)
    import networkx as nx

    from itmcd_cli.model.fsa import graph

    g = graph([nd.id for nd in model.nodes], model.edges, model.start)
    assert nx.is_directed_acyclic_graph(g)


def test_smooth_labels_absorbs_short_runs():
    lab = np.array([0] * 10 + [1] * 2 + [0] * 3 + [2] * 10)
    logp = np.zeros((len(lab), 3))
    logp[10:12, 2] = 1.0  # the short run of 1 fits component 2 better than 0 ...
    logp[10:12, 0] = 0.5
    out = smooth_labels(lab, logp, min_steps=3)
    # the run of 1 (length 2) goes first: neighbours are 0 and 0 -> 0; then 0-run of 15 is long enough
    assert out.tolist() == [0] * 15 + [2] * 10
    # a short run between 0 and 2 joins the neighbour whose component explains it better
    lab2 = np.array([0] * 10 + [1] * 2 + [2] * 10)
    out2 = smooth_labels(lab2, logp[: len(lab2)], min_steps=3)
    assert out2.tolist() == [0] * 10 + [2] * 12
    # min_steps 1 leaves everything alone
    assert smooth_labels(lab, logp, 1).tolist() == lab.tolist()


def test_parse_components():
    assert parse_components("auto") == "auto"
    assert parse_components("4") == 4
    for bad in ("0", "x", "-2"):
        with pytest.raises(ItmcdError):
            parse_components(bad)


def test_cli_init_gmm(chain_demos, tmp_path):
    ds, truth = chain_demos
    with output_dir(tmp_path / "demos") as tmp:
        write_demoset(tmp, ds)
    out = tmp_path / "model"
    # the paper's settings: the recommended preset's 1 s minimum phase is longer than this chain's 0.5 s
    # "up" phase (measured: it merges it away, 2 nodes), a limit of the default noted in docs/choices.md
    cmd = [sys.executable, "-m", "itmcd_cli", "init", "--method", "gmm", "--demos", str(tmp_path / "demos"),
           "--components", "3", "--preset", "paper", "--name", "G", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    model = read_model(out / "model.yaml")
    assert model.name == "G" and model.gmm is not None
    _check_recovery(model, ds, truth)
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2 and "already exists" in r.stderr
    bad = cmd[:-4] + ["--components", "zero", "--name", "G", "--out", str(tmp_path / "m2"), "--force"]
    r = subprocess.run(bad, capture_output=True, text=True)
    assert r.returncode == 2 and "--components" in r.stderr


def test_cli_init_gmm_keeps_hyper_parameters(chain_demos, tmp_path):
    ds, _ = chain_demos
    with output_dir(tmp_path / "demos") as tmp:
        write_demoset(tmp, ds)
    base = [sys.executable, "-m", "itmcd_cli", "init", "--method", "gmm", "--demos", str(tmp_path / "demos"),
            "--components", "3", "--name", "G"]
    hyper = {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50}
    r = subprocess.run(base + ["--out", str(tmp_path / "m"), "--hyper", json.dumps(hyper)], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    stored = read_model(tmp_path / "m" / "model.yaml").hyper
    assert {k: stored[k] for k in hyper} == hyper
    r = subprocess.run(base + ["--out", str(tmp_path / "m2"), "--hyper", '{"ridge_typo": 1}'],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "ridge_typo" in r.stderr and not (tmp_path / "m2").exists()


# ---------------------------------------------------------------- components "auto": widening, edge warning


def _push_set(op="alice", n=3, seed=1):
    from itmcd_cli.sim import reach

    eps = reach.generate(op, n, seed)
    return DemoSet(reach.STATE_NAMES, reach.ACTION_NAMES, 10.0,
                   tuple(Demo(e.id, e.t, e.states, e.actions) for e in eps))


def test_auto_widens_the_range_and_warns_at_its_edge(monkeypatch):
    """A choice at the range's upper end widens it (doubling, up to AUTO_MAX_COMPONENTS); a final choice
    still at an end of the range searched is warned about. On 3-phase pushing demos BIC wants more than 3."""
    from itmcd_cli.learn import init_gmm as G

    ds = _push_set()
    monkeypatch.setattr(G, "AUTO_COMPONENTS", range(2, 4))
    monkeypatch.setattr(G, "AUTO_MAX_COMPONENTS", 3)
    _, notes, summary = init_gmm(ds, "g", rng=np.random.default_rng(0), components="auto")
    assert summary["components"] == 3 and summary["components_range"] == [2, 3]
    assert any("edge of the range searched (2..3)" in n for n in notes)
    monkeypatch.setattr(G, "AUTO_MAX_COMPONENTS", 24)
    _, notes, summary = init_gmm(ds, "g", rng=np.random.default_rng(0), components="auto")
    lo, hi = summary["components_range"]
    assert lo == 2 and hi > 3                                  # widened
    assert 3 < summary["components"] < hi or any("edge" in n for n in notes)


def test_auto_warns_at_the_lower_edge():
    """Step pairs (s, a) from one Gaussian: BIC's best count (1) is below the range, 2 is its edge."""
    rng = np.random.default_rng(5)
    demos = [Demo(f"w{i}", np.arange(80) * 0.1, rng.normal(0.0, 1.0, (80, 2)), rng.normal(0.0, 1.0, (80, 2)))
             for i in range(3)]
    ds = DemoSet(("x", "y"), ("vx", "vy"), 10.0, tuple(demos))
    _, notes, summary = init_gmm(ds, "g", rng=np.random.default_rng(0), components="auto")
    assert summary["components"] == 2
    assert any("edge of the range searched (2..12)" in n for n in notes)


# ---------------------------------------------------------------- merging segment types (merge_primitives)


def _linear_steps(rng, T, A, B, noise):
    """One demo of s' = A s + B a + noise: Steps with (T, n) arrays."""
    n, m = B.shape
    s = np.zeros((T + 1, n))
    a = rng.normal(0.0, 1.0, (T, m))
    for t in range(T):
        s[t + 1] = A @ s[t] + B @ a[t] + rng.normal(0.0, noise, n)
    return starhmm.Steps(s[:-1], a, s[1:], np.ones((T, 1)))


def test_merge_gains_merge_types_of_one_dynamics_and_keep_different_ones():
    """Types 0 and 1 are pieces of one linear-Gaussian law, type 2 another law: only (0, 1) gains. Type 3
    follows the first law again but after type 2, so merging it with 0 or 1 would make the demo use that
    primitive twice: such pairs are not considered, whatever their fit."""
    from itmcd_cli.learn.init_gmm import merge_gains

    rng = np.random.default_rng(0)
    A = np.array([[0.9, 0.1], [0.0, 0.95]])
    B1, B2 = np.array([[1.0], [0.0]]), np.array([[0.0], [-1.0]])
    hyper = {**starhmm.DEFAULT_HYPER, "ridge": 0.01}
    law1, law2 = _linear_steps(rng, 60, A, B1, 0.01), _linear_steps(rng, 60, A, B2, 0.01)

    def demo(*pieces):
        return [starhmm.Steps(*(np.vstack([getattr(p, f)[sl] for p, sl in pieces]) for f in ("S", "A", "S1")),
                              np.ones((120, 1)))]

    steps = demo((law1, slice(0, 60)), (law2, slice(0, 60)))
    scales = starhmm.Scales.of(steps, hyper)
    gains = merge_gains([np.array([0] * 30 + [1] * 30 + [2] * 60)], steps, scales, hyper)
    assert [(a, b) for _, a, b in gains] == [(0, 1)]
    # the same steps with the first law's second half after the other law's: merging 3 with 0 would be a revisit
    steps2 = demo((law1, slice(0, 30)), (law2, slice(0, 60)), (law1, slice(30, 60)))
    assert merge_gains([np.array([0] * 30 + [2] * 60 + [3] * 30)], steps2, scales, hyper) == []


def _push_init(op: str, seed: int, merge: bool = True, structure: str = "all"):
    from itmcd_cli import api

    ds = _push_set(op, 4, 1000 * seed + 1)
    hyper = {**api.get_preset(None).hyper, "merge_primitives": merge}
    return init_gmm(ds, "g", rng=np.random.default_rng(seed), components="auto", hyper=hyper, structure=structure)


@pytest.mark.parametrize("op, seed", [("alice", 0), ("bob", 1), ("carol", 2)])
def test_auto_with_merging_finds_the_three_phases_of_the_push_task(op, seed):
    """4 demos of reach -> push -> retract by each operator: the GMM cuts them into 8-10 pieces, merging by
    BIC leaves 3 nodes. Fitted left to right, they are one per phase (the most used node of each labelled
    phase, in order); EM with every transition may re-use the reach node for the retract (carol, seed 2)."""
    from itmcd_cli.sim import reach

    _, _, summary = _push_init(op, seed)
    assert summary["segment_types"] > 3 and summary["merges"]
    assert summary["nodes"] == 3
    model, _, summary = _push_init(op, seed, structure="forward")
    assert summary["nodes"] == 3 and model.kappa == 3
    eps = reach.generate(op, 4, 1000 * seed + 1)
    paths = per_step_nodes(model, [Demo(e.id, e.t, e.states, e.actions) for e in eps])
    lab = np.concatenate([np.array(e.labels[:-1]) for e in eps])
    node = np.concatenate(paths)
    main = [int(np.bincount(node[lab == phase], minlength=3).argmax()) for phase in ("reach", "push", "retract")]
    assert main == [0, 1, 2]


def test_without_merging_auto_over_segments_the_push_task():
    _, _, summary = _push_init("alice", 0, merge=False)
    assert summary["merges"] == [] and summary["nodes"] > 3


def test_cli_merges_primitives_when_asked(tmp_path):
    """`itmcd init --method gmm --hyper merge_primitives=true` on push demos: the model records the setting and
    the output line says how many segment types merging left."""
    with output_dir(tmp_path / "demos") as tmp:
        write_demoset(tmp, _push_set("alice", 4, 1))
    cmd = [sys.executable, "-m", "itmcd_cli", "init", "--method", "gmm", "--demos", str(tmp_path / "demos"),
           "--name", "G", "--out", str(tmp_path / "m"), "--hyper", "merge_primitives=true"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "3 after merging primitives, 3 nodes in the FSA" in r.stdout
    assert read_model(tmp_path / "m" / "model.yaml").hyper["merge_primitives"] is True
