"""The online tracker is the forward pass, one step at a time: its filtered probabilities equal the forward
pass's normalised messages (random models, a shipped model) and brute force on truncated data; it is
causal; its predictive distribution is the filtered one of the step before pushed through M_t."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_kernels import GRAPHS, _path_logps, _random_model, brute_force

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model import kernels, starhmm
from itmcd_cli.model.task import scores_policy
from itmcd_cli.model.tracking import PhaseFilter, Tracker

ROOT = Path(__file__).resolve().parents[1]


def random_inputs(rng, k, n, scale=1.0):
    le = rng.normal(0, 3 * scale, (n, k))
    il = rng.normal(0, 2 * scale, (n, k))
    tl = rng.normal(0, 2 * scale, (n, k))
    allowed = rng.random((k + 1, k)) < 0.6
    allowed[:k][np.eye(k, dtype=bool)] = True
    allowed[k, rng.integers(k)] = True
    pi = rng.uniform(0.2, 1.0, (k + 1, k))
    return le, il, tl, allowed, pi


def run_filter(le, il, tl, allowed, pi, d=1):
    f = PhaseFilter(allowed, pi, d)
    preds, filts, incs = [], [], []
    for t in range(le.shape[0]):
        p0 = f.predict(il[t], tl[t])
        pred, filt, inc = f.step(le[t], il[t], tl[t])
        np.testing.assert_array_equal(p0, pred)  # predict does not move the filter
        preds.append(pred)
        filts.append(filt)
        incs.append(inc)
    return np.array(preds), np.array(filts), np.array(incs), f


@pytest.mark.parametrize("seed", range(20))
def test_filter_equals_forward_pass_on_random_models(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 11))
    n = int(rng.integers(1, 60))
    scale = [1.0, 30.0, 300.0][seed % 3]  # also emission gaps of thousands of nats
    le, il, tl, allowed, pi = random_inputs(rng, k, n, scale)
    want, ll = kernels.filtered(le, il, tl, allowed, pi)
    assert np.isfinite(ll)
    pred, filt, inc, f = run_filter(le, il, tl, allowed, pi)
    np.testing.assert_allclose(filt, want, rtol=0, atol=1e-12)
    assert abs(inc.sum() - ll) <= 1e-9 * max(1.0, abs(ll))
    assert abs(f.loglik - ll) <= 1e-9 * max(1.0, abs(ll))
    # the batch replay is the same computation
    bp, bf, binc = kernels.online_filter(le, il, tl, allowed, pi)
    np.testing.assert_array_equal(bf, filt)
    np.testing.assert_array_equal(bp, pred)


@pytest.mark.parametrize("seed", range(6))
def test_filter_equals_brute_force_on_truncated_data(seed):
    """Filtered step t = the smoothed posterior of step t given only steps 0..t (independent enumeration)."""
    rng = np.random.default_rng(100 + seed)
    k, n = 3, 5
    le, il, tl, allowed, pi = random_inputs(rng, k, n)
    _, filt, _, _ = run_filter(le, il, tl, allowed, pi)
    for t in range(n):
        bf = brute_force(le[: t + 1], il[: t + 1], tl[: t + 1], allowed, pi)
        np.testing.assert_allclose(filt[t], bf[1][t], atol=1e-12)


def test_predictive_is_previous_filtered_through_the_transition():
    """pred_t(j) = sum_i filt_{t-1}(i) M_t[i, j], M_t from the definition (DESIGN §4)."""
    rng = np.random.default_rng(7)
    k, n = 4, 12
    le, il, tl, allowed, pi = random_inputs(rng, k, n)
    pred, filt, _, _ = run_filter(le, il, tl, allowed, pi)
    W = allowed * pi
    for t in range(n):
        sig = 1 / (1 + np.exp(-il[t]))
        init = W * sig
        init = init / init.sum(axis=1, keepdims=True)
        if t == 0:
            np.testing.assert_allclose(pred[0], init[k], atol=1e-12)
            continue
        beta = 1 / (1 + np.exp(-tl[t]))
        M = np.diag(1 - beta) + beta[:, None] * np.nan_to_num(init[:k])
        np.testing.assert_allclose(pred[t], filt[t - 1] @ M, atol=1e-12)


def test_filter_is_causal():
    """Changing every input after step t changes nothing the filter said about steps 0..t."""
    rng = np.random.default_rng(3)
    le, il, tl, allowed, pi = random_inputs(rng, 6, 40)
    pred, filt, inc, _ = run_filter(le, il, tl, allowed, pi)
    for t in (0, 9, 25):
        le2, il2, tl2 = le.copy(), il.copy(), tl.copy()
        le2[t + 1:] = rng.normal(0, 50, le2[t + 1:].shape)
        il2[t + 1:] = rng.normal(0, 50, il2[t + 1:].shape)
        tl2[t + 1:] = rng.normal(0, 50, tl2[t + 1:].shape)
        p2, f2, i2, _ = run_filter(le2, il2, tl2, allowed, pi)
        np.testing.assert_array_equal(f2[: t + 1], filt[: t + 1])
        np.testing.assert_array_equal(p2[: t + 1], pred[: t + 1])
        np.testing.assert_array_equal(i2[: t + 1], inc[: t + 1])
        assert not np.array_equal(f2[t + 1:], filt[t + 1:])  # the change did reach the filter
        # the predictive of step t+1 depends on s_{t+1} (its logits) but not on step t+1's emission
        le3 = le.copy()
        le3[t + 1:] += rng.normal(0, 50, le3[t + 1:].shape)
        p3, _, _, _ = run_filter(le3, il, tl, allowed, pi)
        np.testing.assert_array_equal(p3[: t + 2], pred[: t + 2])


def _earlier_runs_at_least(rho, d):
    """Every segment but the last (the current one, still running) lasts at least d steps."""
    cuts = [t for t in range(1, len(rho)) if rho[t] != rho[t - 1]]
    starts = [0, *cuts]
    return all(b - a >= d for a, b in zip(starts[:-1], starts[1:], strict=True))


@pytest.mark.parametrize("name", ["chain", "loop", "multi_start", "forbidden", "two_nodes"])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_min_steps_filter_equals_enumeration_of_long_segment_paths(name, d, seed):
    """With min_steps d the filtered step t is P(rho_t | steps 0..t) over the paths whose every segment
    before the current one lasts >= d steps (enumerated, terminations marginalised); the predictive and the
    batch replay agree with the step-by-step filter, and the increments sum to log P(data, such a path)."""
    k = GRAPHS[name][0]
    args = _random_model(name, 7 if k <= 2 else 6, seed, scale=3.0)
    le, il, tl, allowed, pi = args
    pred, filt, inc, f = run_filter(le, il, tl, allowed, pi, d)
    n = le.shape[0]
    for t in range(n):
        paths = _path_logps((le[: t + 1], il[: t + 1], tl[: t + 1], allowed, pi))
        ok = {rho: lp for rho, lp in paths.items() if _earlier_runs_at_least(rho, d)}
        want = np.zeros(k)
        for rho, lp in ok.items():
            want[rho[-1]] += np.exp(lp)
        np.testing.assert_allclose(filt[t], want / want.sum(), rtol=0, atol=1e-12)
        total = np.logaddexp.reduce(list(ok.values()))
        np.testing.assert_allclose(inc[: t + 1].sum(), total, rtol=1e-10)
        if t == n - 1:
            plain = np.logaddexp.reduce(list(paths.values()))
            assert total < plain  # the constraint removes paths: it is not the model's likelihood
    bp, bf, binc = kernels.online_filter(le, il, tl, allowed, pi, d)
    np.testing.assert_array_equal(bf, filt)
    np.testing.assert_array_equal(bp, pred)
    np.testing.assert_array_equal(binc, inc)


def test_min_steps_one_is_the_plain_filter_and_bad_values_raise():
    rng = np.random.default_rng(11)
    le, il, tl, allowed, pi = random_inputs(rng, 4, 30)
    a = run_filter(le, il, tl, allowed, pi, 1)
    np.testing.assert_array_equal(a[1], kernels.online_filter(le, il, tl, allowed, pi, 1)[1])
    np.testing.assert_allclose(a[1], kernels.filtered(le, il, tl, allowed, pi)[0], atol=1e-12)
    assert not np.allclose(run_filter(le, il, tl, allowed, pi, 4)[1], a[1])
    for bad in (0, -2):
        with pytest.raises(ValueError, match="min_steps"):
            PhaseFilter(allowed, pi, bad)
        with pytest.raises(ValueError, match="min_steps"):
            kernels.online_filter(le, il, tl, allowed, pi, bad)


def test_min_steps_filter_is_causal():
    rng = np.random.default_rng(5)
    le, il, tl, allowed, pi = random_inputs(rng, 5, 40)
    pred, filt, inc, _ = run_filter(le, il, tl, allowed, pi, 4)
    t = 17
    le2, il2, tl2 = le.copy(), il.copy(), tl.copy()
    for x in (le2, il2, tl2):
        x[t + 1:] = rng.normal(0, 50, x[t + 1:].shape)
    p2, f2, i2, _ = run_filter(le2, il2, tl2, allowed, pi, 4)
    np.testing.assert_array_equal(f2[: t + 1], filt[: t + 1])
    np.testing.assert_array_equal(p2[: t + 1], pred[: t + 1])
    np.testing.assert_array_equal(i2[: t + 1], inc[: t + 1])
    assert not np.array_equal(f2[t + 1:], filt[t + 1:])


def test_tracker_keeps_the_models_min_phase(tmp_path):
    """A model with min_phase 2 s at 10 Hz is tracked over paths of >= 20-step phases (the paths its Viterbi
    segmentation keeps; on this demo they differ from the unconstrained ones); with min_phase 0 the tracker
    is the plain forward pass."""
    from itmcd_cli import api

    model = read_model(ROOT / "data" / "example" / "model.yaml")
    ds = read_demoset(ROOT / "data" / "example" / "demos")
    d = ds.demos[0]
    one = replace(model, rate_hz=float(ds.rate_hz), hyper={**model.hyper, "min_phase": 2.0})
    zero = replace(one, hyper={**model.hyper, "min_phase": 0.0})
    steps = starhmm.phase_steps([d], 2.0)[0]
    assert steps == 20 and Tracker(one).filter.d == steps == starhmm.model_min_steps(one)
    assert Tracker(zero).filter.d == 1 and starhmm.model_min_steps(replace(one, rate_hz=None)) == 1
    st = starhmm.prepare(one, [d])[0]
    args = (*starhmm.phase_inputs(one.nodes, st), *starhmm.fsa_structure(one).kernel_args())
    np.testing.assert_array_equal(Tracker(one).replay(d.states, d.actions).filtered,
                                  kernels.online_filter(*args, steps)[1])
    np.testing.assert_allclose(Tracker(zero).replay(d.states, d.actions).filtered, kernels.filtered(*args)[0],
                               atol=1e-12)
    # itmcd track compares the filtered phase with the model's own segmentation (Viterbi, the same min_steps)
    res = api.track(one, ROOT / "data" / "example" / "demos")
    path, _ = kernels.viterbi(*args, min_steps=steps)
    assert res.viterbi_agreement[0] == float(np.mean(res.tracks[0].phase == path))
    assert res.viterbi_agreement[0] != float(np.mean(res.tracks[0].phase == kernels.viterbi(*args)[0]))
    assert res.min_steps == 20 and "over paths whose phases last >= 20 steps (min_phase 2 s)" in res.lines()[0]
    assert api.track(zero, ROOT / "data" / "example" / "demos").lines()[0].endswith("tracked over every path")


def test_impossible_step_makes_the_filter_lost():
    allowed = np.array([[True, True], [False, True], [True, False]])
    le = np.zeros((3, 2))
    le[1, :] = -np.inf
    f = PhaseFilter(allowed)
    assert np.isfinite(f.step(le[0], np.zeros(2), np.zeros(2))[2])
    pred, filt, inc = f.step(le[1], np.zeros(2), np.zeros(2))
    assert inc == -np.inf and f.lost and np.isnan(filt).all()
    f.reset()
    assert not f.lost and f.t == 0


@pytest.mark.parametrize("which, demonstrated", [("example", True), ("blocksort", True), ("blocksort", False)])
def test_tracker_on_a_real_model_equals_the_forward_pass(which, demonstrated, tmp_path):
    """The forward pass of the emission the model scores demos with (the blocksort model scores its policies:
    the actions' density too); of the dynamics alone for an executor's own actions (``demonstrated=False``)."""
    if which == "example":
        model = read_model(ROOT / "data" / "example" / "model.yaml")
        demos = read_demoset(ROOT / "data" / "example" / "demos").demos[:2]
    else:
        model, demos = blocksort_model(tmp_path)
        assert scores_policy(model.hyper)  # the recommended default: the two emissions differ
    # the plain forward pass: no minimum phase (with one, test_tracker_keeps_the_models_min_phase)
    model = replace(model, hyper={**model.hyper, "min_phase": 0.0})
    tracker = Tracker(model, demonstrated=demonstrated)
    structure = starhmm.fsa_structure(model)
    for d in demos:
        st = starhmm.prepare(model, [d], scoring=demonstrated)[0]
        other = starhmm.prepare(model, [d], scoring=not demonstrated)[0]
        if which == "blocksort":
            assert st.joint == demonstrated and other.joint != demonstrated
        want, ll = kernels.filtered(*starhmm.phase_inputs(model.nodes, st), *structure.kernel_args())
        if which == "blocksort":
            _, ll_other = kernels.filtered(*starhmm.phase_inputs(model.nodes, other), *structure.kernel_args())
            assert abs(ll - ll_other) > 1.0  # the test tells the two emissions apart
        tracker.reset()
        got, lls = [], []
        for t in range(d.steps - 1):
            p = tracker.predict(d.states[t])
            step = tracker.update(d.states[t], d.actions[t], d.states[t + 1])
            np.testing.assert_allclose(p, step.predicted, atol=1e-12)
            assert step.t == t and 0 <= step.phase < model.kappa and step.term.shape == (model.kappa,)
            got.append(step.filtered)
            lls.append(step.loglik)
        np.testing.assert_allclose(np.array(got), want, rtol=0, atol=1e-12)
        assert abs(sum(lls) - ll) <= 1e-8 * abs(ll)
        rep = tracker.replay(d.states, d.actions)
        np.testing.assert_allclose(rep.filtered, want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rep.phase, np.argmax(rep.filtered, axis=1))


def blocksort_model(tmp_path):
    """A user-defined R model from the shipped pool (EM skipped: fast)."""
    from itmcd_cli import api

    pool = read_demoset_cached(tmp_path)
    res = api.init(pool, out=tmp_path / "R", name="R", task=ROOT / "data/blocksort/tasks/R.yaml", refine=False)
    return res.model, read_demoset(pool).demos[:2]


def read_demoset_cached(tmp_path):
    from itmcd_cli import api

    srcs = sorted((ROOT / "data/blocksort/pool").glob("red_*.mcap"))[:4]
    api.ingest(srcs, mapping=ROOT / "data/blocksort/pool/mapping.yaml", out=tmp_path / "pool")
    return tmp_path / "pool"
