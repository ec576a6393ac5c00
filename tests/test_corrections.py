"""`correct`: the 4K+3 candidates and their T / free masks (DESIGN §5), known-STARHMM scenarios,
fixed parameters staying bit-identical, identical results for --jobs 1 / 2 / --dask local, bad input.

Scenario data are sampled from the known chain of :func:`itmcd_cli.model.sample.example_chain`
(right -> up -> left on a 2-D point). Expectations are written from the design, never from a run.
"""

from __future__ import annotations

import subprocess
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_helpers import itmcd, listing, one_error_line, refuses_existing_out, write_set

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.model_file import write_model
from itmcd_cli.learn import corrections
from itmcd_cli.model import fsa, starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo
from itmcd_cli.model.task import Dynamics, Features, Model, Node
from itmcd_cli.select import scoring, selection

FULL = example_chain()
RIGHT, UP, LEFT = (nd.id for nd in FULL.nodes)  # 0, 1, 2
TWO = FULL.with_(name="two", nodes=FULL.nodes[:2], edges=((RIGHT, UP),), start=(RIGHT,))
# the same right and left primitives, but right -> left directly (no up in between)
RL = FULL.with_(name="rl", nodes=(FULL.nodes[0], FULL.nodes[2]), edges=((RIGHT, LEFT),), start=(RIGHT,))


# ---------------------------------------------------------------- helpers


def sample_set(model: Model, count: int, stop_node: int, prefix: str, rng, y0: float = 0.0) -> DemoSet:
    """``count`` demos of ``model`` from (0, y0), each ending when node id ``stop_node`` terminates."""
    st = starhmm.fsa_structure(model)
    stop = model.index()[stop_node]
    demos = []
    for i in range(count):
        s, a, phases = sample_demo(model, st, np.array([0.0, y0]), 300, rng, stop_at=stop)
        ids = np.array([nd.id for nd in model.nodes])[phases]
        demos.append(Demo(f"{prefix}{i:02d}", np.arange(len(s)) * 0.05, s, a, source={"phases": _collapse(ids)}))
    return DemoSet(model.state_names, model.action_names, 20.0, tuple(demos))


def _collapse(seq) -> list[int]:
    out: list[int] = []
    for x in seq:
        if not out or out[-1] != int(x):
            out.append(int(x))
    return out


def small_model(ids, edges, start, n: int = 2, m: int = 1) -> Model:
    d = n + 1
    nodes = tuple(Node(i, f"p{i}", np.zeros(d), np.zeros(d), Dynamics(np.eye(n), np.zeros((n, m)), np.eye(n)))
                  for i in ids)
    return Model("small", tuple(f"s{j}" for j in range(n)), tuple(f"a{j}" for j in range(m)),
                 Features(np.zeros(n), np.ones(n)), nodes, tuple(edges), tuple(start))


def run_correct(base: Model, prior: DemoSet, corr: DemoSet, K: int):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res, _ = corrections.correct(base, prior, corr, K, seed=0, jobs=1)
    models = [base.with_(name=corrections.NO_UPDATE)] + [m for m, _ in res]
    table = selection.score_table(models, corr, "corrective")
    return res, models, table


def margins(table: selection.Table, chosen: str) -> str:
    """For failure messages: every model's AIC."""
    return ", ".join(f"{m}={table.score(m, 'aic'):.2f}" for m in table.ranking("aic")) + f" (wanted {chosen})"


# ---------------------------------------------------------------- the candidate set


NAMES_K1 = ["edge", "mod", "mod+edge", "add1", "edge+add1", "mod+add1", "mod+edge+add1"]
NAMES_K3 = NAMES_K1 + ["add2", "edge+add2", "mod+add2", "mod+edge+add2",
                       "add3", "edge+add3", "mod+add3", "mod+edge+add3"]


@pytest.mark.parametrize("K, count", [(0, 3), (1, 7), (2, 11), (3, 15)])
def test_candidate_count_and_names(K, count):
    cands = corrections.candidates(K)
    assert len(cands) == count == (4 * K + 3)
    # fewest new nodes first; the names of the first `count` of the K = 3 list
    assert [c.name for c in cands] == NAMES_K3[:count]
    flags = {(c.node_mod, c.edge_add, c.n_new) for c in cands}
    assert len(flags) == count
    assert (False, False, 0) not in flags
    assert flags == {(mod, edge, k) for mod in (False, True) for edge in (False, True) for k in range(K + 1)} - {
        (False, False, 0)}


def test_negative_max_new_is_an_error():
    with pytest.raises(ItmcdError, match="--max-new"):
        corrections.candidates(-1)


def expected_allowed(ids, edges, start, cand) -> np.ndarray:
    """DESIGN §5 cell by cell, by phase name; rows = existing, new, START; cols = existing, new."""
    phases = [("old", i) for i in ids] + [("new", q) for q in range(cand.n_new)]
    rows = phases + [("START", None)]
    out = np.zeros((len(rows), len(phases)), bool)
    for r, (rk, ri) in enumerate(rows):
        for c, (ck, ci) in enumerate(phases):
            if rk == ck and ri == ci:
                ok = True                                   # {i} ∪ ...
            elif ck == "new":
                ok = True                                   # every node and START reach the new nodes
            elif rk == "new":
                ok = True                                   # new nodes reach every node
            elif rk == "START":
                ok = ci in start or cand.edge_add           # starts, or all starts when edges are added
            else:
                ok = (ri, ci) in edges or cand.edge_add     # children, or all edges among existing nodes
            out[r, c] = ok
    return out


FSAS = {
    "chain": ([3, 5, 9], [(3, 5), (5, 9)], [3]),
    "branch-two-starts": ([0, 1, 2, 7], [(0, 1), (0, 2), (7, 2)], [0, 7]),
}


