"""`select`: hand-computed AIC / BIC on one-node models, `inf` handling, report.json keys, ties,
and bad input (a candidates folder from another model, an existing --out).

A one-node model with no edges has a trivial Viterbi path (the node throughout) and M_t = 1, Init = 1,
so its log-likelihood is exactly the sum of the Gaussian log-densities of its dynamics (computed
here with scipy), and k = eta (|w_init| + |w_term|) + |A| + |B| + |Sigma| with eta = 1 (START only).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_helpers import itmcd, listing, one_error_line, refuses_existing_out, write_set
from scipy.stats import multivariate_normal

from itmcd_cli.io.model_file import write_model
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo
from itmcd_cli.model.starhmm import fsa_structure
from itmcd_cli.model.task import Dynamics, Features, Model, Node, Policy, node_params
from itmcd_cli.select import scoring, selection

N, M = 2, 2
K_ONE_NODE = 1 * (3 + 3) + N * N + N * M + N * (N + 1) // 2  # eta = 1; d = 3: 6 + 4 + 4 + 3 = 17


def one_node(name: str, B: np.ndarray, Sigma: np.ndarray) -> Model:
    nd = Node(0, "only", np.array([0.3, -0.2, 0.1]), np.array([-1.0, 0.5, 0.0]),
              Dynamics(np.eye(N), B, Sigma), Policy(np.zeros((M, N)), np.zeros(M), np.eye(M)))
    return Model(name, ("x", "y"), ("vx", "vy"), Features(np.array([0.1, -0.1]), np.array([2.0, 3.0])), (nd,),
                 (), (0,))


def hand_loglik(states: np.ndarray, actions: np.ndarray, B: np.ndarray, Sigma: np.ndarray) -> float:
    mean = states[:-1] + actions[:-1] @ B.T
    return float(sum(multivariate_normal(mean=mu, cov=Sigma).logpdf(s1) for mu, s1 in zip(mean, states[1:],
                                                                                          strict=True)))


def make_demos(rng, lengths=(30, 45)) -> DemoSet:
    """Random walks s' = s + a + noise (sd 0.02) with a ~ N(0, 0.1^2)."""
    demos = []
    for i, T in enumerate(lengths):
        a = rng.normal(0, 0.1, (T, M))
        s = np.zeros((T, N))
        for t in range(T - 1):
            s[t + 1] = s[t] + a[t] + rng.normal(0, 0.02, N)
        demos.append(Demo(f"d{i}", np.arange(T) * 0.1, s, a))
    return DemoSet(("x", "y"), ("vx", "vy"), 10.0, tuple(demos))


pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

B_GOOD, S_GOOD = np.eye(2), 0.02**2 * np.eye(2)
B_HALF, S_WIDE = 0.5 * np.eye(2), np.array([[0.05**2, 0.0005], [0.0005, 0.04**2]])
B_WRONG, S_RIGID = 1e8 * np.eye(2), 1e-300 * np.eye(2)  # deterministic and wrong: L underflows to exactly 0


@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    root = tmp_path_factory.mktemp("select")
    ds = make_demos(np.random.default_rng(3))
    demos = write_set(root / "demos", ds)
    specs = {"good": (B_GOOD, S_GOOD), "half": (B_HALF, S_WIDE), "rigid": (B_WRONG, S_RIGID)}
    paths = {}
    for name, (B, S) in specs.items():
        paths[name] = root / f"{name}.yaml"
        write_model(paths[name], one_node(name, B, S))
    ll = {name: {d.id: hand_loglik(d.states, d.actions, B, S) for d in ds.demos} for name, (B, S) in specs.items()}
    steps = sum(d.steps - 1 for d in ds.demos)
    return {"root": root, "demos": demos, "ds": ds, "paths": paths, "ll": ll, "steps": steps}


def _select(hand, out: Path, *extra):
    p = hand["paths"]
    return itmcd("select", "--model", p["good"], "--model", p["half"], "--model", p["rigid"], "--demos",
                 hand["demos"], "--out", out, *extra, cwd=hand["root"])


def test_rigid_model_cannot_explain_the_demos(hand):
    # the independent computation agrees that L = 0 for `rigid` and is finite for the others
    assert all(v == -math.inf for v in hand["ll"]["rigid"].values())
    assert all(math.isfinite(v) for name in ("good", "half") for v in hand["ll"][name].values())


