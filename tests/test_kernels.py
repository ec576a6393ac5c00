"""Tests for itmcd_cli.model.kernels: brute force, hmmlearn equivalence, scale, exact zeros, validation."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

from itmcd_cli.model import kernels
from itmcd_cli.model.kernels import forward_backward, log_likelihood, log_likelihood_and_viterbi, viterbi

NEG_INF = -np.inf


# ----------------------------------------------------------------------------------------------
# independent log-space reference
# ----------------------------------------------------------------------------------------------


def _log_init_table(init_logit, allowed, pi):
    """logInit[t, i, j] for every step t and row i (row K = START), from the definition."""
    n, k = init_logit.shape
    W = np.where(allowed, pi, 0.0)
    with np.errstate(divide="ignore"):
        logW = np.log(W)
    logsig = -np.logaddexp(0.0, -init_logit)
    out = np.full((n, k + 1, k), NEG_INF)
    for t in range(n):
        for i in range(k + 1):
            row = logW[i] + logsig[t]
            z = np.logaddexp.reduce(row)
            if z > NEG_INF:
                out[t, i] = row - z
    return out


def brute_force(log_emit, init_logit, term_logit, allowed, pi):
    """Enumerate every phase path and every termination configuration."""
    n, k = log_emit.shape
    log_init = _log_init_table(init_logit, allowed, pi)
    logb = -np.logaddexp(0.0, -term_logit)
    log1mb = -np.logaddexp(0.0, term_logit)
    records = []
    path_lp = {}
    for rho in itertools.product(range(k), repeat=n):
        for eps in itertools.product((0, 1), repeat=n - 1):
            lp = log_init[0, k, rho[0]] + sum(log_emit[t, rho[t]] for t in range(n))
            for t in range(1, n):
                i, j = rho[t - 1], rho[t]
                if eps[t - 1]:
                    lp += logb[t, i] + log_init[t, i, j]
                elif i == j:
                    lp += log1mb[t, i]
                else:
                    lp = NEG_INF
                if lp == NEG_INF:
                    break
            if lp == NEG_INF:
                continue
            records.append((rho, eps, lp))
            path_lp[rho] = np.logaddexp(path_lp.get(rho, NEG_INF), lp)
    if not records:
        return None
    loglik = np.logaddexp.reduce([r[2] for r in records])
    gamma = np.zeros((n, k))
    term_post = np.zeros((n, k))
    enter_post = np.zeros((n, k))
    trans = np.zeros((k + 1, k))
    for rho, eps, lp in records:
        w = np.exp(lp - loglik)
        trans[k, rho[0]] += w
        enter_post[0, rho[0]] += w
        for t in range(n):
            gamma[t, rho[t]] += w
            if t >= 1 and eps[t - 1]:
                term_post[t, rho[t - 1]] += w
                enter_post[t, rho[t]] += w
                trans[rho[t - 1], rho[t]] += w
    best = max(path_lp, key=path_lp.get)
    return loglik, gamma, term_post, enter_post, trans, np.array(best), path_lp[best]


def _graph(k, edges, start, pi_zero=()):
    allowed = np.zeros((k + 1, k), dtype=bool)
    allowed[np.arange(k), np.arange(k)] = True
    for i, j in edges:
        allowed[i, j] = True
    for j in start:
        allowed[k, j] = True
    return allowed, pi_zero


GRAPHS = {
    "chain": (3, [(0, 1), (1, 2)], [0], ()),
    "branch": (3, [(0, 1), (0, 2)], [0], ()),
    "loop": (3, [(0, 1), (1, 2), (2, 0)], [0], ()),
    "multi_start": (3, [(0, 2), (1, 0)], [0, 1, 2], ()),
    # allowed but pi 0 counts as forbidden; several START children, one with pi 0
    "forbidden": (3, [(0, 1), (0, 2), (1, 2), (2, 1)], [0, 1, 2], ((0, 2), (3, 1), (2, 2))),
    "two_nodes": (2, [(0, 1), (1, 0)], [0, 1], ()),
    "single": (1, [], [0], ()),
}


def _random_model(name, n, seed, scale=2.0):
    k, edges, start, pi_zero = GRAPHS[name]
    allowed, _ = _graph(k, edges, start)
    rng = np.random.default_rng(seed)
    pi = rng.uniform(0.2, 2.0, size=(k + 1, k))
    for i, j in pi_zero:
        pi[i, j] = 0.0
    log_emit = rng.normal(scale=scale, size=(n, k))
    init_logit = rng.normal(scale=2.0, size=(n, k))
    term_logit = rng.normal(scale=2.0, size=(n, k))
    return log_emit, init_logit, term_logit, allowed, pi


def _check_against_brute(args):
    ref = brute_force(*args)
    assert ref is not None
    loglik, gamma, term_post, enter_post, trans, best, best_lp = ref
    post = forward_backward(*args)
    np.testing.assert_allclose(post.loglik, loglik, rtol=1e-9)
    np.testing.assert_allclose(log_likelihood(*args), loglik, rtol=1e-9)
    for got, want in (
        (post.gamma, gamma),
        (post.term_post, term_post),
        (post.enter_post, enter_post),
        (post.trans_counts, trans),
    ):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    path, logp = viterbi(*args)
    assert path.dtype == np.int64
    np.testing.assert_array_equal(path, best)
    np.testing.assert_allclose(logp, best_lp, rtol=1e-9)
    # both from one computation of the per-step pieces: the same numbers as the separate calls
    ll2, path2, logp2 = log_likelihood_and_viterbi(*args)
    assert ll2 == log_likelihood(*args) and logp2 == logp
    np.testing.assert_array_equal(path2, path)


@pytest.mark.parametrize("name", sorted(GRAPHS))
@pytest.mark.parametrize("seed", [0, 1])
def test_brute_force(name, seed):
    k = GRAPHS[name][0]
    n = {1: 6, 2: 6, 3: 5}[k]
    _check_against_brute(_random_model(name, n, seed))


def test_brute_force_longer_chain():
    _check_against_brute(_random_model("loop", 6, 7))


def test_brute_force_extreme_values():
    """Initiation logits near -900 (exact Init rows) and emission gaps of ~1000 nats (exact columns)."""
    n = 6
    log_emit, init_logit, term_logit, allowed, pi = _random_model("loop", n, 3)
    init_logit[2:4, 1:] = -900.0 + np.arange(4).reshape(2, 2)  # rows 1, 2 need exact Init rows
    init_logit[2:4, 0] = 1.0
    log_emit[3, 0] = 0.0
    log_emit[3, 1:] = -1000.0  # per-step forward normaliser underflows for some states
    log_emit[4, :] = [-1200.0, 3.0, -1100.0]
    args = (log_emit, init_logit, term_logit, allowed, pi)
    _check_against_brute(args)


# ----------------------------------------------------------------------------------------------
# stationary special case vs hmmlearn
# ----------------------------------------------------------------------------------------------


def test_stationary_matches_hmmlearn():
    hmm = pytest.importorskip("hmmlearn.hmm")
    k, d, n = 3, 2, 400
    allowed, _ = _graph(k, [(0, 1), (1, 2), (2, 0), (0, 2)], [0, 1])
    rng = np.random.default_rng(11)
    pi = rng.uniform(0.5, 2.0, size=(k + 1, k))
    b_init = rng.normal(size=k)
    b_term = rng.normal(size=k) - 1.5
    init_logit = np.tile(b_init, (n, 1))
    term_logit = np.tile(b_term, (n, 1))
    log_init = _log_init_table(init_logit[:2], allowed, pi)[1]
    beta = 1.0 / (1.0 + np.exp(-b_term))
    M = beta[:, None] * np.exp(log_init[:k]) + np.diag(1.0 - beta)
    startprob = np.exp(log_init[k])
    assert np.allclose(M.sum(1), 1.0) and (M[1, 0] == 0.0)

    means = rng.normal(scale=3.0, size=(k, d))
    covars = rng.uniform(0.5, 2.0, size=(k, d))
    model = hmm.GaussianHMM(n_components=k, covariance_type="diag", init_params="", params="")
    model.startprob_ = startprob
    model.transmat_ = M
    model.means_ = means
    model.covars_ = covars
    X, _ = model.sample(n, random_state=5)
    log_emit = -0.5 * (
        d * np.log(2 * np.pi)
        + np.log(covars).sum(1)[None, :]
        + (((X[:, None, :] - means[None]) ** 2) / covars[None]).sum(-1)
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want_ll = model.score(X)
        want_lp, want_path = model.decode(X, algorithm="viterbi")
    args = (log_emit, init_logit, term_logit, allowed, pi)
    np.testing.assert_allclose(forward_backward(*args).loglik, want_ll, rtol=1e-9)
    path, logp = viterbi(*args)
    np.testing.assert_array_equal(path, want_path)
    np.testing.assert_allclose(logp, want_lp, rtol=1e-9)
    # hmmlearn's posteriors too
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        _, want_gamma = model.score_samples(X)
    np.testing.assert_allclose(forward_backward(*args).gamma, want_gamma, rtol=1e-7, atol=1e-10)


def test_stationary_wide_gaps_skipped_phase_matches_hmmlearn():
    """Data skips phase 1 of a chain; emission gaps of ~5000 nats (a scaled recursion loses this)."""
    hmm = pytest.importorskip("hmmlearn.hmm")
    k, n = 3, 100
    allowed, _ = _graph(k, [(0, 1), (1, 2)], [0])
    pi = np.ones((k + 1, k))
    init_logit = np.tile([0.3, -0.2, 0.1], (n, 1))
    term_logit = np.tile([-2.0, -1.0, -3.0], (n, 1))
    log_init = _log_init_table(init_logit[:2], allowed, pi)[1]
    beta = 1.0 / (1.0 + np.exp(-term_logit[0]))
    M = beta[:, None] * np.exp(log_init[:k]) + np.diag(1.0 - beta)
    means = np.array([[0.0], [10.0], [20.0]])
    covars = np.full((k, 1), 0.01)
    model = hmm.GaussianHMM(n_components=k, covariance_type="diag", init_params="", params="")
    model.startprob_ = np.exp(log_init[k])
    model.transmat_ = M
    model.means_ = means
    model.covars_ = covars
    rng = np.random.default_rng(8)
    X = np.concatenate([rng.normal(0.0, 0.1, 50), rng.normal(20.0, 0.1, 50)])[:, None]
    log_emit = -0.5 * (np.log(2 * np.pi * covars[:, 0])[None] + (X - means[:, 0][None]) ** 2 / covars[:, 0][None])
    assert np.ptp(log_emit, axis=1).max() > 4000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want_ll = model.score(X)
        want_lp, want_path = model.decode(X, algorithm="viterbi")
        _, want_gamma = model.score_samples(X)
    args = (log_emit, init_logit, term_logit, allowed, pi)
    post = forward_backward(*args)
    np.testing.assert_allclose(post.loglik, want_ll, rtol=1e-9)
    np.testing.assert_allclose(post.gamma, want_gamma, rtol=1e-6, atol=1e-9)
    path, logp = viterbi(*args)
    np.testing.assert_array_equal(path, want_path)
    np.testing.assert_allclose(logp, want_lp, rtol=1e-9)
    assert (path == 1).sum() == 1


def dense_log_reference(log_emit, init_logit, term_logit, allowed, pi):
    """Textbook log-space forward-backward over the dense (N, K+1, K) transition table."""
    from scipy.special import logsumexp

    n, k = log_emit.shape
    log_init = _log_init_table(init_logit, allowed, pi)
    logb = -np.logaddexp(0.0, -term_logit)
    log1mb = -np.logaddexp(0.0, term_logit)
    log_xi_part = logb[:, :, None] + log_init[:, :k]  # terminate and (re-)initiate
    log_m = log_xi_part.copy()
    idx = np.arange(k)
    log_m[:, idx, idx] = np.logaddexp(log1mb, log_xi_part[:, idx, idx])
    la = np.empty((n, k))
    la[0] = log_init[0, k] + log_emit[0]
    for t in range(1, n):
        la[t] = logsumexp(la[t - 1][:, None] + log_m[t], axis=0) + log_emit[t]
    loglik = logsumexp(la[-1])
    lb = np.zeros((n, k))
    for t in range(n - 1, 0, -1):
        lb[t - 1] = logsumexp(log_m[t] + (log_emit[t] + lb[t])[None, :], axis=1)
    gamma = np.exp(la + lb - loglik)
    term_post = np.zeros((n, k))
    enter_post = np.zeros((n, k))
    trans = np.zeros((k + 1, k))
    enter_post[0] = trans[k] = gamma[0]
    for t in range(1, n):
        xi = np.exp(la[t - 1][:, None] + log_xi_part[t] + (log_emit[t] + lb[t])[None, :] - loglik)
        term_post[t] = xi.sum(1)
        enter_post[t] = xi.sum(0)
        trans[:k] += xi
    return loglik, gamma, term_post, enter_post, trans


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wide_gaps_against_dense_log_reference(seed):
    """Long sequences with emission gaps of thousands of nats and state-dependent logits."""
    n, k = 400, 4
    rng = np.random.default_rng(seed)
    allowed, _ = _graph(k, [(0, 1), (1, 2), (2, 3), (1, 3), (3, 1)], [0, 1])
    pi = rng.uniform(0.2, 2.0, size=(k + 1, k))
    means = np.arange(k) * 3.0
    # piecewise-constant data visiting phases in an order the graph does not always allow
    seg = rng.integers(0, k, size=n // 20).repeat(20)
    x = means[seg] + rng.normal(scale=0.05, size=n)
    log_emit = -0.5 * ((x[:, None] - means[None]) / 0.05) ** 2
    init_logit = rng.normal(scale=3.0, size=(n, k))
    term_logit = rng.normal(scale=3.0, size=(n, k)) - 1.0
    args = (log_emit, init_logit, term_logit, allowed, pi)
    want = dense_log_reference(*args)
    post = forward_backward(*args)
    np.testing.assert_allclose(post.loglik, want[0], rtol=1e-9)
    for got, ref in zip(post[1:], want[1:], strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)


def dense_log_viterbi(log_emit, init_logit, term_logit, allowed, pi):
    """Textbook log-space max-product over the dense (N, K, K) transition table: (path, log P)."""
    n, k = log_emit.shape
    log_init = _log_init_table(init_logit, allowed, pi)
    logb = -np.logaddexp(0.0, -term_logit)
    log1mb = -np.logaddexp(0.0, term_logit)
    log_m = logb[:, :, None] + log_init[:, :k]
    idx = np.arange(k)
    log_m[:, idx, idx] = np.logaddexp(log1mb, log_m[:, idx, idx])
    delta = log_init[0, k] + log_emit[0]
    back = np.zeros((n, k), dtype=int)
    for t in range(1, n):
        cand = delta[:, None] + log_m[t]
        back[t] = cand.argmax(0)
        delta = cand.max(0) + log_emit[t]
    path = np.empty(n, dtype=int)
    path[-1] = delta.argmax()
    for t in range(n - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, delta.max()


def test_pieces_against_log_space_reference(monkeypatch):
    """Each per-step piece (kernels._prep, made in blocks of kernels._BLOCK rows from vectorised exp/log) equals
    its definition evaluated in log space, also where the fast probability-space forms underflow: a stay
    factor whose both branches are below 1e-300 (termination logit 800, its own initiation -800), rows of
    tiny normalisers (every initiation logit -800), rows where no phase can be initiated (-inf)."""
    from scipy.special import logsumexp

    monkeypatch.setattr(kernels, "_BLOCK", 16)
    rng = np.random.default_rng(3)
    n, k = 60, 4
    il = rng.normal(scale=3.0, size=(n, k))
    tl = rng.normal(scale=3.0, size=(n, k))
    il[5:9, 2], tl[5:9, 2] = -800.0, 800.0  # M_ii = e^-800 + e^-800-ish: needs the exact logaddexp
    il[20] = -800.0  # Z_i ~ e^-800 for every row: exact log normalisers
    il[30] = -np.inf  # no phase can be initiated
    il[31:33, 1], tl[40:43, 0], tl[44, 3] = np.inf, np.inf, -np.inf
    allowed = np.ones((k + 1, k), bool)
    allowed[0, 3] = allowed[2, 1] = False
    pi = rng.uniform(0.2, 2.0, size=(k + 1, k))
    W, logW = kernels.transition_weights(allowed, pi, k)
    logsig, lq, l1b, sig, lmax, diag = kernels._prep(il, tl, W, logW)
    with np.errstate(divide="ignore", invalid="ignore"):
        ls_ref = -np.logaddexp(0.0, -il)
        lb_ref = -np.logaddexp(0.0, -tl)
        l1b_ref = -np.logaddexp(0.0, tl)
        logz = logsumexp(logW[None, :k, :] + ls_ref[:, None, :], axis=2)
        lq_ref = np.where((logz == -np.inf) | (lb_ref == -np.inf), -np.inf, lb_ref - logz)
        lmax_ref = ls_ref.max(axis=1)
        sig_ref = np.where(lmax_ref[:, None] > -np.inf, np.exp(ls_ref - lmax_ref[:, None]), 0.0)
        diag_ref = np.logaddexp(l1b_ref, lq_ref + np.diagonal(logW)[None] + ls_ref)
    assert (diag_ref[5:9, 2] < -700).all()  # the rows meant to need the exact form do
    for got, want in ((logsig, ls_ref), (lq, lq_ref), (l1b, l1b_ref), (sig, sig_ref), (lmax, lmax_ref),
                      (diag, diag_ref)):
        got, want = got[1:], want[1:]  # row 0 unused
        np.testing.assert_array_equal(np.isneginf(got), np.isneginf(want))
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("block", [37, 1024])
@pytest.mark.parametrize("seed", [0, 1])
def test_blocked_pieces_against_dense_log_reference(monkeypatch, block, seed):
    """The per-step pieces are made block by block (kernels._BLOCK rows) and the standalone Viterbi runs on
    each block as it is made: across block boundaries (uneven last block) and with extreme logits (-800,
    +-inf: the exact fallbacks), it equals the dense references, and the Viterbi run on the forward pass's
    pieces (log_likelihood_and_viterbi) gives the same path and log-probability."""
    monkeypatch.setattr(kernels, "_BLOCK", block)
    n, k = 1500, 4
    rng = np.random.default_rng(seed)
    allowed, _ = _graph(k, [(0, 1), (1, 2), (2, 3), (1, 3), (3, 1)], [0, 1])
    pi = rng.uniform(0.2, 2.0, size=(k + 1, k))
    log_emit = rng.normal(scale=4.0, size=(n, k))
    init_logit = rng.normal(scale=3.0, size=(n, k))
    term_logit = rng.normal(scale=3.0, size=(n, k)) - 1.0
    for logit, values in ((init_logit, (-800.0, -np.inf, np.inf)), (term_logit, (-800.0, 800.0, -np.inf))):
        for v in values:
            pos = rng.choice(n * k, size=n // 20, replace=False)
            logit.flat[pos] = v
    init_logit[rng.choice(n, size=5, replace=False)] = -800.0  # whole steps of tiny sigmoids
    init_logit[:, 0] = np.maximum(init_logit[:, 0], -5.0)  # phase 0 can always start the demo
    args = (log_emit, init_logit, term_logit, allowed, pi)
    want_path, want_lp = dense_log_viterbi(*args)
    assert np.isfinite(want_lp)
    path, logp = viterbi(*args)
    np.testing.assert_array_equal(path, want_path)
    np.testing.assert_allclose(logp, want_lp, rtol=1e-10)
    ll, path2, logp2 = log_likelihood_and_viterbi(*args)
    np.testing.assert_array_equal(path2, path)
    assert logp2 == logp
    want = dense_log_reference(*args)
    np.testing.assert_allclose(ll, want[0], rtol=1e-10)
    post = forward_backward(*args)
    np.testing.assert_allclose(post.loglik, want[0], rtol=1e-10)
    for got, ref in zip(post[1:], want[1:], strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# scale
# ----------------------------------------------------------------------------------------------


def _big_model(n=100_000, k=10, seed=0):
    rng = np.random.default_rng(seed)
    allowed = rng.random((k + 1, k)) < 0.4
    allowed[np.arange(k), np.arange(k)] = True
    allowed[k, 0] = True
    pi = rng.uniform(0.1, 1.0, size=(k + 1, k))
    means = rng.normal(size=k)
    # widely separated Gaussian log-densities: gaps of thousands of nats between phases
    x = rng.normal(size=n) * 3.0
    log_emit = -0.5 * ((x[:, None] - means[None]) / 0.05) ** 2
    init_logit = rng.normal(scale=3.0, size=(n, k))
    term_logit = rng.normal(scale=3.0, size=(n, k)) - 2.0
    return log_emit, init_logit, term_logit, allowed, pi


def test_long_sequence_stays_finite_and_normalised():
    args = _big_model()
    post = forward_backward(*args)
    assert np.isfinite(post.loglik)
    np.testing.assert_allclose(post.gamma.sum(1), 1.0, atol=1e-9)
    assert np.all(post.gamma >= 0.0)
    # internal consistency of the transition posteriors
    np.testing.assert_array_equal(post.term_post[0], 0.0)
    np.testing.assert_allclose(post.term_post[1:].sum(1), post.enter_post[1:].sum(1), atol=1e-9)
    k = post.gamma.shape[1]
    np.testing.assert_allclose(post.trans_counts[:k].sum(1), post.term_post.sum(0), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(post.trans_counts[:k].sum(0), post.enter_post[1:].sum(0), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(log_likelihood(*args), post.loglik, rtol=1e-12)
    path, logp = viterbi(*args)
    assert np.isfinite(logp) and logp <= post.loglik
    assert path.shape == (len(post.gamma),) and path.min() >= 0


# ----------------------------------------------------------------------------------------------
# exact zeros for forbidden transitions
# ----------------------------------------------------------------------------------------------


def test_forbidden_transitions_are_exactly_impossible():
    k, n = 3, 120
    # 0 -> 2 not allowed; 1 -> 0 allowed but with pi 0; START -> only 0
    allowed, _ = _graph(k, [(0, 1), (1, 2), (1, 0)], [0])
    pi = np.ones((k + 1, k))
    pi[1, 0] = 0.0
    log_emit = np.full((n, k), -30.0)
    log_emit[: n // 2, 0] = 0.0
    log_emit[n // 2:, 2] = 0.0  # data wants 0 -> 2 directly; node 1 is terrible everywhere
    log_emit[n // 2 + 5: n // 2 + 10, 0] = 0.5  # ... and then briefly 2 -> 0 (impossible)
    rng = np.random.default_rng(2)
    init_logit = rng.normal(size=(n, k))
    term_logit = rng.normal(size=(n, k))
    args = (log_emit, init_logit, term_logit, allowed, pi)
    W = np.where(allowed, pi, 0.0)

    path, logp = viterbi(*args)
    assert np.isfinite(logp)
    assert W[k, path[0]] > 0
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert a == b or W[a, b] > 0, (a, b)
    assert 1 in path  # had to go through node 1

    post = forward_backward(*args)
    assert np.isfinite(post.loglik)
    forbidden = W[:k] == 0
    assert np.all(post.trans_counts[:k][forbidden] == 0.0)
    assert np.all(post.trans_counts[k][W[k] == 0] == 0.0)
    assert np.all(post.gamma[0, 1:] == 0.0) and post.gamma[1, 2] == 0.0
    assert np.all(post.enter_post[0, 1:] == 0.0) and post.enter_post[1, 2] == 0.0
    # node 2 has no way out but itself, so mass terminating in 2 re-enters 2
    np.testing.assert_allclose(post.trans_counts[2, 2], post.term_post[:, 2].sum(), rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# impossible data
# ----------------------------------------------------------------------------------------------


def _impossible():
    k, n = 2, 8
    allowed, _ = _graph(k, [], [0])  # START -> 0; 0 may only stay
    rng = np.random.default_rng(4)
    log_emit = rng.normal(size=(n, k))
    log_emit[5, 0] = -np.inf
    return log_emit, rng.normal(size=(n, k)), rng.normal(size=(n, k)), allowed, np.ones((k + 1, k))


def test_impossible_data():
    args = _impossible()
    assert log_likelihood(*args) == -np.inf
    post = forward_backward(*args)
    assert post.loglik == -np.inf
    for arr in post[1:]:
        assert np.isnan(arr).all()
    path, logp = viterbi(*args)
    assert logp == -np.inf
    np.testing.assert_array_equal(path, np.full(len(args[0]), -1))
    assert path.dtype == np.int64


def test_impossible_start():
    log_emit, il, tl, allowed, pi = _impossible()
    log_emit[5, 0] = 0.0
    pi[-1] = 0.0  # START has no children with positive weight
    assert log_likelihood(log_emit, il, tl, allowed, pi) == -np.inf
    assert viterbi(log_emit, il, tl, allowed, pi)[1] == -np.inf


def test_minus_inf_emissions_possible_elsewhere():
    log_emit, il, tl, allowed, pi = _impossible()
    allowed[0, 1] = True  # now 0 -> 1 is possible, data at t=5 forces it
    _check_against_brute((log_emit[:6], il[:6], tl[:6], allowed, pi))


def test_single_step():
    args = _random_model("multi_start", 1, 9)
    _check_against_brute(args)
    post = forward_backward(*args)
    np.testing.assert_array_equal(post.term_post, 0.0)


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------


def _good(n=4, k=3):
    rng = np.random.default_rng(0)
    allowed = np.ones((k + 1, k), dtype=bool)
    return dict(
        log_emit=rng.normal(size=(n, k)),
        init_logit=rng.normal(size=(n, k)),
        term_logit=rng.normal(size=(n, k)),
        allowed=allowed,
        pi=np.ones((k + 1, k)),
    )


@pytest.mark.parametrize(
    "name, bad",
    [
        ("log_emit", np.zeros(4)),
        ("log_emit", np.zeros((0, 3))),
        ("init_logit", np.zeros((4, 2))),
        ("init_logit", np.zeros((3, 3))),
        ("term_logit", np.zeros((4, 4))),
        ("allowed", np.ones((3, 3), dtype=bool)),
        ("allowed", np.ones((4, 4), dtype=bool)),
        ("pi", np.ones((3, 3))),
        ("pi", np.ones(12)),
    ],
)
@pytest.mark.parametrize("fn", [forward_backward, log_likelihood, viterbi])
def test_bad_shapes_raise(fn, name, bad):
    kw = _good()
    kw[name] = bad
    with pytest.raises(ValueError, match=name):
        fn(**kw)


@pytest.mark.parametrize(
    "name, mutate",
    [
        ("log_emit", lambda a: a.__setitem__((1, 1), np.nan)),
        ("log_emit", lambda a: a.__setitem__((1, 1), np.inf)),
        ("init_logit", lambda a: a.__setitem__((0, 0), np.nan)),
        ("term_logit", lambda a: a.__setitem__((2, 1), np.nan)),
        ("pi", lambda a: a.__setitem__((0, 0), -1.0)),
        ("pi", lambda a: a.__setitem__((0, 0), np.inf)),
    ],
)
def test_bad_values_raise(name, mutate):
    kw = _good()
    mutate(kw[name])
    with pytest.raises(ValueError, match=name):
        forward_backward(**kw)


def test_allowed_must_be_boolean_like():
    kw = _good()
    kw["allowed"] = np.full((4, 3), 2)
    with pytest.raises(ValueError, match="allowed"):
        viterbi(**kw)
    kw["allowed"] = np.ones((4, 3), dtype=int)  # 0/1 integers are accepted
    assert np.isfinite(viterbi(**kw)[1])


def test_infinite_logits_are_accepted():
    args = list(_random_model("chain", 5, 5))
    args[1][2, 1] = np.inf
    args[2][3, 0] = -np.inf
    args[2][4, 1] = np.inf
    _check_against_brute(tuple(args))


# ----------------------------------------------------------------------------------------------
# Viterbi with a minimum segment length
# ----------------------------------------------------------------------------------------------


def _runs_at_least(rho, d):
    runs, count = [], 1
    for a, b in zip(rho[:-1], rho[1:], strict=True):
        if a == b:
            count += 1
        else:
            runs.append(count)
            count = 1
    runs.append(count)
    return min(runs) >= d


def _path_logps(args):
    """log P(rho, data) of every phase path (terminations marginalised), by enumeration."""
    log_emit, init_logit, term_logit, allowed, pi = args
    n, k = log_emit.shape
    log_init = _log_init_table(init_logit, allowed, pi)
    logb = -np.logaddexp(0.0, -term_logit)
    log1mb = -np.logaddexp(0.0, term_logit)
    out = {}
    for rho in itertools.product(range(k), repeat=n):
        lp = log_init[0, k, rho[0]] + log_emit[0, rho[0]]
        for t in range(1, n):
            i, j = rho[t - 1], rho[t]
            move = logb[t, i] + log_init[t, i, j]
            lp += np.logaddexp(log1mb[t, i], move) if i == j else move
            lp += log_emit[t, j]
        if lp > NEG_INF:
            out[rho] = lp
    return out


@pytest.mark.parametrize("name", ["chain", "loop", "multi_start", "forbidden", "two_nodes"])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_min_steps_viterbi_is_the_best_path_with_long_segments(name, d, seed):
    k = GRAPHS[name][0]
    args = _random_model(name, 7 if k <= 2 else 6, seed, scale=3.0)
    paths = _path_logps(args)
    ok = {rho: lp for rho, lp in paths.items() if _runs_at_least(rho, d)}
    best = max(ok, key=ok.get)
    path, logp = viterbi(*args, min_steps=d)
    np.testing.assert_array_equal(path, best)
    np.testing.assert_allclose(logp, ok[best], rtol=1e-9)
    # the constraint costs probability only when the free optimum has a short segment
    free_best = max(paths, key=paths.get)
    assert logp <= paths[free_best] + 1e-9
    if _runs_at_least(free_best, d):
        np.testing.assert_array_equal(path, free_best)


def test_min_steps_one_is_plain_viterbi_and_short_demo_falls_back():
    args = _random_model("loop", 6, 3, scale=3.0)
    p1, l1 = viterbi(*args)
    p2, l2 = viterbi(*args, min_steps=1)
    np.testing.assert_array_equal(p1, p2)
    assert l1 == l2
    # a demo shorter than the constraint: no path satisfies it; the best one-segment path is returned
    log_emit, init_logit, term_logit, allowed, pi = args
    short = (log_emit[:3], init_logit[:3], term_logit[:3], allowed, pi)
    paths = _path_logps(short)
    single = {rho: lp for rho, lp in paths.items() if len(set(rho)) == 1}
    path, logp = viterbi(*short, min_steps=5)
    np.testing.assert_array_equal(path, max(single, key=single.get))
    np.testing.assert_allclose(logp, max(single.values()), rtol=1e-9)
    with pytest.raises(ValueError, match="min_steps"):
        viterbi(*args, min_steps=0)
