"""Logistic initiation and termination classifiers over phi(s) (bias first), fitted with weights.

All fits maximise a weighted log-likelihood minus an L2 penalty ``l2/2 |w[1:]|^2`` (the bias is not
penalised) with analytic gradients: one classifier by Newton's method (d is small), the joint
initiation objective by BFGS over the free nodes' weights (scipy's L-BFGS-B core was measured to cost
~3 ms per iteration here, more than the objective itself).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, log_expit


def fit_logistic(
    X: np.ndarray, pos: np.ndarray, neg: np.ndarray, *, l2: float, w0: np.ndarray | None = None
) -> np.ndarray:
    """Weighted logistic regression on soft labels.

    Maximises ``sum_t pos_t log s(w.x_t) + neg_t log(1 - s(w.x_t)) - l2/2 |w[1:]|^2``.

    X : (N, d) features (column 0 the bias); pos, neg : (N,) non-negative weights.
    Returns w : (d,).
    """
    X = np.asarray(X, float)
    pos = np.clip(np.asarray(pos, float), 0.0, None)
    neg = np.clip(np.asarray(neg, float), 0.0, None)
    d = X.shape[1]
    pen = np.full(d, l2)
    pen[0] = 0.0
    if w0 is None:
        w0 = np.zeros(d)
        tot = pos.sum() + neg.sum()
        if tot > 0:
            p = np.clip(pos.sum() / tot, 1e-6, 1 - 1e-6)
            w0[0] = np.log(p / (1 - p))

    w = np.asarray(w0, float).copy()
    tot_w = pos + neg

    def value(v: np.ndarray) -> float:
        z = X @ v
        return float(pos @ log_expit(z) + neg @ log_expit(-z) - 0.5 * pen @ (v * v))

    # Newton's method with a backtracking line search: the objective is concave, d is small
    f = value(w)
    scale = 1.0 + float(tot_w.sum())
    for _ in range(100):
        s = expit(X @ w)
        grad = X.T @ (pos - tot_w * s) - pen * w
        H = (X * (tot_w * s * (1 - s))[:, None]).T @ X
        H[np.diag_indices(d)] += pen + 1e-10 * scale
        step = np.linalg.solve(H, grad)
        t = 1.0
        while True:
            cand = w + t * step
            fc = value(cand)
            if fc >= f or t < 1e-6:
                break
            t *= 0.5
        if fc < f:  # no ascent along the Newton direction: at the optimum to working precision
            break
        gain, w, f = fc - f, cand, fc
        if gain <= 1e-12 * (1.0 + abs(f)):
            break
    return w


def logistic_objective(X: np.ndarray, pos: np.ndarray, neg: np.ndarray, w: np.ndarray, l2: float) -> float:
    """The value :func:`fit_logistic` maximises, at ``w``."""
    z = X @ w
    return float(pos @ log_expit(z) + neg @ log_expit(-z) - 0.5 * l2 * (w[1:] @ w[1:]))


@numba.njit(cache=True)
def _initiation_terms(Wt, Phi, enter, rows, W):
    """J (without penalty) and dJ/dWt of :func:`initiation_objective`, one fused pass over the steps."""
    N, d = Phi.shape
    K = Wt.shape[0]
    R = W.shape[0]
    grad = np.zeros((K, d))
    J = 0.0
    ls = np.empty(K)
    st = np.empty(K)
    om = np.empty(K)
    ratio = np.empty(R)
    for t in range(N):
        shift = -np.inf
        for k in range(K):
            z = 0.0
            for j in range(d):
                z += Wt[k, j] * Phi[t, j]
            # log sigmoid(z) and sigmoid(-z), stably
            if z >= 0:
                e = np.exp(-z)
                ls[k] = -np.log1p(e)
                om[k] = e / (1.0 + e)
            else:
                e = np.exp(z)
                ls[k] = z - np.log1p(e)
                om[k] = 1.0 / (1.0 + e)
            if ls[k] > shift:
                shift = ls[k]
        for k in range(K):
            st[k] = np.exp(ls[k] - shift)
        for i in range(R):
            ratio[i] = 0.0
            if rows[t, i] > 0:
                zt = 0.0
                for k in range(K):
                    zt += W[i, k] * st[k]
                if zt > 0:
                    J -= rows[t, i] * (np.log(zt) + shift)
                    ratio[i] = rows[t, i] / zt
                else:
                    J = -np.inf
        for k in range(K):
            c = 0.0
            for i in range(R):
                c += ratio[i] * W[i, k]
            g = -st[k] * om[k] * c
            if enter[t, k] > 0:
                J += enter[t, k] * ls[k]
                g += enter[t, k] * om[k]
            for j in range(d):
                grad[k, j] += g * Phi[t, j]
    return J, grad


def initiation_objective(
    Wt: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, l2: float,
    free: np.ndarray,
) -> tuple[float, np.ndarray]:
    """The normalised-sigmoid initiation objective and its gradient (DESIGN §4).

    J = sum_t [ sum_j enter[t,j] log s_j(t) - sum_i rows[t,i] log sum_k W[i,k] s_k(t) ]
        - l2/2 sum_{j free} |Wt[j,1:]|^2,   s_j(t) = sigmoid(Wt[j] . Phi[t]).

    Wt : (kappa, d) init weights; Phi : (N, d); enter : (N, kappa) expected entries into j;
    rows : (N, kappa+1) expected initiations from i (last column START); W : (kappa+1, kappa) allowed*prior;
    free : (kappa,) bool, the nodes whose weights move. Returns (J, dJ/dWt (kappa, d), zero for fixed rows).
    """
    f64 = np.float64
    J, grad = _initiation_terms(np.ascontiguousarray(Wt, f64), np.ascontiguousarray(Phi, f64),
                                np.ascontiguousarray(enter, f64), np.ascontiguousarray(rows, f64),
                                np.ascontiguousarray(W, f64))
    free = np.asarray(free, bool)
    pen = Wt[:, 1:] * free[:, None]
    J -= 0.5 * l2 * float(np.sum(pen * pen))
    grad[:, 1:] -= l2 * pen
    grad[~free] = 0.0
    return float(J), grad


def fit_initiation(
    Wt0: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, *, l2: float,
    free: np.ndarray,
) -> np.ndarray:
    """Maximise :func:`initiation_objective` jointly over the free rows of ``Wt0`` (L-BFGS). Returns (kappa, d)."""
    free = np.asarray(free, bool)
    if not free.any():
        return Wt0
    kappa, d = Wt0.shape

    def f(x):
        Wt = Wt0.copy()
        Wt[free] = x.reshape(-1, d)
        J, g = initiation_objective(Wt, Phi, enter, rows, W, l2, free)
        return -J, -g[free].ravel()

    x0 = Wt0[free].ravel()
    res = minimize(f, x0, jac=True, method="BFGS", options={"maxiter": 100, "gtol": 1e-6})
    out = Wt0.copy()
    if f(res.x)[0] <= f(x0)[0]:
        out[free] = res.x.reshape(-1, d)
    return out


def fit_pu(X_pos: np.ndarray, X_unl: np.ndarray, *, l2: float, rng: np.random.Generator,
           holdout: float = 0.2) -> np.ndarray:
    """Positive-unlabeled logistic regression (Elkan & Noto 2008), ending as one weight vector.

    1. g = P(labelled | x) fitted on positives vs unlabeled, without a held-out part of the positives;
    2. c = mean g on the held-out positives;
    3. each unlabeled x counts as positive with weight w(x) = (1-c)/c * g/(1-g) (clipped to [0, 1]) and
       as negative with weight 1 - w(x); positives count 1; a weighted logistic fit gives the result.

    X_pos : (P, d), X_unl : (U, d) features with bias column. Returns w : (d,).
    """
    P = len(X_pos)
    perm = rng.permutation(P)
    n_hold = max(1, int(round(holdout * P))) if P >= 2 else 0
    hold, train = perm[:n_hold], perm[n_hold:]
    if len(train) == 0:
        train = hold
    X = np.vstack([X_pos[train], X_unl])
    lab = np.r_[np.ones(len(train)), np.zeros(len(X_unl))]
    g_w = fit_logistic(X, lab, 1 - lab, l2=l2)
    g_hold = expit(X_pos[hold if len(hold) else train] @ g_w)
    c = float(np.clip(g_hold.mean(), 1e-6, 1.0))
    g_u = np.clip(expit(X_unl @ g_w), 0.0, 1 - 1e-12)
    w_u = np.clip((1 - c) / c * g_u / (1 - g_u), 0.0, 1.0)
    X2 = np.vstack([X_pos, X_unl])
    pos = np.r_[np.ones(P), w_u]
    neg = np.r_[np.zeros(P), 1 - w_u]
    return fit_logistic(X2, pos, neg, l2=l2)
