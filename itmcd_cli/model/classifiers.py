"""Logistic initiation and termination classifiers over phi(s) (bias first), fitted with weights.

All fits maximise a weighted log-likelihood minus an L2 penalty ``l2/2 |w[1:]|^2``: one classifier by
Newton's method with a line search (concave, d is small); the joint initiation objective by a damped
(Levenberg-Marquardt) Newton method with the analytic Hessian over the free nodes' weights, run until
the gradient is negligible. The initiation objective also has a tiny penalty ``INIT_BIAS_L2/2 b^2`` on
each initiation bias: without it the objective is flat where a node has no entry mass (its bias drifts
to -inf) and under a common shift of all biases when every sigmoid is tiny.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

INIT_BIAS_L2 = 1e-4  # penalty on each initiation bias (nats per unit^2): makes the objective well-posed


def fit_logistic(
    X: np.ndarray, pos: np.ndarray, neg: np.ndarray, *, l2: float, w0: np.ndarray | None = None
) -> np.ndarray:
    """Weighted logistic regression on soft labels.

    Maximises ``sum_t pos_t log s(w.x_t) + neg_t log(1 - s(w.x_t)) - l2/2 |w[1:]|^2``.

    X : (N, d) features (column 0 the bias); pos, neg : (N,) non-negative weights.
    Returns w : (d,).
    """
    from scipy.special import expit, log_expit  # lazily: scoring needs no scipy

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
    from scipy.special import log_expit  # lazily: scoring needs no scipy

    z = X @ w
    return float(pos @ log_expit(z) + neg @ log_expit(-z) - 0.5 * l2 * (w[1:] @ w[1:]))


@numba.njit(cache=True)
def _step_sigmoids(Wt, Phi, t, ls, sg, om, st):
    """Step t's initiation sigmoids of every node, stably: ``ls = log sigmoid(z)``, ``sg = sigmoid(z)``,
    ``om = sigmoid(-z)``, ``st = exp(ls - max ls)``; returns the max (the shift)."""
    K, d = Wt.shape
    shift = -np.inf
    for k in range(K):
        z = 0.0
        for j in range(d):
            z += Wt[k, j] * Phi[t, j]
        if z >= 0:
            e = np.exp(-z)
            ls[k] = -np.log1p(e)
            sg[k] = 1.0 / (1.0 + e)
            om[k] = e / (1.0 + e)
        else:
            e = np.exp(z)
            ls[k] = z - np.log1p(e)
            sg[k] = e / (1.0 + e)
            om[k] = 1.0 / (1.0 + e)
        if ls[k] > shift:
            shift = ls[k]
    for k in range(K):
        st[k] = np.exp(ls[k] - shift)
    return shift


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
    sg = np.empty(K)
    om = np.empty(K)
    ratio = np.empty(R)
    for t in range(N):
        shift = _step_sigmoids(Wt, Phi, t, ls, sg, om, st)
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


@numba.njit(cache=True)
def _logit_hessians_nb(Wt, Phi, enter, rows, W, fi, WW):
    """The per-step Hessian of the initiation objective (no penalty) in the logits of the free nodes
    ``fi (F,)``, packed: ``(N, F(F+1)/2)``, pairs a <= b row-major; ``WW (R, F(F+1)/2)`` = W_ia W_ib.

    With s_k = sigmoid(z_k), w_k = 1 - s_k, Z_i = sum_k W_ik s_k, u_ik = rows_i W_ik s_k / Z_i and
    c_k = sum_i u_ik:  d2J/dz_k dz_l = [k = l] (-enter_k s_k w_k - w_k (1 - 2 s_k) c_k)
    + s_k w_k s_l w_l sum_i (rows_i / Z_i^2) W_ik W_il  (s and Z scaled by one factor per step, which cancels).
    """
    N, d = Phi.shape
    K = Wt.shape[0]
    R = W.shape[0]
    F = fi.shape[0]
    P = WW.shape[1]
    Hz = np.empty((N, P))
    ls = np.empty(K)
    st = np.empty(K)
    sg = np.empty(K)
    om = np.empty(K)
    c = np.empty(F)
    g = np.empty(F)
    alpha = np.empty(R)
    acc = np.empty(P)
    for t in range(N):
        _step_sigmoids(Wt, Phi, t, ls, sg, om, st)
        for a in range(F):
            c[a] = 0.0
        for p in range(P):
            acc[p] = 0.0
        for i in range(R):
            alpha[i] = 0.0
            r = rows[t, i]
            if r <= 0:
                continue
            zt = 0.0
            for k in range(K):
                zt += W[i, k] * st[k]
            if zt <= 0:
                continue
            al = r / (zt * zt)
            ratio = r / zt
            for a in range(F):
                c[a] += ratio * W[i, fi[a]] * st[fi[a]]
            for p in range(P):
                acc[p] += al * WW[i, p]
        for a in range(F):
            g[a] = st[fi[a]] * om[fi[a]]
        p = 0
        for a in range(F):
            k = fi[a]
            for b in range(a, F):
                h = acc[p] * g[a] * g[b]
                if b == a:
                    h -= enter[t, k] * sg[k] * om[k] + om[k] * (1.0 - 2.0 * sg[k]) * c[a]
                Hz[t, p] = h
                p += 1
    return Hz


def _logit_hessians(Wt, Phi, enter, rows, W, fi) -> np.ndarray:
    """The per-step logit Hessians of the free nodes, packed: ``(N, F(F+1)/2)`` (:func:`_logit_hessians_nb`)."""
    fa, fb = np.triu_indices(len(fi))
    WW = np.ascontiguousarray(W[:, fi[fa]] * W[:, fi[fb]])
    return _logit_hessians_nb(Wt, Phi, enter, rows, W, np.asarray(fi, np.int64), WW)


def _penalty_diag(d: int, l2: float) -> np.ndarray:
    """The penalty's curvature per weight of one node: INIT_BIAS_L2 on the bias, l2 on the rest."""
    pen = np.full(d, float(l2))
    pen[0] = INIT_BIAS_L2
    return pen