@pytest.mark.parametrize("criterion", ["aic", "bic", "mixed"])
def test_select_reproduces_hand_computed_scores(hand, criterion):
    out = hand["root"] / f"sel-{criterion}"
    r = _select(hand, out, "--criterion", criterion)
    assert r.returncode == 0, r.stderr

    def crit(ll: float, steps: int) -> float:
        if ll == -math.inf:
            return math.inf
        # hand-made models learned nothing from these demos: mixed is AIC
        pen = K_ONE_NODE * math.log(steps) if criterion == "bic" else 2 * K_ONE_NODE
        return pen - 2 * ll

    report = json.loads((out / "report.json").read_text())
    assert {"criterion", "selected", "models"} <= set(report)  # DESIGN §2's fields (more may be added)
    assert report["criterion"] == criterion
    assert [m["name"] for m in report["models"]] == ["good", "half", "rigid"]
    for m in report["models"]:
        assert set(m) == {"name", "k", "loglik", "score"}
        assert m["k"] == K_ONE_NODE
        total = sum(hand["ll"][m["name"]].values())
        if math.isfinite(total):
            assert m["loglik"] == pytest.approx(total, rel=1e-9, abs=1e-6)
            assert m["score"] == pytest.approx(crit(total, hand["steps"]), rel=1e-9, abs=1e-6)
        else:
            assert m["loglik"] == -math.inf and m["score"] == math.inf
    want = min(("good", "half"), key=lambda n: crit(sum(hand["ll"][n].values()), hand["steps"]))
    assert want == "good"  # the generating dynamics, with 17 parameters each: it must win
    assert report["selected"] == want

    rows = list(csv.DictReader((out / "scores.csv").open()))
    assert len(rows) == 3 * 2
    for row in rows:
        ll = hand["ll"][row["model"]][row["demo"]]
        steps = next(d.steps - 1 for d in hand["ds"].demos if d.id == row["demo"])
        assert int(row["k"]) == K_ONE_NODE
        if math.isfinite(ll):
            assert float(row["loglik"]) == pytest.approx(ll, rel=1e-9, abs=1e-6)
            assert float(row["score"]) == pytest.approx(crit(ll, steps), rel=1e-9, abs=1e-6)
        else:
            assert float(row["loglik"]) == -math.inf and row["score"] == "inf"

    # the printed decision carries the margin to the runner-up
    gap = crit(sum(hand["ll"]["half"].values()), hand["steps"]) - crit(sum(hand["ll"]["good"].values()),
                                                                       hand["steps"])
    assert f"selected: good ({criterion.upper()} margin {gap:.2f} over half)" in r.stdout
    # and the report keeps the decision's diagnostics: runner-up, margin, whether it is a near tie
    assert report["runner_up"] == "half" and report["margin"] == pytest.approx(gap, rel=1e-9)
    assert report["lower_is_better"] is True and report["near_tie"] == (gap < selection.NEAR_TIE)
    assert set(report["changes"]) == {"good", "half", "rigid"}  # no `no-update` base: sizes only


def test_mixed_criterion_prices_learned_parameters_at_log_steps():
    # k = 100 of which 30 in new nodes; two nodes of 20 refitted with shares 0.25 and 1 (k_refit 25); 50 + 70 steps
    shares = ((20, 0.25), (20, 1.0))
    t = selection.Table(["m"], ["a", "b"], {"m": 100}, {"m": {"a": -5.0, "b": 2.0}}, {"a": 50, "b": 70},
                        {"m": 25.0}, {"m": 30}, {"m": shares})
    refit = 20 * math.log(4 / 3)  # precision grown by 1 / (1 - 0.25); the node learned here alone: ln(#steps)
    assert t.score("m", "mixed") == pytest.approx(2 * 70 + 30 * math.log(120) + refit + 20 * math.log(120) + 6.0,
                                                  rel=1e-12)
    assert t.score("m", "mixed", "a") == pytest.approx(2 * 70 + 30 * math.log(50) + refit + 20 * math.log(50) + 10.0,
                                                       rel=1e-12)
    assert scoring.refit_price(((10, 0.999999),), 50) == pytest.approx(10 * math.log(50), rel=1e-12)  # the cap
    # a table from a scores.csv written before the shares: the refitted share at ln(#steps)
    old = dataclasses.replace(t, refit_shares=None)
    assert old.score("m", "mixed") == pytest.approx(2 * 70 + 55 * math.log(120) + 6.0, rel=1e-12)
    assert t.score("m", "aic") == pytest.approx(2 * 125 + 6.0, rel=1e-12)
    assert t.score("m", "bic") == pytest.approx(125 * math.log(120) + 6.0, rel=1e-12)
    # under the paper's penalty only the new nodes count as learned
    paper = selection.Table(t.models, t.demos, t.k, t.loglik, t.steps, None, t.k_new)
    assert paper.score("m", "mixed") == pytest.approx(2 * 70 + 30 * math.log(120) + 6.0, rel=1e-12)
    inf = selection.Table(["m"], ["a"], {"m": 1}, {"m": {"a": -math.inf}}, {"a": 5}, None, {"m": 1})
    assert inf.score("m", "mixed") == math.inf


