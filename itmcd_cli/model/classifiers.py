"""Logistic initiation and termination classifiers over phi(s) (bias first), fitted with weights.

All fits maximise a weighted log-likelihood minus an L2 penalty ``l2/2 |w[1:]|^2``: each classifier by
Newton's method with a line search (concave, d is small; the termination classifiers of all nodes in one
batched Newton, :func:`fit_logistic_nodes`); the joint initiation objective by a damped
(Levenberg-Marquardt) Newton method with the analytic Hessian over the free nodes' weights, run until
the gradient is negligible. The initiation objective also has a tiny penalty ``INIT_BIAS_L2/2 b^2`` on
each initiation bias: without it the objective is flat where a node has no entry mass (its bias drifts
to -inf) and under a common shift of all biases when every sigmoid is tiny.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from itmcd_cli.model.kernels import neg_abs

INIT_BIAS_L2 = 1e-4  # penalty on each initiation bias (nats per unit^2): makes the objective well-posed


def fit_logistic(
    X: np.ndarray, pos: np.ndarray, neg: np.ndarray, *, l2: float, w0: np.ndarray | None = None
) -> np.ndarray:
    """Weighted logistic regression on soft labels (:func:`fit_logistic_nodes` with one column).

    Maximises ``sum_t pos_t log s(w.x_t) + neg_t log(1 - s(w.x_t)) - l2/2 |w[1:]|^2``.

    X : (N, d) features (column 0 the bias); pos, neg : (N,) non-negative weights.
    Returns w : (d,).
    """
    return fit_logistic_nodes(X, np.asarray(pos, float)[:, None], np.asarray(neg, float)[:, None], l2=l2,
                              W0=None if w0 is None else np.asarray(w0, float)[None])[0]


def fit_logistic_nodes(
    X: np.ndarray, pos: np.ndarray, neg: np.ndarray, *, l2: float, W0: np.ndarray | None = None,
    max_iter: int = 100,
) -> np.ndarray:
    """Independent weighted logistic regressions on one design, all nodes together.

    Column k maximises ``sum_t pos[t,k] log s(w_k.x_t) + neg[t,k] log(1 - s(w_k.x_t)) - l2/2 |w_k[1:]|^2``
    = ``w_k . X^T pos[:, k] - sum_t tot[t,k] softplus(w_k.x_t) - l2/2 |w_k[1:]|^2`` (tot = pos + neg) by
    Newton's method with a backtracking line search (concave, d small), until a step gains, or the Newton
    step promises, less than 1e-12 (1 + |value|), or no step along the Newton direction gains. The nodes
    still moving share each iteration's passes over the steps; their Hessians are one GEMM against the
    packed x x^T.

    X : (N, d) features (column 0 the bias); pos, neg : (N, K) weights (negative ones count as 0);
    W0 : (K, d) start (default: zero slopes, the bias at the labels' log-odds). Returns W : (K, d).
    """
    X = np.ascontiguousarray(X, float)
    N, d = X.shape
    pos = np.clip(np.asarray(pos, float), 0.0, None)
    totT = np.ascontiguousarray((pos + np.clip(np.asarray(neg, float), 0.0, None)).T)  # node-major (K, N)
    K = totT.shape[0]
    Xpos = pos.T @ X  # (K, d)
    pen = np.full(d, float(l2))
    pen[0] = 0.0
    if W0 is None:
        W = np.zeros((K, d))
        wp, wt = pos.sum(axis=0), totT.sum(axis=1)
        p = np.clip(np.divide(wp, wt, out=np.full(K, 0.5), where=wt > 0), 1e-6, 1 - 1e-6)
        W[:, 0] = np.where(wt > 0, np.log(p / (1 - p)), 0.0)
    else:
        W = np.array(W0, float).reshape(K, d)
    XT = np.ascontiguousarray(X.T)
    ia, ib = np.triu_indices(d)
    XX = X[:, ia] * X[:, ib]  # (N, d(d+1)/2)
    ridge = pen + 1e-10 * (1.0 + totT.sum(axis=1))[:, None]  # (K, d)
    Zb, Eb, Rb, Tb = (np.empty((K, N)) for _ in range(4))  # work arrays, allocated once

    def tot(cols: np.ndarray) -> np.ndarray:
        return totT if len(cols) == K else np.take(totT, cols, axis=0, out=Tb[: len(cols)])

    def values(Wk: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The objective of each node ``cols`` at its weights ``Wk (len(cols), d)``."""
        Z, E = Zb[: len(cols)], Eb[: len(cols)]
        np.matmul(Wk, XT, out=Z)
        neg_abs(Z, E)
        np.exp(E, out=E)
        np.log1p(E, out=E)
        return (np.einsum("ij,ij->i", Wk, Xpos[cols]) - _softplus_sums(Z, E, tot(cols))
                - 0.5 * (pen * Wk * Wk).sum(axis=1))

    f = values(W, np.arange(K))
    active = np.arange(K)
    for _ in range(max_iter):
        if not active.size:
            break
        Wa = W[active]
        Z, E, R = Zb[: len(active)], Eb[: len(active)], Rb[: len(active)]
        np.matmul(Wa, XT, out=Z)
        neg_abs(Z, E)
        np.exp(E, out=E)
        _logistic_weights(Z, E, tot(active), R)  # R = tot s, E = tot s (1 - s)
        grad = Xpos[active] - R @ X - pen * Wa
        Hp = E @ XX
        H = np.empty((len(active), d, d))
        H[:, ia, ib] = Hp
        H[:, ib, ia] = Hp
        H[:, np.arange(d), np.arange(d)] += ridge[active]
        step = np.linalg.solve(H, grad[..., None])[..., 0]
        # a node whose Newton step promises (quadratic model) no more than the gain that ends the search is done
        moving = 0.5 * np.einsum("ij,ij->i", grad, step) > 1e-12 * (1.0 + np.abs(f[active]))
        if not moving.all():
            active, Wa, step = active[moving], Wa[moving], step[moving]
            if not active.size:
                break
        t = np.ones(len(active))
        cand, fc = Wa.copy(), np.empty(len(active))
        search = np.arange(len(active))
        while search.size:  # halve each node's step until it does not lower the value (or t < 1e-6)
            cand[search] = Wa[search] + t[search, None] * step[search]
            fc[search] = values(cand[search], active[search])
            done = (fc[search] >= f[active[search]]) | (t[search] < 1e-6)
            t[search[~done]] *= 0.5
            search = search[~done]
        up = fc >= f[active]  # otherwise no ascent along the Newton direction: optimal to working precision
        gain = fc - f[active]
        W[active[up]] = cand[up]
        f[active[up]] = fc[up]
        active = active[up & (gain > 1e-12 * (1.0 + np.abs(fc)))]
    return W


@numba.njit(cache=True)
def _softplus_sums(Z, L1, T):
    """``sum_t T[k,t] softplus(Z[k,t])`` per row, with ``L1 = log1p(exp(-|Z|))``: softplus = max(z, 0) + L1."""
    K, N = Z.shape
    out = np.zeros(K)
    for k in range(K):
        s = 0.0
        for t in range(N):
            s += T[k, t] * (max(Z[k, t], 0.0) + L1[k, t])
        out[k] = s
    return out


@numba.njit(cache=True)
def _logistic_weights(Z, E, T, R):
    """With ``E = exp(-|Z|)`` on entry, s = sigmoid(Z): ``R = T s`` and, in place, ``E = T s (1 - s)``."""
    K, N = Z.shape
    for k in range(K):
        for t in range(N):
            e = E[k, t]
            inv = 1.0 / (1.0 + e)
            s = inv if Z[k, t] >= 0.0 else e * inv
            R[k, t] = T[k, t] * s
            E[k, t] = T[k, t] * e * inv * inv  # s (1 - s) = e / (1 + e)^2 either way


def logistic_objective(X: np.ndarray, pos: np.ndarray, neg: np.ndarray, w: np.ndarray, l2: float) -> float:
    """The value :func:`fit_logistic` maximises, at ``w``."""
    from scipy.special import log_expit  # lazily: scoring needs no scipy

    z = X @ w
    return float(pos @ log_expit(z) + neg @ log_expit(-z) - 0.5 * l2 * (w[1:] @ w[1:]))


@numba.njit(cache=True)
def _sigmoid_parts(Z, E, L1, ls, sg, om, st):
    """From the logits ``Z (K, N)``, ``E = exp(-|Z|)`` and ``L1 = log1p(E)``: ``ls = log sigmoid(z)``,
    ``sg = sigmoid(z)``, ``om = sigmoid(-z)`` and ``st = sg / max_k sg`` (each step's sigmoids scaled by one
    factor, which cancels in every ratio); returns ``shift (N,) = max_k ls``."""
    K, N = Z.shape
    shift = np.full(N, -np.inf)
    for k in range(K):
        for t in range(N):
            z, e = Z[k, t], E[k, t]
            inv = 1.0 / (1.0 + e)
            nonneg = z >= 0.0
            ls[k, t] = (0.0 if nonneg else z) - L1[k, t]
            sg[k, t] = inv if nonneg else e * inv
            om[k, t] = e * inv if nonneg else inv
            shift[t] = max(shift[t], ls[k, t])
    for t in range(N):
        if shift[t] < -600.0:  # every sigmoid tiny: scale in the log domain
            for k in range(K):
                st[k, t] = np.exp(ls[k, t] - shift[t])
        else:
            top = np.exp(shift[t])
            for k in range(K):
                st[k, t] = sg[k, t] / top
    return shift


@numba.njit(cache=True)
def _logit_gradients(enter, st, om, Cc, som, gz):
    """``som = st om`` and the logit gradients ``gz = enter om - som Cc``, all (K, N)."""
    K, N = st.shape
    for k in range(K):
        for t in range(N):
            so = st[k, t] * om[k, t]
            som[k, t] = so
            gz[k, t] = enter[k, t] * om[k, t] - so * Cc[k, t]


@numba.njit(cache=True)
def _finish_logit_hessians(Hz, som, enter, sg, om, st, Cc, fi, fa, fb):
    """In place, ``Hz (P, N)`` from ``sum_i rows_i / Z_i^2 W_ia W_ib`` to the per-step logit Hessians of
    the free nodes ``fi``, pairs ``(fa[p], fb[p])`` (see :meth:`_InitiationWork.hessian`)."""
    P, N = Hz.shape
    for p in range(P):
        a, b = fi[fa[p]], fi[fb[p]]
        if a == b:
            for t in range(N):
                Hz[p, t] = (Hz[p, t] * som[a, t] * som[a, t] - enter[a, t] * sg[a, t] * om[a, t]
                            - om[a, t] * (1.0 - 2.0 * sg[a, t]) * st[a, t] * Cc[a, t])
        else:
            for t in range(N):
                Hz[p, t] *= som[a, t] * som[b, t]


class _InitiationWork:
    """One initiation problem (DESIGN §4) with its work arrays, allocated once: :meth:`evaluate` gives J and
    its gradient at a point, :meth:`hessian` the Hessian at the last point evaluated.

    Phi (N, d), enter (N, kappa), rows (N, kappa+1), W (kappa+1, kappa), free (kappa,) as in
    :func:`initiation_objective`. The per-step arrays are stored node-major, (kappa, N), and reused:
    allocating fresh temporaries at every evaluation costs more than the arithmetic (page faults). The
    transcendental functions run over whole arrays in numpy (vectorised), the rest in compiled loops.
    """

    def __init__(self, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, l2: float,
                 free: np.ndarray, prior: np.ndarray | None = None):
        f64 = np.float64
        self.prior = None if prior is None else np.asarray(prior, f64)
        self.Phi = np.ascontiguousarray(Phi, f64)
        self.PhiT = np.ascontiguousarray(self.Phi.T)
        self.enterT = np.ascontiguousarray(np.asarray(enter, f64).T)
        self.rowsT = np.ascontiguousarray(np.asarray(rows, f64).T)
        self.W = np.ascontiguousarray(W, f64)
        self.free = np.asarray(free, bool)
        self.fi = np.flatnonzero(self.free)
        N, d = self.Phi.shape
        R, K = self.W.shape
        self.F, self.d = len(self.fi), d
        self.pen = _penalty_diag(d, l2)
        self.row_sum = self.rowsT.sum(axis=0)
        self.total = float(self.enterT.sum() + self.row_sum.sum())
        self.fa, self.fb = np.triu_indices(self.F)
        self.WWT = np.ascontiguousarray((self.W[:, self.fi[self.fa]] * self.W[:, self.fi[self.fb]]).T)
        self._PP: np.ndarray | None = None
        self._Hz: np.ndarray | None = None
        kn = lambda: np.empty((K, N))  # noqa: E731
        self.Z, self.E, self.L1, self.ls, self.sg, self.om, self.st = (kn() for _ in range(7))
        self.Cc, self.som, self.gz = kn(), kn(), kn()
        self.ZT, self.LZ, self.ratio = np.empty((R, N)), np.empty((R, N)), np.empty((R, N))

    def evaluate(self, Wt: np.ndarray) -> tuple[float, np.ndarray]:
        """(J, dJ/dWt (kappa, d), zero in fixed rows) of :func:`initiation_objective` at ``Wt (kappa, d)``.

        Where the arithmetic overflows (a step whose allowed sigmoids sum to a denormal fraction of its largest
        one, ~e^-710: a Newton trial step far out) the gradient is not finite; J is returned as -inf there, a
        point no step may accept (before, such trial points raised RuntimeWarnings and were refused on J)."""
        with np.errstate(over="ignore", invalid="ignore"):
            J, grad = self._evaluate(Wt)
        return (J if np.all(np.isfinite(grad)) else -np.inf), grad

    def _evaluate(self, Wt: np.ndarray) -> tuple[float, np.ndarray]:
        Wt = np.ascontiguousarray(Wt, np.float64)
        Z, E = self.Z, self.E
        np.matmul(Wt, self.PhiT, out=Z)
        neg_abs(Z, E)
        np.exp(E, out=E)
        np.log1p(E, out=self.L1)
        shift = _sigmoid_parts(Z, E, self.L1, self.ls, self.sg, self.om, self.st)
        ZT, ratio = self.ZT, self.ratio
        np.matmul(self.W, self.st, out=ZT)
        zero = ZT <= 0.0 if ZT.min() <= 0.0 else None  # a row with nothing allowed, or all its sigmoids tiny
        if zero is not None:
            ZT[zero] = 1.0  # weighs nothing below; J is -inf if such a step has initiation mass
        np.log(ZT, out=self.LZ)
        np.divide(self.rowsT, ZT, out=ratio)
        J = float(np.vdot(self.enterT, self.ls) - np.vdot(self.rowsT, self.LZ) - self.row_sum @ shift)
        if zero is not None:
            ratio[zero] = 0.0
            if np.any(self.rowsT[zero] > 0):
                J = -np.inf
        np.matmul(self.W.T, self.ratio, out=self.Cc)
        _logit_gradients(self.enterT, self.st, self.om, self.Cc, self.som, self.gz)
        grad = self.gz @ self.Phi
        Wf = (Wt if self.prior is None else Wt - self.prior) * self.free[:, None]
        J -= 0.5 * float(np.sum(self.pen * Wf * Wf))
        grad -= self.pen * Wf
        grad[~self.free] = 0.0
        return J, grad

    def hessian(self) -> np.ndarray:
        """d2J/dw dw over the free rows at the last point evaluated: ``(F d, F d)`` (see
        :func:`initiation_hessian`). The per-step logit Hessians, with s_k = sigmoid(z_k), w_k = 1 - s_k,
        Z_i = sum_k W_ik s_k, c_k = s_k sum_i rows_i W_ik / Z_i:  d2J/dz_k dz_l = [k = l] (-enter_k s_k w_k
        - w_k (1 - 2 s_k) c_k) + s_k w_k s_l w_l sum_i (rows_i / Z_i^2) W_ik W_il (s and Z scaled by one
        factor per step, which cancels), packed (F(F+1)/2, N), then one GEMM against the packed phi phi^T."""
        if self._Hz is None:
            ia, ib = np.triu_indices(self.d)
            self._PP = self.Phi[:, ia] * self.Phi[:, ib]
            self._Hz = np.empty((len(self.fa), self.Phi.shape[0]))
            self._unpack = _unpacking(self.F, self.d)
            self._diag = np.diag_indices(self.F * self.d)
            self._pen_all = np.tile(self.pen, self.F)
        al = self.LZ  # free again: rows_i / Z_i^2
        np.divide(self.ratio, self.ZT, out=al)
        np.matmul(self.WWT, al, out=self._Hz)
        _finish_logit_hessians(self._Hz, self.som, self.enterT, self.sg, self.om, self.st, self.Cc, self.fi,
                               self.fa, self.fb)
        H = (self._Hz @ self._PP).ravel()[self._unpack]
        H[self._diag] -= self._pen_all
        return H


def _penalty_diag(d: int, l2: float) -> np.ndarray:
    """The penalty's curvature per weight of one node: INIT_BIAS_L2 on the bias, l2 on the rest."""
    pen = np.full(d, float(l2))
    pen[0] = INIT_BIAS_L2
    return pen


def initiation_objective(
    Wt: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, l2: float,
    free: np.ndarray, prior: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """The normalised-sigmoid initiation objective and its gradient (DESIGN §4).

    J = sum_t [ sum_j enter[t,j] log s_j(t) - sum_i rows[t,i] log sum_k W[i,k] s_k(t) ]
        - sum_{j free} (l2/2 |Wt[j,1:]|^2 + INIT_BIAS_L2/2 Wt[j,0]^2),   s_j(t) = sigmoid(Wt[j] . Phi[t]).

    Wt : (kappa, d) init weights; Phi : (N, d); enter : (N, kappa) expected entries into j;
    rows : (N, kappa+1) expected initiations from i (last column START); W : (kappa+1, kappa) allowed*pi;
    free : (kappa,) bool, the nodes whose weights move; prior : (kappa, d) where the penalty is centred (Wt
    - prior in place of Wt; None: at 0). Returns (J, dJ/dWt (kappa, d), zero for fixed rows).
    """
    return _InitiationWork(Phi, enter, rows, W, l2, free, prior).evaluate(Wt)


def initiation_penalty(Wt: np.ndarray, l2: float) -> float:
    """The initiation part of the penalty of :func:`initiation_objective` for the rows ``Wt (k, d)``."""
    Wt = np.atleast_2d(Wt)
    return 0.5 * float(np.sum(_penalty_diag(Wt.shape[1], l2) * Wt * Wt))


def initiation_hessian(Wt: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray,
                       l2: float, free: np.ndarray) -> np.ndarray:
    """d2J/dw dw of :func:`initiation_objective` over the free rows: ``(F d, F d)``, F the free nodes in
    order, each node's d weights contiguous."""
    work = _InitiationWork(Phi, enter, rows, W, l2, free)
    work.evaluate(Wt)
    return work.hessian()


def _unpacking(F: int, d: int) -> np.ndarray:
    """``(F d, F d)`` indices into the flattened packed ``G (F(F+1)/2, d(d+1)/2)`` (node pairs a <= b,
    weight pairs i <= j, row-major) that give the dense symmetric matrix with (a, b) blocks, each node's d
    weights contiguous: ``G.ravel()[_unpacking(F, d)]``."""
    def pair(x: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:  # index of (min, max) among the pairs of k
        lo, hi = np.minimum(x, y), np.maximum(x, y)
        return lo * k - lo * (lo - 1) // 2 + (hi - lo)

    r = np.arange(F * d)
    a, i = np.divmod(r, d)
    P2 = d * (d + 1) // 2
    return pair(a[:, None], a[None, :], F) * P2 + pair(i[:, None], i[None, :], d)


@dataclass(frozen=True)
class InitiationFit:
    """The free rows maximised: ``Wt (kappa, d)``, whether the gradient became negligible, Newton steps."""

    Wt: np.ndarray
    converged: bool
    iterations: int
    grad_max: float


def fit_initiation(
    Wt0: np.ndarray, Phi: np.ndarray, enter: np.ndarray, rows: np.ndarray, W: np.ndarray, *, l2: float,
    free: np.ndarray, max_iter: int = 100, gtol: float = 1e-7, prior: np.ndarray | None = None,
) -> InitiationFit:
    """Maximise :func:`initiation_objective` (penalty centred at ``prior``, default 0) jointly over the free
    rows of ``Wt0`` (warm start).

    Damped Newton (Levenberg-Marquardt): the step solves (-H + lam I) delta = g with the analytic Hessian H;
    a step that does not raise J is refused and lam grows, a good one shrinks it. After a step whose gain
    the quadratic model predicted well (ratio > 0.9) the next step reuses H once (an H costs more than an
    evaluation of J and g); a refused step with a reused H is retried with the current point's. Stops when
    max |g| <= gtol x (1 + the objective's total weight), i.e. at a stationary point, or after ``max_iter``
    steps (``converged`` False then).
    """
    free = np.asarray(free, bool)
    if not free.any():
        return InitiationFit(Wt0, True, 0, 0.0)
    work = _InitiationWork(Phi, enter, rows, W, l2, free, prior)
    fi = work.fi
    F, d = work.F, work.d
    eye = np.eye(F * d)
    tol = gtol * (1.0 + work.total)
    Wt = np.array(Wt0, np.float64)
    J, g = work.evaluate(Wt)
    lam, nu = None, 2.0
    it = 0
    gmax = float(np.abs(g[free]).max())
    negH, stale, at_wt = None, False, True  # stale: negH is from the previous point; at_wt: work holds Wt
    while gmax > tol and it < max_iter:
        it += 1
        if not stale:
            if not at_wt:
                work.evaluate(Wt)
            negH = -work.hessian()
            if not np.all(np.isfinite(negH)):
                break
        gv = g[fi].ravel()
        if lam is None:
            lam = 1e-6 * float(np.abs(np.diag(negH)).max())
        while True:
            try:
                L = np.linalg.cholesky(negH + lam * eye)
            except np.linalg.LinAlgError:  # -H + lam I not positive definite: more damping
                lam, nu = max(lam * nu, 1e-12), 2.0 * nu
                continue
            step = np.linalg.solve(L.T, np.linalg.solve(L, gv))
            cand = Wt.copy()
            cand[fi] += step.reshape(F, d)
            Jc, gc = work.evaluate(cand)
            at_wt = False
            pred = float(gv @ step - 0.5 * step @ (negH @ step))
            if np.isfinite(Jc) and Jc >= J:
                rho = (Jc - J) / pred if pred > 0 else 1.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)  # Nielsen's update
                nu = 2.0
                break
            if stale:  # refused with last point's Hessian: retry from Wt with its own
                break
            lam, nu = lam * nu, 2.0 * nu
            if pred <= 1e-15 * (1.0 + abs(J)):  # no ascent even for a tiny step: as far as precision goes
                return InitiationFit(Wt, gmax <= tol, it, gmax)
        if not (np.isfinite(Jc) and Jc >= J):
            stale = False
            continue
        # the quadratic model predicted the gain well: the next step keeps this Hessian (once)
        stale = not stale and rho > 0.9
        Wt, J, g = cand, Jc, gc
        at_wt = True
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