@pytest.mark.parametrize("fsa_name", sorted(FSAS))
@pytest.mark.parametrize("K", [0, 1, 2, 3])
def test_candidate_masks(fsa_name, K):
    ids, edges, start = FSAS[fsa_name]
    model = small_model(ids, edges, start)
    kappa = len(ids)
    for cand in corrections.candidates(K):
        st = corrections.candidate_structure(model, cand)
        want = expected_allowed(ids, set(edges), set(start), cand)
        assert st.allowed.shape == (kappa + cand.n_new + 1, kappa + cand.n_new), cand.name
        bad = np.argwhere(st.allowed != want)
        assert bad.size == 0, f"{cand.name}: cells (row, col) {bad.tolist()} differ from DESIGN §5"
        free = np.asarray(st.free, bool)
        assert free.tolist() == [cand.node_mod] * kappa + [True] * cand.n_new, cand.name


def test_base_structure_only_opens_what_it_should():
    # independent spot checks on the chain 3 -> 5 -> 9: without edge_add, 9 cannot go back to 3
    model = small_model(*FSAS["chain"])
    st = corrections.candidate_structure(model, corrections.Candidate(True, False, 0))
    assert not st.allowed[2, 0] and not st.allowed[0, 2] and st.allowed[0, 1] and not st.allowed[3, 1]
    st = corrections.candidate_structure(model, corrections.Candidate(False, True, 0))
    assert st.allowed[2, 0] and st.allowed[3, 1] and st.allowed[3, 2]


# ---------------------------------------------------------------- scenarios on known STARHMMs


@pytest.fixture(scope="module")
def new_primitive():
    """Base = right -> up; corrective demos do right -> up -> left: `left` is a primitive the model lacks."""
    rng = np.random.default_rng(0)
    prior = sample_set(TWO, 3, UP, "p", rng)
    corr = sample_set(FULL, 2, LEFT, "c", rng)
    assert all(d.source["phases"] == [RIGHT, UP, LEFT] for d in corr.demos)
    return (TWO, prior, corr, *run_correct(TWO, prior, corr, 2))


def test_new_primitive_selects_one_new_node_after_up(new_primitive):
    base, _, corr, res, models, table = new_primitive
    selected, margin, runner = table.decision("aic")
    chosen = next(m for m in models if m.name == selected)
    new_ids = [nd.id for nd in chosen.nodes if nd.id not in {n.id for n in base.nodes}]
    assert len(new_ids) == 1, margins(table, "one new node")
    (new,) = new_ids
    assert (UP, new) in chosen.edges, f"{selected}: edges {chosen.edges}"
    assert (RIGHT, UP) in chosen.edges and chosen.start == (RIGHT,)
    assert next(nd.name for nd in chosen.nodes if nd.id == new) == "new_1"
    # every corrective demo is right -> up -> new under the selected model
    entry = next(e for _, e in res if e["name"] == selected)
    assert all(seq == [RIGHT, UP, new] for seq in entry["corrective_sequences"].values())
    # and the model without `left` cannot compete: every candidate without new nodes is far behind
    for name in ("no-update", "edge", "mod", "mod+edge"):
        assert table.score(name, "aic") > table.score(selected, "aic") + 50, margins(table, selected)


def test_new_nodes_are_recorded_and_priced_as_learned(new_primitive):
    base, _, corr, res, models, _ = new_primitive
    old = {nd.id for nd in base.nodes}
    refit = selection.score_table(models, corr, "corrective", penalty="refit")
    for m in models[1:]:
        added = [nd.id for nd in m.nodes if nd.id not in old]
        assert m.refit.get("new", []) == added, m.name
        per_node = scoring.node_params(m)
        assert refit.k_new[m.name] == sum(per_node[i] for i in added), m.name
        if added:  # what correct learned is tied to the corrective demos it learned it from
            assert m.refit["demos"]["sha256"] == corr.sha256
    assert refit.k_new["no-update"] == 0
    # the one new node after `up` is still what the corrections call for when learned parameters cost ln N
    selected = refit.decision("mixed")[0]
    chosen = next(m for m in models if m.name == selected)
    assert len(chosen.refit["new"]) == 1 and (UP, chosen.refit["new"][0]) in chosen.edges


@pytest.fixture(scope="module")
def new_edge():
    """Base = right -> up -> left; corrective demos go right -> left directly (same primitives, new order).

    They start at y = 1.2 so that `left`'s own initiation classifier (y > 1) fires where `right` ends.
    """
    rng = np.random.default_rng(0)
    prior = sample_set(FULL, 3, LEFT, "p", rng)
    corr = sample_set(RL, 2, LEFT, "c", rng, y0=1.2)
    assert all(d.source["phases"] == [RIGHT, LEFT] for d in corr.demos)
    return (FULL, prior, corr, *run_correct(FULL, prior, corr, 1))


@pytest.mark.xfail(strict=True, reason="measured: `mod` wins by 6.0 AIC -- with all nodes free, a one-step detour "
                   "through `up` costs ~1.5 nats per demo, less than the 6 parameters of the edge (see report)")
def test_new_edge_selects_an_edge_only_change(new_edge):
    base, _, corr, res, models, table = new_edge
    selected, margin, runner = table.decision("aic")
    assert selected in ("edge", "mod+edge"), margins(table, "edge or mod+edge")
    chosen = next(m for m in models if m.name == selected)
    assert [nd.id for nd in chosen.nodes] == [RIGHT, UP, LEFT]
    assert set(chosen.edges) == {(RIGHT, UP), (UP, LEFT), (RIGHT, LEFT)}


def test_new_edge_selects_edge_with_refit_penalty(new_edge):
    # counting the existing nodes' parameters that `mod` refitted on these very demos removes its
    # in-sample advantage: the edge-only change wins
    base, _, corr, res, models, _ = new_edge
    table = selection.score_table(models, corr, "corrective", penalty="refit")
    selected = table.decision("aic")[0]
    assert selected == "edge", margins(table, "edge")
    chosen = next(m for m in models if m.name == selected)
    assert set(chosen.edges) == {(RIGHT, UP), (UP, LEFT), (RIGHT, LEFT)}
    assert table.k_refit["edge"] == 0.0 and table.k_refit["mod"] > 0
    assert table.decision("mixed")[0] == "edge", margins(table, "edge")


