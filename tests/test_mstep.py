"""The M-step's batched fits against independent references: every node's dynamics and policy from one
design against a direct penalised least squares, the termination fits of all nodes against scipy run to a
tight tolerance, and the initiation Newton fit on larger dense problems against scipy."""

from __future__ import annotations

import numpy as np
import pytest
from reference_fits import assert_initiation_reaches_reference
from scipy.optimize import minimize
from scipy.special import log_expit

from itmcd_cli.model import classifiers, dynamics


def _augmented_lstsq(X, Y, w, lam, pen_scale):
    """argmin sum_t w_t |y_t - C^T x_t|^2 + lam |diag(pen_scale) C|^2 by lstsq on rows sqrt(w) [X | Y] plus
    sqrt(lam) rows (pen_scale 0 for free columns)."""
    p = X.shape[1]
    Xa = np.vstack([X * np.sqrt(w)[:, None], np.sqrt(lam) * np.diag(pen_scale)])
    Ya = np.vstack([Y * np.sqrt(w)[:, None], np.zeros((p, Y.shape[1]))])
    return np.linalg.lstsq(Xa, Ya, rcond=None)[0]


@pytest.mark.parametrize("offset", [False, True])
def test_dynamics_and_policies_of_all_nodes_equal_direct_least_squares(offset):
    rng = np.random.default_rng(3)
    N, n, m, K = 400, 3, 2, 4
    S = rng.normal(size=(N, n)) * [1.0, 4.0, 0.3] + [0.5, -2.0, 1.0]
    A = rng.normal(size=(N, m)) * [2.0, 0.5]
    S1 = S + A @ rng.normal(size=(m, n)) + 0.05 * rng.normal(size=(N, n)) + (0.3 if offset else 0.0)
    w = rng.dirichlet(np.ones(K), size=N)
    w[:, 3] = 0.0
    w[:4, 3] = 1.0  # too little weight for either fit: None
    ridge, ref = 0.02, np.array([90.0, 110.0, 130.0, 1.0])
    cs = dynamics.regressor_scale(S, A, offset)
    tiny_floor = np.full(n, 1e-12)
    dyns, pols = dynamics.fit_dynamics_nodes(S, A, S1, w, floor=tiny_floor, ridge=ridge, offset=offset,
                                             col_scale=cs, ref_weight=ref, action_floor=np.full(m, 1e-12))
    assert dyns[3] is None and pols[3] is None
    X = np.hstack([S, A] + ([np.ones((N, 1))] if offset else []))
    for k in range(3):
        lam, W = ridge * ref[k], w[:, k].sum()
        pen = np.r_[cs[: n + m], [0.0] if offset else []]
        C = _augmented_lstsq(X, S1 - S, w[:, k], lam, pen)
        np.testing.assert_allclose(dyns[k].A, np.eye(n) + C[:n].T, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(dyns[k].B, C[n:n + m].T, rtol=1e-9, atol=1e-11)
        if offset:
            np.testing.assert_allclose(dyns[k].c, C[-1], rtol=1e-9, atol=1e-11)
        R = S1 - S - X @ C
        Cs = C[: n + m] * cs[: n + m, None]
        Sig = ((R * w[:, k:k + 1]).T @ R + lam * Cs.T @ Cs) / W
        np.testing.assert_allclose(dyns[k].Sigma, Sig, rtol=1e-9, atol=1e-13)
        one = dynamics.fit_dynamics(S, A, S1, w[:, k], floor=tiny_floor, ridge=ridge, offset=offset, col_scale=cs,
                                    ref_weight=ref[k])
        np.testing.assert_allclose(one.A, dyns[k].A, rtol=1e-12, atol=1e-14)
        # the policy: a on [s, 1], the ridge on the standardised K
        Xp = np.hstack([S, np.ones((N, 1))])
        Cp = _augmented_lstsq(Xp, A, w[:, k], lam, np.r_[cs[:n], 0.0])
        np.testing.assert_allclose(pols[k].K, Cp[:n].T, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(pols[k].k, Cp[n], rtol=1e-9, atol=1e-11)
        Rp = A - Xp @ Cp
        Ks = Cp[:n] * cs[:n, None]
        np.testing.assert_allclose(pols[k].Sigma, ((Rp * w[:, k:k + 1]).T @ Rp + lam * Ks.T @ Ks) / W,
                                   rtol=1e-9, atol=1e-13)


def _logistic_reference(X, pos, neg, l2, w0):
    def negobj(v):
        z = X @ v
        s = np.exp(log_expit(z))
        pen = np.r_[0.0, v[1:]]
        return (-(pos @ log_expit(z) + neg @ log_expit(-z)) + 0.5 * l2 * v[1:] @ v[1:],
                -(X.T @ (pos - (pos + neg) * s)) + l2 * pen)

    return minimize(negobj, w0, jac=True, method="BFGS", options={"gtol": 1e-11, "maxiter": 10_000}).x


def test_a_constant_state_column_gets_scale_one_and_the_fits_stay_finite():
    """A block's colour is constant within a demo; numpy's std of such a column can be round-off (3e-16 for
    52 copies of 0.8), which as a scale made the standardised Gram matrix singular (``init`` on one demo)."""
    rng = np.random.default_rng(0)
    N, n, m = 52, 3, 2
    S = np.hstack([rng.normal(size=(N, 2)), np.full((N, 1), 0.8)])
    A = rng.normal(size=(N, m))
    S1 = S + A @ rng.normal(size=(m, n)) * [1.0, 1.0, 0.0] + 0.01 * rng.normal(size=(N, n)) * [1, 1, 0]
    cs = dynamics.regressor_scale(S, A, True)
    assert cs[2] == 1.0 and np.all(cs[:2] != 1.0)
    dyns, pols = dynamics.fit_dynamics_nodes(S, A, S1, np.ones((N, 1)), floor=np.full(n, 1e-8), ridge=0.01,
                                             offset=True, col_scale=cs, action_floor=np.full(m, 1e-8))
    assert np.all(np.isfinite(dyns[0].A)) and np.all(np.isfinite(pols[0].K))


@pytest.mark.parametrize("seed", range(3))
def test_termination_fits_of_all_nodes_reach_the_reference_optimum(seed):
    rng = np.random.default_rng(seed)
    N, d, K = 300, 4, 4
    X = np.hstack([np.ones((N, 1)), rng.normal(size=(N, d - 1))])
    p = 1 / (1 + np.exp(-(X @ rng.normal(size=(d, K)))))
    tot = rng.uniform(0, 1, size=(N, K)) * (rng.random((N, K)) < 0.7)
    pos = tot * p * rng.uniform(0.5, 1.0, size=(N, K))
    neg = tot - pos
    neg[:, 3] = 0.0  # one node with positives only: its bias runs off, the fit must still stop
    l2 = 0.4
    W0 = rng.normal(size=(K, d))
    W = classifiers.fit_logistic_nodes(X, pos, neg, l2=l2, W0=W0)
    for k in range(K):
        f = classifiers.logistic_objective(X, pos[:, k], neg[:, k], W[k], l2)
        single = classifiers.fit_logistic(X, pos[:, k], neg[:, k], l2=l2, w0=W0[k])
        assert classifiers.logistic_objective(X, pos[:, k], neg[:, k], single, l2) == pytest.approx(f, abs=1e-9)
        if k < 3:
            ref = _logistic_reference(X, pos[:, k], neg[:, k], l2, W0[k])
            assert f >= classifiers.logistic_objective(X, pos[:, k], neg[:, k], ref, l2) - 1e-9
            np.testing.assert_allclose(W[k], ref, atol=1e-5)
    assert W[3, 0] > 5.0


def dense_init_problem(seed: int, N: int = 400, kappa: int = 5, d: int = 4):
    """Every transition allowed, random pi and soft counts: the shape of the benchmark's problem."""
    rng = np.random.default_rng(seed)
    Phi = np.hstack([np.ones((N, 1)), rng.normal(size=(N, d - 1))])
    Wt = 0.5 * rng.normal(size=(kappa, d))
    W = rng.uniform(0.5, 2.0, size=(kappa + 1, kappa))
    true = rng.normal(size=(kappa, d)) * 1.5
    s = 1 / (1 + np.exp(-(Phi @ true.T)))
    rows = rng.uniform(0.0, 1.0, size=(N, kappa + 1)) * (rng.random((N, kappa + 1)) < 0.3)
    enter = np.zeros((N, kappa))
    for i in range(kappa + 1):
        p = W[i] * s
        enter += rows[:, i:i + 1] * p / p.sum(axis=1, keepdims=True)
    return Wt, Phi, enter, rows, W


@pytest.mark.parametrize("seed", range(4))
def test_newton_initiation_on_dense_problems_reaches_the_reference_optimum(seed):
    Wt, Phi, enter, rows, W = dense_init_problem(seed)
    free = np.ones(len(Wt), bool)
    free[seed % len(Wt)] = seed % 2 == 0
    fit = assert_initiation_reaches_reference(Wt, Phi, enter, rows, W, l2=0.5, free=free, maxiter=20_000)
    np.testing.assert_array_equal(fit.Wt[~free], Wt[~free])


def test_initiation_objective_is_minus_infinity_where_an_initiation_has_nowhere_to_go():
    Wt, Phi, enter, rows, W = dense_init_problem(0, N=50, kappa=3, d=3)
    W = W.copy()
    W[1] = 0.0  # node 1 may start nothing
    rows = rows.copy()
    rows[:, 1] = 0.0
    free = np.ones(3, bool)
    J, g = classifiers.initiation_objective(Wt, Phi, enter, rows, W, 0.5, free)
    assert np.isfinite(J) and np.all(np.isfinite(g))
    rows[7, 1] = 0.3  # ... but the data say it did once
    J, g = classifiers.initiation_objective(Wt, Phi, enter, rows, W, 0.5, free)
    assert J == -np.inf and np.all(np.isfinite(g))


def test_an_initiation_fit_with_a_prior_mean_is_the_shifted_penalty_optimum():
    """``prior``: the L2 penalty acts on Wt - prior. The fit is stationary for that objective (checked against
    BFGS on it), a prior of zeros is no prior, and under a very strong penalty the fit stays at the prior."""
    from scipy.optimize import minimize

    Wt, Phi, enter, rows, W = dense_init_problem(7)
    free = np.ones(len(Wt), bool)
    prior = np.random.default_rng(8).normal(size=Wt.shape)

    def neg(x):
        J, g = classifiers.initiation_objective(x.reshape(Wt.shape), Phi, enter, rows, W, 0.5, free, prior)
        return -J, -g.ravel()

    ref = minimize(neg, Wt.ravel(), jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": 20_000})
    fit = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=0.5, free=free, prior=prior)
    assert fit.converged and abs(-neg(fit.Wt.ravel())[0] - (-ref.fun)) <= 1e-6
    zero = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=0.5, free=free, prior=np.zeros_like(Wt))
    plain = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=0.5, free=free)
    np.testing.assert_allclose(zero.Wt, plain.Wt, atol=1e-10)
    assert not np.allclose(fit.Wt, plain.Wt, atol=1e-3)
    stiff = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=1e9, free=free, prior=prior)
    np.testing.assert_allclose(stiff.Wt[:, 1:], prior[:, 1:], atol=1e-5)