def test_refit_shares_are_the_refitted_nodes_parameters_and_shares():
    m = example_chain()
    k = node_params(m)
    ids = [nd.id for nd in m.nodes][:2]
    m = m.with_(refit={"demos": {"path": "c", "sha256": "ab"}, "share": {ids[1]: 1.0, ids[0]: 0.25}})
    assert scoring.refit_shares(m, "ab") == ((k[ids[0]], 0.25), (k[ids[1]], 1.0))
    assert scoring.refit_shares(m, "cd") == ()  # not the corrective demos: nothing refitted on them
    assert scoring.refit_params(m, "ab") == pytest.approx(0.25 * k[ids[0]] + k[ids[1]], rel=1e-12)


def test_scores_csv_reads_back_into_the_same_table(tmp_path):
    t = selection.Table(["no-update", "add1"], ["a", "b"], {"no-update": 40, "add1": 71},
                        {"no-update": {"a": -5.25, "b": -math.inf}, "add1": {"a": 1 / 3, "b": 2.0}},
                        {"a": 50, "b": 70}, {"no-update": 0.0, "add1": 12.5}, {"no-update": 0, "add1": 31},
                        {"no-update": (), "add1": ((40, 1 / 3), (31, 0.0))})
    for table in (t, dataclasses.replace(t, refit_shares=None)):  # and a table without the shares
        (tmp_path / "scores.csv").write_text(selection.scores_csv(table, "mixed"))
        back = selection.read_scores_csv(tmp_path / "scores.csv")
        assert back == table
        for c in selection.CRITERIA:
            assert back.decision(c) == table.decision(c)


def test_scores_md_shows_inf_and_never_bolds_it(hand):
    out = hand["root"] / "sel-md"
    r = _select(hand, out, "--criterion", "aic")
    assert r.returncode == 0, r.stderr
    md = (out / "scores.md").read_text()
    table = md.split("\n\n")[0].splitlines()  # the AIC table comes first
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert header == ["AIC", "good", "half", "rigid"]
    body = {row.strip("|").split("|")[0].strip(): [c.strip() for c in row.strip("|").split("|")[1:]]
            for row in table[2:]}
    assert set(body) == {"k", "d0", "d1", "all demos"}
    for demo in ("d0", "d1", "all demos"):
        good, half, rigid = body[demo]
        assert rigid == "inf"
        assert good.startswith("**") and not half.startswith("**")
    assert r.stdout.startswith(table[0])
    assert json.loads((out / "report.json").read_text())["selected"] != "rigid"
    sel = yaml.safe_load((out / "selected" / "model.yaml").read_text())
    assert sel["name"] == "good"


def test_all_but_one_model_infinite_still_selects_the_finite_one():
    ds = make_demos(np.random.default_rng(5), lengths=(20,))
    models = [one_node("a-rigid", B_WRONG, S_RIGID), one_node("z-good", B_GOOD, S_GOOD)]
    table = selection.score_table(models, ds, "demos")
    assert table.score("a-rigid", "aic") == math.inf
    assert table.decision("aic")[0] == "z-good"
    assert selection.report(table, "aic")["selected"] == "z-good"


def test_exact_tie_goes_to_no_update():
    # an edge-only candidate whose merged FSA and parameters equal the base is the same model:
    # equal score and k must not select it over `no-update` by the alphabet
    ds = make_demos(np.random.default_rng(6), lengths=(25,))
    base = one_node("x", B_GOOD, S_GOOD)
    table = selection.score_table([base.with_(name="no-update"), base.with_(name="edge")], ds, "demos")
    assert table.score("edge", "aic") == table.score("no-update", "aic")
    assert table.decision("aic")[0] == "no-update"