def test_new_edge_candidates_find_the_edge(new_edge):
    # what does hold: every edge candidate adds exactly right -> left and explains the demos as right, left
    base, _, corr, res, models, table = new_edge
    for _, e in res:
        if e["edge_add"] and e["n_new"] == 0:
            assert sorted(map(tuple, e["edges"])) == [(RIGHT, UP), (RIGHT, LEFT), (UP, LEFT)], e["name"]
            assert all(seq == [RIGHT, LEFT] for seq in e["corrective_sequences"].values()), e["name"]
    assert table.score("edge", "aic") < table.score("no-update", "aic") - 50, margins(table, "edge")


@pytest.fixture(scope="module")
def explained():
    """Base = the generating chain; corrective demos are more of the same."""
    rng = np.random.default_rng(0)
    prior = sample_set(FULL, 3, LEFT, "p", rng)
    corr = sample_set(FULL, 2, LEFT, "c", rng)
    return (FULL, prior, corr, *run_correct(FULL, prior, corr, 1))


@pytest.mark.xfail(strict=True, reason="measured: `mod` (same k = 63, refitted on prior + corrective) wins by "
                   "11.0 AIC; k counts structure only, so an in-sample refit always beats no-update (see report)")
def test_explained_demos_select_no_update(explained):
    *_, table = explained
    assert table.decision("aic")[0] == "no-update", margins(table, "no-update")


@pytest.mark.parametrize("penalty", ["refit", "laplace"])
def test_explained_demos_select_no_update_with_refit_penalty(explained, penalty):
    base, _, corr, res, models, _ = explained
    table = selection.score_table(models, corr, "corrective", penalty=penalty)
    assert table.decision("aic")[0] == "no-update", margins(table, "no-update")
    assert table.decision("bic")[0] == "no-update", margins(table, "no-update")
    assert table.decision("mixed")[0] == "no-update", margins(table, "no-update")


def test_refit_share_is_the_corrective_fraction_of_each_nodes_weight(explained):
    base, prior, corr, res, models, _ = explained
    mod = next(m for m in models if m.name == "mod")
    # every node is used by every demo here, so its share lies strictly between 0 and 1 and, with
    # corrective demos as long as the prior ones on average, near 2 / 5 of the demos
    shares = mod.refit["share"]
    assert set(shares) == {RIGHT, UP, LEFT}
    assert all(0.1 < s < 0.8 for s in shares.values()), shares
    assert next(m for m in models if m.name == "edge").refit == {}


def test_explained_demos_change_no_structure(explained):
    base, _, corr, res, models, table = explained
    for m in models:
        assert [nd.id for nd in m.nodes] == [RIGHT, UP, LEFT], m.name
        assert set(m.edges) == {(RIGHT, UP), (UP, LEFT)} and m.start == (RIGHT,), m.name
    # a candidate with nothing free and no structural change scores exactly as no-update
    assert table.score("edge", "aic") == table.score("no-update", "aic")


# ---------------------------------------------------------------- fixed parameters do not move


def _node_bytes(nd: Node) -> tuple:
    parts = [nd.init, nd.term, nd.dynamics.A, nd.dynamics.B, nd.dynamics.Sigma]
    parts += [nd.dynamics.c] if nd.dynamics.c is not None else []
    parts += [nd.policy.K, nd.policy.k, nd.policy.Sigma] if nd.policy is not None else []
    return (nd.id, nd.name) + tuple(np.ascontiguousarray(p, dtype=np.float64).tobytes() for p in parts)


@pytest.mark.parametrize("scenario", ["new_primitive", "new_edge"])
def test_existing_nodes_fixed_without_node_modification(scenario, request):
    base, _, _, res, _, _ = request.getfixturevalue(scenario)
    moved = 0
    for m, e in res:
        old = [_node_bytes(nd) for nd in m.nodes[:base.kappa]]
        same = old == [_node_bytes(nd) for nd in base.nodes]
        if not e["node_mod"]:
            assert same, f"{e['name']}: an existing node's parameters changed"
        else:
            moved += not same
    assert moved == sum(e["node_mod"] for _, e in res)  # the comparison can tell: every mod candidate moved


def _policy_bytes(nd: Node) -> tuple:
    return tuple(np.ascontiguousarray(p, dtype=np.float64).tobytes() for p in (nd.policy.K, nd.policy.k,
                                                                                nd.policy.Sigma))


def test_a_node_modification_acts_as_fitted_on_every_demo(new_primitive):
    """`mod` (no edge, no new node): every node's executed policy is the segment fit on its Viterbi segments
    of the prior and the corrective demos under the model's FSA, not the base model's (which the corrective
    demos would not have moved); the candidates that change the structure keep EM's."""
    base, prior, corr, res, _, _ = new_primitive
    train = list(prior.demos) + list(corr.demos)
    hyper = starhmm.hyper_of(base)
    steps = starhmm.prepare(base, train)
    scales = starhmm.Scales.of(steps[:len(prior.demos)], hyper)
    mod = next(m for m, e in res if e["name"] == "mod")
    paths = [p for p, _ in starhmm.viterbi(mod.nodes, starhmm.fsa_structure(mod), steps)]
    assert all(p[0] >= 0 for p in paths)
    want = starhmm.segment_policies(mod.nodes, range(mod.kappa), steps, paths, scales, hyper)
    prior_only = starhmm.segment_policies(mod.nodes, range(mod.kappa), steps[:len(prior.demos)],
                                          paths[:len(prior.demos)], scales, hyper)
    for i, nd in enumerate(mod.nodes):
        assert _policy_bytes(nd) == _policy_bytes(want[i]), nd.name
        assert _policy_bytes(nd) != _policy_bytes(prior_only[i]), nd.name  # the corrective demos moved it
    me = next(m for m, e in res if e["name"] == "mod+edge")
    assert all(_policy_bytes(a) == _policy_bytes(b) for a, b in zip(me.nodes, base.nodes, strict=True))