def initiation_objective(
    Wt: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, l2: float,
    free: np.ndarray,
) -> tuple[float, np.ndarray]:
    """The normalised-sigmoid initiation objective and its gradient (DESIGN §4).

    J = sum_t [ sum_j enter[t,j] log s_j(t) - sum_i rows[t,i] log sum_k W[i,k] s_k(t) ]
        - sum_{j free} (l2/2 |Wt[j,1:]|^2 + INIT_BIAS_L2/2 Wt[j,0]^2),   s_j(t) = sigmoid(Wt[j] . Phi[t]).

    Wt : (kappa, d) init weights; Phi : (N, d); enter : (N, kappa) expected entries into j;
    rows : (N, kappa+1) expected initiations from i (last column START); W : (kappa+1, kappa) allowed*pi;
    free : (kappa,) bool, the nodes whose weights move. Returns (J, dJ/dWt (kappa, d), zero for fixed rows).
    """
    f64 = np.float64
    J, grad = _initiation_terms(np.ascontiguousarray(Wt, f64), np.ascontiguousarray(Phi, f64),
                                np.ascontiguousarray(enter, f64), np.ascontiguousarray(rows, f64),
                                np.ascontiguousarray(W, f64))
    free = np.asarray(free, bool)
    pen = _penalty_diag(Wt.shape[1], l2)
    Wf = Wt * free[:, None]
    J -= 0.5 * float(np.sum(pen * Wf * Wf))
    grad -= pen * Wf
    grad[~free] = 0.0
    return float(J), grad


def initiation_penalty(Wt: np.ndarray, l2: float) -> float:
    """The initiation part of the penalty of :func:`initiation_objective` for the rows ``Wt (k, d)``."""
    Wt = np.atleast_2d(Wt)
    return 0.5 * float(np.sum(_penalty_diag(Wt.shape[1], l2) * Wt * Wt))


def initiation_hessian(Wt: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray,
                       l2: float, free: np.ndarray) -> np.ndarray:
    """d2J/dw dw of :func:`initiation_objective` over the free rows: ``(F d, F d)``, F the free nodes in
    order, each node's d weights contiguous. One GEMM of the packed per-step logit Hessians against the
    packed phi phi^T."""
    f64 = np.float64
    fi = np.flatnonzero(np.asarray(free, bool))
    F, d = len(fi), Wt.shape[1]
    Phi = np.ascontiguousarray(Phi, f64)
    Hz = _logit_hessians(np.ascontiguousarray(Wt, f64), Phi, np.ascontiguousarray(enter, f64),
                         np.ascontiguousarray(rows, f64), np.ascontiguousarray(W, f64), fi)
    return _assemble(Hz, _packed_outer(Phi), F, d) - np.diag(np.tile(_penalty_diag(d, l2), F))


def _packed_outer(Phi: np.ndarray) -> np.ndarray:
    """``(N, d(d+1)/2)``: phi_a phi_b for a <= b, row-major pairs."""
    ia, ib = np.triu_indices(Phi.shape[1])
    return Phi[:, ia] * Phi[:, ib]


