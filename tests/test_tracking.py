"""The online tracker is the forward pass, one step at a time: its filtered probabilities equal the forward
pass's normalised messages (random models, a shipped model) and brute force on truncated data; it is
causal; its predictive distribution is the filtered one of the step before pushed through M_t."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_kernels import brute_force

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model import kernels, starhmm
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


def run_filter(le, il, tl, allowed, pi):
    f = PhaseFilter(allowed, pi)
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


@pytest.mark.parametrize("which", ["example", "blocksort"])
def test_tracker_on_a_real_model_equals_the_forward_pass(which, tmp_path):
    if which == "example":
        model = read_model(ROOT / "data" / "example" / "model.yaml")
        demos = read_demoset(ROOT / "data" / "example" / "demos").demos[:2]
    else:
        model, demos = blocksort_model(tmp_path)
    tracker = Tracker(model)
    structure = starhmm.fsa_structure(model)
    for d in demos:
        st = starhmm.prepare(model, [d])[0]
        want, ll = kernels.filtered(*starhmm.phase_inputs(model.nodes, st), *structure.kernel_args())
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