# ---------------------------------------------------------------- CLI: --jobs 1 / 2 / --dask local


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("correct")
    rng = np.random.default_rng(0)
    prior = sample_set(TWO, 3, UP, "p", rng)
    corr = sample_set(FULL, 2, LEFT, "c", rng)
    write_model(root / "model.yaml", TWO)
    return {"root": root, "model": root / "model.yaml", "prior": write_set(root / "prior", prior),
            "corr": write_set(root / "corr", corr)}


def _strip(obj, drop=("runtime_s",)):
    if isinstance(obj, dict):
        return {k: _strip(v, drop) for k, v in obj.items() if k not in drop}
    if isinstance(obj, list):
        return [_strip(v, drop) for v in obj]
    return obj


def _normalised(path: Path) -> dict:
    doc = yaml.safe_load(path.read_text())
    doc.get("provenance", {}).pop("command", None)
    return _strip(doc)


def test_jobs_and_dask_give_identical_results(files):
    root = files["root"]
    runs = {"jobs1": ["--jobs", 1], "jobs2": ["--jobs", 2], "dask": ["--dask", "local", "--jobs", 2]}
    for tag, extra in runs.items():
        r = itmcd("correct", "--model", files["model"], "--prior", files["prior"], "--corrective", files["corr"],
                  "--max-new", 1, "--seed", 7, "--quiet", "--out", root / tag, *extra, cwd=root)
        assert r.returncode == 0, f"{tag}: {r.stderr}"
        s = itmcd("select", "--candidates", root / tag, "--demos", files["corr"], "--out", root / f"sel-{tag}",
                  cwd=root)
        assert s.returncode == 0, f"{tag}: {s.stderr}"
    ref = _normalised(root / "jobs1" / "manifest.yaml")
    names = [e["name"] for e in ref["candidates"]]
    assert names == ["no-update"] + NAMES_K1
    assert all("runtime_s" in e for e in yaml.safe_load((root / "jobs1" / "manifest.yaml").read_text())[
        "candidates"][1:])
    for tag in ("jobs2", "dask"):
        assert _normalised(root / tag / "manifest.yaml") == ref, tag
        for name in names:
            assert _normalised(root / tag / name / "model.yaml") == _normalised(root / "jobs1" / name / "model.yaml"), \
                (tag, name)
        for f in ("scores.csv", "scores.md", "report.json"):
            assert (root / f"sel-{tag}" / f).read_text() == (root / "sel-jobs1" / f).read_text(), (tag, f)
        assert _normalised(root / f"sel-{tag}" / "selected" / "model.yaml") == _normalised(
            root / "sel-jobs1" / "selected" / "model.yaml")