# ---------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def cands(tmp_path_factory):
    """A real `correct` output (K = 0) on data sampled from a two-node chain."""
    root = tmp_path_factory.mktemp("cands")
    full = example_chain()
    two = full.with_(name="two", nodes=full.nodes[:2], edges=((0, 1),), start=(0,))
    rng = np.random.default_rng(1)

    def sample(count, prefix):
        demos = []
        for i in range(count):
            s, a, _ = sample_demo(two, fsa_structure(two), np.zeros(2), 300, rng, stop_at=1)
            demos.append(Demo(f"{prefix}{i}", np.arange(len(s)) * 0.05, s, a))
        return DemoSet(two.state_names, two.action_names, 20.0, tuple(demos))

    write_model(root / "model.yaml", two)
    prior, corr = write_set(root / "prior", sample(2, "p")), write_set(root / "corr", sample(1, "c"))
    r = itmcd("correct", "--model", root / "model.yaml", "--prior", prior, "--corrective", corr, "--max-new", 0,
              "--quiet", "--out", root / "cands", cwd=root)
    assert r.returncode == 0, r.stderr
    return {"root": root, "cands": root / "cands", "corr": corr}


def test_candidates_from_another_model(cands, tmp_path):
    import shutil

    folder = tmp_path / "cands"
    shutil.copytree(cands["cands"], folder)
    r = itmcd("select", "--candidates", folder, "--demos", cands["corr"], "--out", tmp_path / "ok")
    assert r.returncode == 0, r.stderr  # untampered: fine
    target = folder / "mod" / "model.yaml"
    doc = yaml.safe_load(target.read_text())
    doc["provenance"]["base_model"]["sha256"] = "0" * 64
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    before = listing(tmp_path)
    r = itmcd("select", "--candidates", folder, "--demos", cands["corr"], "--out", tmp_path / "sel")
    one_error_line(r, str(target), "$.provenance.base_model")
    assert listing(tmp_path) == before


def test_select_existing_out_without_force(cands, tmp_path):
    out = tmp_path / "sel"
    refuses_existing_out(tmp_path, out, lambda o: itmcd("select", "--candidates", cands["cands"], "--demos",
                                                        cands["corr"], "--out", o))
    r = itmcd("select", "--candidates", cands["cands"], "--demos", cands["corr"], "--out", out, "--force")
    assert r.returncode == 0, r.stderr
    assert not (out / "keep.txt").exists() and (out / "report.json").exists()


def test_select_demos_with_other_names(cands, tmp_path):
    ds = DemoSet(("x", "z"), ("vx", "vy"), 20.0, (Demo("c0", np.arange(5) * 0.05, np.zeros((5, 2)),
                                                       np.zeros((5, 2))),))
    demos = write_set(tmp_path / "renamed", ds)
    before = listing(tmp_path)
    r = itmcd("select", "--candidates", cands["cands"], "--demos", demos, "--out", tmp_path / "sel")
    one_error_line(r, str(demos / "manifest.yaml"), "$.state_names")
    assert listing(tmp_path) == before


def test_describe_names_what_a_candidate_changed():
    base = Model("no-update", ("s0", "s1"), ("a0",), Features(np.zeros(2), np.ones(2)),
                 tuple(Node(i, nm, np.zeros(3), np.zeros(3), Dynamics(np.eye(2), np.zeros((2, 1)), np.eye(2)))
                       for i, nm in ((0, "grasp"), (1, "sort_red"), (2, "return"))), ((0, 1), (1, 2)), (0,))
    new = Node(3, "new_1", np.zeros(3), np.zeros(3), Dynamics(np.eye(2), np.zeros((2, 1)), np.eye(2)))
    cand = base.with_(name="edge+add1", nodes=(*base.nodes, new), edges=((0, 1), (1, 2), (3, 0), (0, 2)),
                      start=(3,), refit={"demos": {}, "share": {1: 0.25, 0: 0.0}, "new": [3]})
    text = selection.describe(cand, base)
    assert "adds node new_1 (START → new_1 → grasp)" in text
    assert "adds edge grasp → return" in text
    assert "drops edge START → grasp" in text
    assert "refits sort_red 25%" in text and "grasp 0%" not in text
    assert selection.describe(base, base) == "no change"
    same = cand.with_(name="add1")
    assert selection.identical_fsas([base, cand, same]) == [["edge+add1", "add1"]]


def test_near_tie_is_flagged_in_the_decision():
    table = selection.Table(["a", "b"], ["d"], {"a": 10, "b": 10}, {"a": {"d": -97.0}, "b": {"d": -100.0}},
                            {"d": 50})
    lines = selection.decision_lines(table, "aic")
    assert lines[0].startswith("scores: lower is better")
    assert "selected: a (AIC margin 6.00 over b)" in lines
    assert any(line.startswith("  near tie: margin 6.00 < 10") for line in lines)
    far = selection.Table(["a", "b"], ["d"], {"a": 10, "b": 10}, {"a": {"d": -80.0}, "b": {"d": -100.0}},
                          {"d": 50})
    assert not any("near tie" in line for line in selection.decision_lines(far, "aic"))