def _assemble(Hz: np.ndarray, PP: np.ndarray, F: int, d: int) -> np.ndarray:
    """Sum over steps of (per-step logit Hessian) x (phi phi^T) as a dense (F d, F d) matrix."""
    G = Hz.T @ PP  # (F(F+1)/2, d(d+1)/2)
    fa, fb = np.triu_indices(F)
    da, db = np.triu_indices(d)
    blocks = np.zeros((F, F, d, d))
    blocks[fa[:, None], fb[:, None], da[None, :], db[None, :]] = G
    blocks[fa[:, None], fb[:, None], db[None, :], da[None, :]] = G
    blocks[fb[:, None], fa[:, None], da[None, :], db[None, :]] = G
    blocks[fb[:, None], fa[:, None], db[None, :], da[None, :]] = G
    return blocks.transpose(0, 2, 1, 3).reshape(F * d, F * d)


@dataclass(frozen=True)
class InitiationFit:
    """The free rows maximised: ``Wt (kappa, d)``, whether the gradient became negligible, Newton steps."""

    Wt: np.ndarray
    converged: bool
    iterations: int
    grad_max: float


def fit_initiation(
    Wt0: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, *, l2: float,
    free: np.ndarray, max_iter: int = 100, gtol: float = 1e-7,
) -> InitiationFit:
    """Maximise :func:`initiation_objective` jointly over the free rows of ``Wt0`` (warm start).

    Damped Newton (Levenberg-Marquardt): the step solves (-H + lam I) delta = g with the analytic Hessian H;
    a step that does not raise J is refused and lam grows, a good one shrinks it. Stops when
    max |g| <= gtol x (1 + the objective's total weight), i.e. at a stationary point, or after ``max_iter``
    steps (``converged`` False then).
    """
    free = np.asarray(free, bool)
    if not free.any():
        return InitiationFit(Wt0, True, 0, 0.0)
    f64 = np.float64
    Phi = np.ascontiguousarray(Phi, f64)
    enter = np.ascontiguousarray(enter, f64)
    rows = np.ascontiguousarray(rows, f64)
    W = np.ascontiguousarray(W, f64)
    fi = np.flatnonzero(free)
    F, d = len(fi), Wt0.shape[1]
    PP = _packed_outer(Phi)
    pen = np.tile(_penalty_diag(d, l2), F)
    tol = gtol * (1.0 + float(enter.sum() + rows.sum()))
    Wt = np.array(Wt0, f64)
    J, g = initiation_objective(Wt, Phi, enter, rows, W, l2, free)
    lam, nu = None, 2.0
    it = 0
    gmax = float(np.abs(g[free]).max())
    while gmax > tol and it < max_iter:
        it += 1
        Hz = _logit_hessians(Wt, Phi, enter, rows, W, fi)
        negH = -_assemble(Hz, PP, F, d) + np.diag(pen)
        if not np.all(np.isfinite(negH)):
            break
        gv = g[fi].ravel()
        if lam is None:
            lam = 1e-6 * float(np.abs(np.diag(negH)).max())
        while True:
            try:
                L = np.linalg.cholesky(negH + lam * np.eye(F * d))
            except np.linalg.LinAlgError:  # -H + lam I not positive definite: more damping
                lam, nu = max(lam * nu, 1e-12), 2.0 * nu
                continue
            step = np.linalg.solve(L.T, np.linalg.solve(L, gv))
            cand = Wt.copy()
            cand[fi] += step.reshape(F, d)
            Jc, gc = initiation_objective(cand, Phi, enter, rows, W, l2, free)
            pred = float(gv @ step - 0.5 * step @ (negH @ step))
            if np.isfinite(Jc) and Jc >= J:
                rho = (Jc - J) / pred if pred > 0 else 1.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)  # Nielsen's update
                nu = 2.0
                break
            lam, nu = lam * nu, 2.0 * nu
            if pred <= 1e-15 * (1.0 + abs(J)):  # no ascent even for a tiny step: as far as precision goes
                return InitiationFit(Wt, gmax <= tol, it, gmax)
        Wt, J, g = cand, Jc, gc
        gmax = float(np.abs(g[free]).max())
    return InitiationFit(Wt, gmax <= tol, it, gmax)


def fit_pu(X_pos: np.ndarray, X_unl: np.ndarray, *, l2: float, rng: np.random.Generator,
           holdout: float = 0.2) -> np.ndarray:
    """Positive-unlabeled logistic regression (Elkan & Noto 2008), ending as one weight vector.

    1. g = P(labelled | x) fitted on positives vs unlabeled, without a held-out part of the positives;
    2. c = mean g on the held-out positives;
    3. each unlabeled x counts as positive with weight w(x) = (1-c)/c * g/(1-g) (clipped to [0, 1]) and
       as negative with weight 1 - w(x); positives count 1; a weighted logistic fit gives the result.

    X_pos : (P, d), X_unl : (U, d) features with bias column. Returns w : (d,).
    """
    from scipy.special import expit  # lazily: scoring needs no scipy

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