def test_jobs_workers_do_not_hang_after_the_parent_used_openmp(files, tmp_path):
    """The --jobs workers are forked: a worker's OpenMP (sklearn's KMeans in the GMM fits) would wait forever
    for the parent's OpenMP threads if the parent had used several before ``correct`` and the worker did
    not keep to one thread."""
    script = f"""
import numpy as np
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from itmcd_cli import api

with threadpool_limits(2):
    KMeans(3, n_init=1, random_state=0).fit(np.random.default_rng(0).normal(size=(5000, 3)))
api.correct({str(files["model"])!r}, prior={str(files["prior"])!r}, corrective={str(files["corr"])!r},
            out={str(tmp_path / "c")!r}, max_new=1, jobs=2, seed=7)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "c" / "manifest.yaml").exists()


def test_written_fixed_nodes_round_trip_bit_identical(files):
    # the same property through the files: model.yaml of a candidate without node_mod vs the base model's
    from itmcd_cli.io.model_file import read_model

    root = files["root"]
    out = root / "k0"
    r = itmcd("correct", "--model", files["model"], "--prior", files["prior"], "--corrective", files["corr"],
              "--max-new", 0, "--quiet", "--out", out, cwd=root)
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load((out / "manifest.yaml").read_text())
    assert [e["name"] for e in doc["candidates"]] == ["no-update", "edge", "mod", "mod+edge"]  # K = 0: 3
    base = read_model(files["model"])
    edge = read_model(out / "edge" / "model.yaml")
    assert [_node_bytes(nd) for nd in edge.nodes] == [_node_bytes(nd) for nd in base.nodes]


# ---------------------------------------------------------------- CLI: bad input


def _correct(files, corr, out, *extra):
    return itmcd("correct", "--model", files["model"], "--prior", files["prior"], "--corrective", corr,
                 "--out", out, "--quiet", *extra, cwd=files["root"])


def test_bad_corrective_names(files, tmp_path):
    ds = DemoSet(("x", "z"), ("vx", "vy"), 20.0, (Demo("c0", np.arange(5) * 0.05, np.zeros((5, 2)),
                                                       np.zeros((5, 2))),))
    corr = write_set(tmp_path / "renamed", ds)
    before = listing(tmp_path)
    r = _correct(files, corr, tmp_path / "out", "--max-new", 1)
    one_error_line(r, str(corr / "manifest.yaml"), "$.state_names")
    assert listing(tmp_path) == before
    ds = DemoSet(("x", "y"), ("vx", "k"), 20.0, ds.demos)
    corr = write_set(tmp_path / "renamed-actions", ds)
    before = listing(tmp_path)
    r = _correct(files, corr, tmp_path / "out", "--max-new", 1)
    one_error_line(r, str(corr / "manifest.yaml"), "$.action_names")
    assert listing(tmp_path) == before


def test_negative_max_new(files, tmp_path):
    before = listing(tmp_path)
    r = _correct(files, files["corr"], tmp_path / "out", "--max-new", -1)
    one_error_line(r, "--max-new")
    assert listing(tmp_path) == before


def test_empty_corrective_set(files, tmp_path):
    corr = write_set(tmp_path / "empty", DemoSet(("x", "y"), ("vx", "vy"), 20.0, ()))
    before = listing(tmp_path)
    r = _correct(files, corr, tmp_path / "out", "--max-new", 1)
    one_error_line(r, str(corr / "manifest.yaml"), "$.demos")
    assert listing(tmp_path) == before


def test_existing_out_without_force(files, tmp_path):
    refuses_existing_out(tmp_path, tmp_path / "out", lambda out: _correct(files, files["corr"], out, "--max-new", 0))


# ---------------------------------------------------------------- minimum phase duration, anomaly margin


def _run_lengths(path) -> list[int]:
    cuts = np.flatnonzero(np.diff(path)) + 1
    return list(np.diff(np.r_[0, cuts, len(path)]))


def test_min_phase_keeps_every_phase_of_the_fsa_update_that_long():
    """Noise demos make plain Viterbi flicker; with min_phase = 0.25 s (5 steps at 20 Hz) no segment of
    the update's paths is shorter, and update_fsa's sequences are those paths collapsed."""
    rng = np.random.default_rng(3)
    demos = tuple(Demo(f"n{i}", np.arange(120) * 0.05, rng.normal(size=(120, 2)), rng.normal(size=(120, 2)))
                  for i in range(3))
    st = starhmm.fsa_structure(FULL)
    steps = starhmm.prepare(FULL, demos)
    assert starhmm.phase_steps(demos, 0.25) == [5, 5, 5]
    assert starhmm.phase_steps(demos, 0.0) == [1, 1, 1]
    free = [p for p, _ in starhmm.viterbi(FULL.nodes, st, steps)]
    assert min(min(_run_lengths(p)) for p in free) < 5  # the constraint has something to do
    held = [p for p, _ in starhmm.viterbi(FULL.nodes, st, steps, [5, 5, 5])]
    assert min(min(_run_lengths(p)) for p in held) >= 5
    model = FULL.with_(hyper={**FULL.hyper, "min_phase": 0.25})
    scales = starhmm.Scales.of(steps, starhmm.hyper_of(FULL))
    _, seqs, _, _ = corrections.update_fsa(model, model.nodes, st, demos, "x", scales)
    ids = np.array([nd.id for nd in FULL.nodes])
    assert list(seqs.values()) == [_collapse(ids[p]) for p in held]
    _, plain, _, _ = corrections.update_fsa(FULL, FULL.nodes, st, demos, "x", scales)
    assert list(plain.values()) == [_collapse(ids[p]) for p in free]


def test_anomaly_margin_keeps_only_points_far_below_the_training_scores():
    from itmcd_cli.model import mixture

    rng = np.random.default_rng(0)
    X = rng.normal(size=(2000, 2))
    gmm = mixture.fit_gmm(X, 1, rng)
    near = rng.normal(size=(50, 2)) * 0.3 + np.array([3.5, 0.0])   # a little outside the training cloud
    far = rng.normal(size=(50, 2)) * 0.3 + np.array([12.0, 0.0])   # far outside
    new = np.vstack([rng.normal(size=(200, 2)), near, far])
    plain = mixture.anomalies(gmm, mixture.anomaly_threshold(gmm, X), new, 5)
    strict = mixture.anomalies(gmm, mixture.anomaly_threshold(gmm, X, margin=20.0), new, 5)
    assert set(range(250, 300)) <= set(plain) and len(set(plain) & set(range(200, 250))) > 25
    assert set(strict) == set(range(250, 300))
    # at least min_points are always returned, the lowest-scoring ones
    assert len(mixture.anomalies(gmm, mixture.anomaly_threshold(gmm, X, margin=20.0), new, 80)) == 80


def test_heldout_threshold_flags_about_the_quantile_of_new_steps_of_the_same_task():
    """A mixture with many components over 4 short demos over-fits: its in-sample 1% quantile flags a large
    share of a fifth demo from the same source; the threshold calibrated on held-out demos flags few."""
    from itmcd_cli.model import mixture
    from itmcd_cli.model.demos import Demo

    rng = np.random.default_rng(1)

    def demo(i):
        t = np.linspace(0, 1, 60)
        s = np.c_[t, np.sin(3 * t) + 0.05 * rng.normal(size=60), 0.05 * rng.normal(size=60)]
        return Demo(f"d{i}", t, s, np.c_[np.gradient(s[:, 1]), 0.05 * rng.normal(size=60)])

    demos = [demo(i) for i in range(4)]
    X = mixture.points(demos)
    gmm = mixture.fit_gmm(X, 12, rng)
    new = mixture.points([demo(9) for _ in range(3)])
    in_sample = np.mean(mixture.score_samples(gmm, new) < mixture.anomaly_threshold(gmm, X))
    held = np.mean(mixture.score_samples(gmm, new) < mixture.heldout_threshold(gmm, demos, rng))
    assert in_sample > 0.1 and held < 0.05 and held < in_sample / 3, (in_sample, held)
    # one demo: nothing to hold out, the in-sample threshold
    assert mixture.heldout_threshold(gmm, demos[:1], rng) == mixture.anomaly_threshold(gmm, mixture.points(demos[:1]))


def test_base_gmm_is_fitted_once_per_call(monkeypatch):
    """A model without a GMM (user-defined init): ``correct`` fits the base GMM on the prior demos once,
    from the main seed (the held-out anomaly share it also returns included), and every candidate with new
    nodes starts from it (its components lead the candidate's joined GMM)."""
    rng = np.random.default_rng(3)
    base = TWO.with_(gmm=None)
    prior = sample_set(TWO, 3, UP, "p", rng)
    corr = sample_set(FULL, 1, LEFT, "c", rng)
    calls = []
    real = corrections.mixture.fit_gmm_bic
    monkeypatch.setattr(corrections.mixture, "fit_gmm_bic", lambda *a, **k: calls.append(1) or real(*a, **k))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res, share = corrections.correct(base, prior, corr, 1, seed=5, jobs=1)
    assert len(calls) == 1
    assert share == corrections.heldout_anomaly_share(base, prior, 5)
    fitted, _, _ = corrections.base_gmm(base, prior.demos, 5)
    C = len(fitted.weights)
    with_new = [m for m, e in res if e["n_new"]]
    assert len(with_new) == 4
    for m in with_new:
        np.testing.assert_array_equal(m.gmm.means[:C], fitted.means)


def test_correct_prints_and_keeps_the_em_and_new_node_diagnostics(tmp_path):
    """EM stopped by max_iter is said so (text and manifest); new-node lines give the anomalous steps."""
    root = Path(__file__).resolve().parents[1]
    model, demos = root / "data" / "example" / "model.yaml", root / "data" / "example" / "demos"
    r = itmcd("correct", "--model", model, "--prior", demos, "--corrective", demos, "--max-new", "1",
              "--hyper", "max_iter=2", "--hyper", "tol=0", "--out", tmp_path / "c", "--quiet")
    assert r.returncode == 0, r.stderr
    lines = {line.split()[0]: line for line in r.stdout.splitlines() if line.startswith(("mod", "add1"))}
    assert "EM   2 it (max_iter, not converged)" in lines["mod"]
    assert "corrective steps" in lines["add1"] and "new nodes kept" in lines["add1"]
    doc = yaml.safe_load((tmp_path / "c" / "manifest.yaml").read_text())
    entry = {e["name"]: e for e in doc["candidates"]}
    assert entry["mod"]["em"]["converged"] is False and entry["mod"]["em"]["max_iter"] == 2
    init = entry["add1"]["new_node_init"]
    assert 0 < init["anomalous_steps"] <= init["corrective_steps"] and 0.0 <= init["prior_steps_flagged"] <= 1.0
    assert init["new_nodes_kept"] in (0, 1)


def test_heldout_anomaly_share_exposes_an_over_fitted_mixture():
    """Leave one prior demo out (4 demos, ~210 steps): the more components the mixture has for these few
    steps, the more of a held-out demo's ordinary steps the anomaly rule flags (measured 2%, 38%, 88% for
    1, 12, 40 components)."""
    from itmcd_cli.model import mixture

    rng = np.random.default_rng(11)
    prior = sample_set(FULL, 4, LEFT, "p", rng)
    X = mixture.points(prior.demos)
    share = {}
    for C in (1, 12, 40):
        model = FULL.with_(gmm=mixture.fit_gmm(X, C, np.random.default_rng(0)))
        share[C] = corrections.heldout_anomaly_share(model, prior, seed=0)
    assert share[1] < 0.1  # near the rule's 1% quantile: a mixture that generalises
    assert share[1] < share[12] < share[40] and share[40] > 0.5


def test_same_role_finds_a_new_node_that_starts_and_ends_where_an_existing_one_does():
    """A new phase on the segments of the chain's `up` (its init and term classifiers accept their first and
    handover states) is a variant of `up`; one spanning the whole demo matches no node."""
    from itmcd_cli.model.sample import example_chain, example_demos

    model = example_chain()
    demos, phases = example_demos(2, np.random.default_rng(0))
    # `right` starts only near x = 0 (the example's own init accepts every state: it would match anything)
    f = model.features
    right = replace(model.nodes[0], init=np.array([3 - 30 * f.mean[0], -30 * f.scale[0], 0.0]))
    model = model.with_(nodes=(right, *model.nodes[1:]))
    steps = starhmm.prepare(model, demos)
    nodes = (*model.nodes, replace(model.nodes[1], id=9, name="fast_up"))
    as_up = [np.where(ph == 1, 3, ph) for ph in phases]
    assert corrections.same_role(model, nodes, steps, as_up, [3]) == {3: 1}
    whole = [np.full_like(ph, 3) for ph in phases]
    assert corrections.same_role(model, nodes, steps, whole, [3]) == {}
    unused = [ph.copy() for ph in phases]
    assert corrections.same_role(model, nodes, steps, unused, [3]) == {}


def test_a_correction_fits_new_nodes_under_the_models_floors(tmp_path):
    """A fast operator's model (push task, bob) corrected with a slow operator's demos (carol): every node of the
    `add1` candidate — the new one included — has Sigma >= the covariance floor of the prior demos, the scale
    the model's own nodes were fitted under. Recomputed on prior + corrective demos, the floor would be ~27%
    lower (carol's increments are smaller) and the new node would sit below the others' floor."""
    from itmcd_cli import api
    from itmcd_cli.experiments import sametask
    from itmcd_cli.model import dynamics

    spec = tmp_path / "task.yaml"
    spec.write_text(yaml.safe_dump(sametask.task_spec(), sort_keys=False))
    sets = {}
    for tag, op, n, seed in (("init", "bob", 4, 1001), ("same", "carol", 2, 1002)):
        rec = api.simulate("push", op, n=n, seed=seed, out=tmp_path / "rec" / tag)
        sets[tag] = api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=tmp_path / tag).out
    model = api.init(sets["init"], out=tmp_path / "m", method="user", task=spec, name="initial", seed=1).model
    prior, corrective = api.read_demoset(sets["init"]), api.read_demoset(sets["same"])
    hyper = starhmm.hyper_of(model)
    floor = starhmm.Scales.of(starhmm.prepare(model, prior.demos), hyper).floor
    pooled = starhmm.Scales.of(starhmm.prepare(model, list(prior.demos) + list(corrective.demos)), hyper).floor
    assert np.all(pooled[floor > 0] < 0.9 * floor[floor > 0])  # the case the rule is for
    base = corrections.base_gmm(model, prior.demos, 1)
    cand, _ = corrections.run_candidate(model, prior, corrective, corrections.Candidate(False, False, 1), 1, base)
    assert cand.kappa == model.kappa + 1
    assert all(dynamics.above_floor(nd.dynamics.Sigma, floor) for nd in cand.nodes)


# ---------------------------------------------------------------- a fixed node that gains a parent


def test_gained_parents_are_the_fixed_nodes_with_a_new_way_in():
    base = small_model([0, 1, 2], [(0, 1), (1, 2)], [0])
    grown = small_model([0, 1, 2, 3], [(0, 1), (1, 2), (0, 2), (3, 1), (2, 2)], [0, 2])
    # 1: from the new node 3; 2: from 0 and from START; 0 nothing new; the new node 3 is not a fixed node
    assert corrections.gained_parents(base, grown).tolist() == [False, True, True, False]
    assert not corrections.gained_parents(base, base).any()


def test_a_fixed_node_that_gains_a_parent_refits_its_initiation(new_edge):
    """The `edge` candidate of the new-edge scenario adds right -> left; the refit of the nodes that gained a
    parent moves only left's initiation, to the optimum of EM's initiation M-step on the updated model's
    posteriors over every training demo (where the plain candidate's, learned without the new parent, is not)."""
    from itmcd_cli.model import classifiers

    base, prior, corr, res, _, _ = new_edge
    train = list(prior.demos) + list(corr.demos)
    plain = next(m for m, e in res if e["name"] == "edge")
    assert set(plain.edges) == {(RIGHT, UP), (UP, LEFT), (RIGHT, LEFT)}
    refit = corrections.refit_gained_initiations(base, plain, train)
    moved = [i for i in range(3) if _node_bytes(refit.nodes[i]) != _node_bytes(plain.nodes[i])]
    assert moved == [2]
    assert np.array_equal(refit.nodes[2].term, plain.nodes[2].term)
    # the M-step objective of the transitions, as EM's initiation M-step states it
    st = starhmm.fsa_structure(plain)
    steps = starhmm.prepare(plain, train)
    posts = starhmm.e_step(plain.nodes, st, steps)
    K = plain.kappa
    Phi = np.vstack([x.Phi for x in steps])
    enter = np.vstack([q.enter_post for q in posts])
    rows = np.zeros((len(Phi), K + 1))
    rows[:, :K] = np.vstack([q.term_post for q in posts])
    rows[np.cumsum([0] + [x.N for x in steps[:-1]]), K] = 1.0
    free = np.array([False, False, True])
    l2 = starhmm.hyper_of(plain)["l2"]

    def objective(m):
        Wt = np.array([nd.init for nd in m.nodes])
        return classifiers.initiation_objective(Wt, Phi, enter, rows, st.W, l2, free)

    (J0, _), (J1, g1) = objective(plain), objective(refit)
    assert J1 > J0 + 1e-3 and np.abs(g1[2]).max() < 1e-5, (J0, J1, g1[2])


def test_gained_children_are_the_nodes_with_a_new_child_among_several():
    base = small_model([0, 1, 2], [(0, 1), (1, 2)], [0])
    # 0 gains 2 beside 1; 1 keeps its one child; the new node 3 has two children; 2 has one (new) child
    grown = small_model([0, 1, 2, 3], [(0, 1), (1, 2), (0, 2), (3, 1), (3, 2), (2, 2), (2, 3)], [0, 2])
    assert corrections.gained_children(base, grown).tolist() == [True, False, False, True]
    assert not corrections.gained_children(base, base).any()
    assert not corrections.gained_children(grown, grown).any()


def _choice(model: Model, parent: int, child: int, states: np.ndarray) -> np.ndarray:
    """P(child | leaving parent) at ``states (H, n)``: sigma_child over the sum over the parent's children."""
    from scipy.special import expit

    ix = model.index()
    Phi = model.features.phi(states)
    kids = [ix[b] for a, b in model.edges if a == parent and b != a]
    sig = {k: expit(Phi @ model.nodes[k].init) for k in kids}
    return sig[ix[child]] / sum(sig.values())


def test_a_node_that_gains_a_child_refits_the_choice_among_its_children(new_edge):
    """right gained the child left beside up: the choice between them is refitted on the hand-overs of every
    training demo (docs/choices.md 35): left more likely where the corrective demos leave right, up where the
    prior ones do; right's own classifiers, and every other part, unchanged."""
    base, prior, corr, res, _, _ = new_edge
    train = list(prior.demos) + list(corr.demos)
    plain = next(m for m, e in res if e["name"] == "edge")
    refit = corrections.refit_gained_choices(base, plain, train)
    moved = [i for i in range(3) if _node_bytes(refit.nodes[i]) != _node_bytes(plain.nodes[i])]
    assert moved == [1, 2]  # up and left, the children of right
    for i in moved:
        assert np.array_equal(refit.nodes[i].term, plain.nodes[i].term)
    st, steps = starhmm.fsa_structure(plain), starhmm.prepare(plain, train)
    ix = plain.index()

    def handover_states(demos, paths):  # where each demo leaves right
        out = []
        for d, (p, _) in zip(demos, paths, strict=True):
            runs = fsa.runs(p)
            out += [d.states[a] for (v0, _, _), (_, a, _) in zip(runs, runs[1:], strict=False)
                    if v0 == ix[RIGHT]]
        return np.array(out)

    paths = starhmm.viterbi(plain.nodes, st, steps)
    at_corr = handover_states(train[len(prior.demos):], paths[len(prior.demos):])
    at_prior = handover_states(train[:len(prior.demos)], paths[:len(prior.demos)])
    assert len(at_corr) == len(corr.demos) and len(at_prior) == len(prior.demos)
    before, after = _choice(plain, RIGHT, LEFT, at_corr), _choice(refit, RIGHT, LEFT, at_corr)
    assert np.all(after > before) and np.all(after > 0.5), (before, after)
    before, after = _choice(plain, RIGHT, UP, at_prior), _choice(refit, RIGHT, UP, at_prior)
    assert np.all(after > 0.5) and np.all(after >= before - 1e-9), (before, after)
    # nothing gained, nothing moves
    assert corrections.refit_gained_choices(base, base.with_(name="same"), train).nodes == base.nodes


# ---------------------------------------------------------------- learned transitions must pay (prune_learned)


def _three_drifts() -> Model:
    """Nodes on a 1-D state, s' = s + b a with a = 1: p0 b = 1, p1 b = -1, p2 b = 0.8 (sigma 0.1); FSA p0 -> p1 -> p2.
    Classifiers are flat (sigma(0) = 1/2 everywhere), so only the emissions tell the nodes apart."""
    m = small_model([0, 1, 2], [(0, 1), (1, 2)], [0], n=1, m=1)
    nodes = tuple(replace(nd, dynamics=Dynamics(np.eye(1), np.array([[b]]), np.array([[0.01]])))
                  for nd, b in zip(m.nodes, (1.0, -1.0, 0.8), strict=True))
    return m.with_(nodes=nodes)


def _drift_demo(name: str, odd: int, rng) -> Demo:
    """20 steps of +1 (p0) then 20 of -1 (p1), except ``odd`` steps of +0.8 (p2's) from step 5."""
    inc = np.r_[np.ones(20), -np.ones(20)]
    inc[5:5 + odd] = 0.8
    s = np.r_[0.0, np.cumsum(inc + rng.normal(scale=0.02, size=inc.size))][:, None]
    return Demo(name, np.arange(len(s)) * 0.05, s, np.ones((len(s), 1)))


@pytest.mark.parametrize("odds, edges, pruned", [
    # one demo of three takes p0 -> p2 -> p0 for 3 steps: it saves ~2 nats a step, less than the 4 classifier
    # parameters of each extra parent at ln(#steps)/2 nats: both go, and that demo is p0 -> p1 like the others
    ([0, 0, 3], {(0, 1), (1, 2)}, ["p0 -> p2", "p2 -> p0"]),
    # for 30 steps the detour pays for itself
    ([0, 0, 30], {(0, 1), (1, 2), (0, 2), (2, 1)}, []),
    # two demos taking the 3-step detour do not make it pay (docs/choices.md 34); the same detour 30 steps long
    # in both pays; and the only demo of a set is held to the same price (docs/choices.md 35)
    ([3, 3], {(0, 1), (1, 2)}, ["p0 -> p2", "p2 -> p0"]),
    ([30, 30], {(0, 1), (1, 2), (0, 2), (2, 1)}, []),
    ([3], {(0, 1), (1, 2)}, ["p0 -> p2", "p2 -> p0"]),
    ([30], {(0, 1), (1, 2), (0, 2), (2, 1)}, []),
])
def test_a_transition_several_demos_learn_must_pay_for_itself(odds, edges, pruned):
    rng = np.random.default_rng(0)
    demos = tuple(_drift_demo(f"d{i}", o, rng) for i, o in enumerate(odds))
    for prune in (False, True):
        model = _three_drifts().with_(hyper={"prune_learned": prune})
        st = corrections.candidate_structure(model, corrections.Candidate(False, True, 0))
        scales = starhmm.Scales.of(starhmm.prepare(model, demos), starhmm.hyper_of(model))
        updated, seqs, _, dropped = corrections.update_fsa(model, model.nodes, st, demos, "edge", scales)
        if prune:
            assert set(updated.edges) == edges and dropped == pruned, (updated.edges, seqs)
            assert set(map(tuple, fsa.merge([0, 1, 2], model.edges, model.start, seqs.values())[1])) == edges
        else:  # the paper's update keeps every transition a path takes
            assert {(0, 2)} <= set(updated.edges) and dropped == [], updated.edges


# ---------------------------------------------------------------- the edit is the corrective demos' (prior_keeps_fsa)


@pytest.mark.parametrize("keep", [True, False])
def test_an_edge_candidates_prior_demos_keep_the_models_transitions_in_em(keep, monkeypatch):
    """With ``prior_keeps_fsa`` an edge candidate's EM infers the prior demos under the model's own
    transitions among its nodes (new nodes as the candidate opens them) and only the corrective demos under
    the candidate's; without it, or for a candidate that adds no edges, every demo under the candidate's."""
    rng = np.random.default_rng(3)
    prior = sample_set(FULL, 2, LEFT, "p", rng)
    corr = sample_set(RL, 1, LEFT, "c", rng, y0=1.2)
    model = FULL.with_(hyper={"prior_keeps_fsa": keep})
    seen = {}
    real = starhmm.fit_em

    def spy(nodes, structure, steps, hyper, **kw):
        seen["allowed"] = [st.allowed for st in steps]
        seen["structure"] = structure.allowed
        return real(nodes, structure, steps, hyper, **kw)

    monkeypatch.setattr(corrections.starhmm, "fit_em", spy)
    chain = fsa.allowed_fsa([nd.id for nd in FULL.nodes], FULL.edges, FULL.start)
    for cand in (corrections.Candidate(True, True, 0), corrections.Candidate(False, True, 1),
                 corrections.Candidate(True, False, 0)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base = corrections.base_gmm(model, prior.demos, 0) if cand.n_new else None
            corrections.run_candidate(model, prior, corr, cand, 0, base)
        own, theirs = seen["allowed"][:2], seen["allowed"][2:]
        assert theirs == [None], cand.name
        if keep and cand.edge_add:
            want = corrections.candidate_structure(model, replace(cand, edge_add=False)).allowed
            for a in own:
                assert a is not None and np.array_equal(a, want), cand.name
                assert np.array_equal(a[:3, :3], chain[:3]) and np.array_equal(a[-1, :3], chain[3]), cand.name
            assert not np.array_equal(want, seen["structure"]), cand.name  # the candidate's opens more
        else:
            assert own == [None, None], cand.name
