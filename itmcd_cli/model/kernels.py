"""Numba kernels for the STARHMM (state-dependent-transition autoregressive HMM).

All functions are pure: they read arrays and return new ones.  Arrays are 0-indexed; ``K`` is the
number of phases (nodes) and row ``K`` of ``allowed`` / ``pi`` is the virtual START.

Model, for a demo of ``N`` steps::

    sigma_j(t) = sigmoid(init_logit[t, j])        initiation classifier of node j
    beta_i(t)  = sigmoid(term_logit[t, i])        termination classifier of node i
    W          = allowed * pi                  (only ratios within a row matter)
    Init_ij(t) = W_ij sigma_j(t) / sum_k W_ik sigma_k(t)           (0 where W_ij = 0)
    M_t[i, j]  = (1 - beta_i(t)) [i = j] + beta_i(t) Init_ij(t)     (t >= 1, epsilon marginalised)
    P(rho, data) = Init_{START, rho_0}(0) prod_t exp(log_emit[t, rho_t]) prod_{t>=1} M_t[rho_{t-1}, rho_t]

Implementation notes
--------------------
* Nothing of size ``N x K x K`` is built.  Per step the transition is applied in factorised form:
  with ``log(beta_i Init_ij) = lq_i + log W_ij + log sigma_j`` (``lq_i = log beta_i - log Z_i``) the
  forward pass needs the row-vector product ``exp(la + lq - max) @ W`` and the backward pass
  ``W @ exp(y - max)``; ``Z_i = sum_k W_ik sigma_k`` is itself a product with shifted sigmoids.
* Forward-backward keeps the filtered / backward quantities in the log domain (normalised per step by
  their maximum) but does all O(K^2) work as shifted probability-space products, so the per-step cost
  is O(K^2) flops plus O(K) exp/log.  A plain scaled recursion (one scale per step) is not enough:
  with emission gaps of thousands of nats (tight Gaussians, a demo that skips a phase) states whose
  filtered probability falls below 1e-308 of the best are lost for good and the log-likelihood comes
  out wrong.  Here a column (forward) or row (backward) whose shifted sum is tiny is recomputed
  exactly in log space over its graph neighbours, and a state far below the step's best is combined
  with an exact ``logaddexp``, so no state is ever dropped by underflow.  Posteriors are absolute
  probabilities; terms below ~1e-300 of them may underflow to 0.
* Rows whose ``Z_i`` would underflow (initiation logits below ~-575 relative to the step's best) get
  an exact log-sum-exp; logits may be +-inf.
* Forbidden moves (``W_ij = 0``) are exactly impossible: they get exact zeros / ``-inf``, never an
  epsilon.  Viterbi is a log-space max-product with the same factorisation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = ["Posterior", "filtered", "forward_backward", "log_likelihood", "log_likelihood_and_viterbi",
           "online_filter", "transition_weights", "viterbi"]

# Below this Z_i (row normaliser with shifted sigmoids) the row is recomputed exactly in log space.
_Z_RESCUE = 1e-250
# Below this shifted inflow sum a column (forward) / row (backward) is recomputed in log space.
_U_SAFE = 1e-200
# Below this shifted predicted probability a state's forward update is redone with an exact logaddexp.
_P_SAFE = 1e-280
# Floor for predicted probabilities when forming alpha_t / p_t (guards against 1/subnormal).
_P_FLOOR = 1e-300
# If every initiation logit of a step exceeds this, sigmoids are evaluated directly (one exp each).
_FAST_LOGIT = -700.0
_LOG_Z_RESCUE = math.log(_Z_RESCUE)
_LOG_P_SAFE = math.log(_P_SAFE)


class Posterior(NamedTuple):
    """Result of :func:`forward_backward`.

    Attributes
    ----------
    loglik : float
        ``log sum_rho P(rho, data)``; ``-inf`` when no path is possible (then all arrays are NaN).
    gamma : ndarray, shape (N, K)
        ``P(rho_t = i | data)``.
    term_post : ndarray, shape (N, K)
        Row ``t >= 1``: ``P(rho_{t-1} = i, eps_{t-1} = 1 | data)``; row 0 is zeros.
    enter_post : ndarray, shape (N, K)
        Row ``t >= 1``: ``P(eps_{t-1} = 1, rho_t = j | data)``; row 0 is ``gamma[0]`` (entered from START).
    trans_counts : ndarray, shape (K + 1, K)
        ``sum_{t>=1} P(rho_{t-1} = i, eps_{t-1} = 1, rho_t = j | data)`` (includes ``j = i``,
        "terminated and re-initiated itself"); row ``K`` is ``gamma[0]``.
    """

    loglik: float
    gamma: np.ndarray
    term_post: np.ndarray
    enter_post: np.ndarray
    trans_counts: np.ndarray


# ----------------------------------------------------------------------------------------------
# scalar helpers
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _log_sigmoid(x):
    if x >= 0.0:
        return -math.log1p(math.exp(-x))
    return x - math.log1p(math.exp(x))


@numba.njit(cache=True)
def _log_sigmoid_pair(x):
    """Return ``(log sigmoid(x), log sigmoid(-x))`` with one exp and one log1p."""
    el = math.log1p(math.exp(-abs(x)))
    if x >= 0.0:
        return -el, -x - el
    return x - el, -el


@numba.njit(cache=True)
def _sigmoid_pair(x):
    """Return ``(sigmoid(x), sigmoid(-x))`` without cancellation."""
    z = math.exp(-abs(x))
    d = 1.0 / (1.0 + z)
    if x >= 0.0:
        return d, z * d
    return z * d, d


@numba.njit(cache=True)
def _logaddexp(a, b):
    if a > b:
        d = b - a
        if d < -50.0:  # also covers b = -inf; exp(-50) is below double precision
            return a
        return a + math.log1p(math.exp(d))
    if b == -np.inf:  # both -inf
        return b
    d = a - b
    if d < -50.0:
        return b
    return b + math.log1p(math.exp(d))


@numba.njit(cache=True)
def _fill_logsig(init_logit, t, logsig):
    for j in range(logsig.shape[0]):
        logsig[j] = _log_sigmoid(init_logit[t, j])


@numba.njit(cache=True)
def _row_logz(logW, i, logsig):
    """Exact ``log sum_k W_ik sigma_k`` (``-inf`` if the sum is zero)."""
    k = logsig.shape[0]
    m = -np.inf
    for kk in range(k):
        v = logW[i, kk] + logsig[kk]
        if v > m:
            m = v
    if m == -np.inf:
        return -np.inf
    s = 0.0
    for kk in range(k):
        s += math.exp(logW[i, kk] + logsig[kk] - m)
    return m + math.log(s)


# ----------------------------------------------------------------------------------------------
# forward-backward: log-domain state, shifted probability-space products
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _shifted_sigmoids(x, st, logsig):
    """``logsig[j] = log sigma(x_j)`` and ``st[j] = exp(logsig[j] - max)``; returns the max (-inf if all are)."""
    k = x.shape[0]
    xmin = np.inf
    for j in range(k):
        if x[j] < xmin:
            xmin = x[j]
    if xmin > _FAST_LOGIT:
        # sigmoids are normal numbers: one exp and one log each
        smax = 0.0
        for j in range(k):
            s = _sigmoid_pair(x[j])[0]
            st[j] = s
            if s > smax:
                smax = s
        inv = 1.0 / smax
        for j in range(k):
            logsig[j] = math.log(st[j])
            st[j] *= inv
        return math.log(smax)
    lm = -np.inf
    for j in range(k):
        v = _log_sigmoid(x[j])
        logsig[j] = v
        if v > lm:
            lm = v
    for j in range(k):
        st[j] = 0.0 if lm == -np.inf else math.exp(logsig[j] - lm)
    return lm


@numba.njit(cache=True)
def _start_scores(log_emit, logW, logsig, delta):
    """``delta[j] = log Init_{START,j}(0) + log e_0(j)`` (step 0 of the forward pass and of Viterbi);
    returns its max (-inf: no start possible, ``delta`` then left unfilled)."""
    k = log_emit.shape[1]
    logz = _row_logz(logW, k, logsig)
    if logz == -np.inf:
        return -np.inf
    best = -np.inf
    for j in range(k):
        d = logW[k, j] + logsig[j] - logz + log_emit[0, j]
        delta[j] = d
        if d > best:
            best = d
    return best


@numba.njit(cache=True)
def _prep_step(init_logit, term_logit, t, W, logW, sig, logsig, lq, l1b):
    """Row t of :func:`_prep`'s pieces (but ``diag``) from row t of the logits (2-D arrays, row index t),
    in scalar code for the online tracker: fills ``sig[t]``, ``logsig[t]``, ``lq[t]``, ``l1b[t]`` and
    returns ``lmax[t]``. The batch :func:`_prep` computes the same quantities vectorised over all steps;
    they agree to rounding, so the online filter equals the forward pass to ~1e-15 (tests/test_tracking.py).
    The batch :func:`_forward` keeps its own inlined copy of :func:`_predict_step`: calling it per step
    made the batch forward pass ~15% slower (T = 10^5, K = 10, bit-identical results)."""
    k = init_logit.shape[1]
    lm = _shifted_sigmoids(init_logit[t], sig[t], logsig[t])
    for i in range(k):
        zt = 0.0
        for kk in range(k):
            zt += W[i, kk] * sig[t, kk]
        b, ob = _sigmoid_pair(term_logit[t, i])
        if zt >= _Z_RESCUE and b > _P_FLOOR and ob > _P_FLOOR:
            lq[t, i] = math.log(b / zt) - lm
            l1b[t, i] = math.log(ob)
            continue
        if zt >= _Z_RESCUE:
            lz = lm + math.log(zt)
        else:
            lz = _row_logz(logW, i, logsig[t])
        lb, lob = _log_sigmoid_pair(term_logit[t, i])
        l1b[t, i] = lob
        lq[t, i] = -np.inf if lz == -np.inf else lb - lz
    return lm


@numba.njit(cache=True)
def neg_abs(x, out):
    """``out = -|x|`` for contiguous arrays of any shape (a flat loop: 2-D indexing kept it from vectorising);
    the argument of the vectorised exp that every sigmoid here is built from."""
    xf = x.reshape(-1)  # views (reshape of a non-contiguous array does not compile: no silent copy)
    of = out.reshape(-1)
    for i in range(xf.size):
        of[i] = -abs(xf[i])


@numba.njit(cache=True)
def _prep_init(x, ex, lx, logsig, sig, lmax):
    """Pass 1 of :func:`_prep` over a block of rows (every array a block of the same rows): with
    ``ex = exp(-|x|)`` and ``lx = log1p(ex)``, ``log sigma(x) = min(x, 0) - lx`` exactly and
    ``sigma(x)`` = ``1 / (1 + ex)`` or ``ex / (1 + ex)`` without a further exp; fills ``logsig``,
    ``lmax`` and the shifted ``sig``. A step whose smallest logit is below ``_FAST_LOGIT`` (a sigmoid
    might underflow) gets its shifted sigmoids from the logs (``exp(logsig - lmax)``, scalar code)."""
    m, k = x.shape
    for r in range(m):
        t = r
        lm = -np.inf
        smax = 0.0
        xmin = np.inf
        for j in range(k):
            xj = x[r, j]
            e = ex[r, j]
            v = (xj if xj < 0.0 else 0.0) - lx[r, j]
            logsig[t, j] = v
            lm = v if v > lm else lm
            sj = (e if xj < 0.0 else 1.0) / (1.0 + e)
            sig[t, j] = sj
            smax = sj if sj > smax else smax
            xmin = xj if xj < xmin else xmin
        lmax[t] = lm
        if xmin > _FAST_LOGIT:
            inv = 1.0 / smax
            for j in range(k):
                sig[t, j] *= inv
        else:
            for j in range(k):
                sig[t, j] = 0.0 if lm == -np.inf else math.exp(logsig[t, j] - lm)


@numba.njit(cache=True)
def _prep_term(y, ey, ly, W, sig, z, l1b, mii):
    """Pass 2 of :func:`_prep` over a block: ``l1b = log(1 - beta) = min(-y, 0) - ly`` and, from the
    shifted normalisers ``z = Z`` (``sig @ W[:K].T``), ``mii[r, i] = (1 - beta_i) + beta_i W_ii sig_i / Z_i``
    (= ``M_t[i, i]``; 0 where ``Z_i`` is below ``_Z_RESCUE``, done exactly in the last pass)."""
    m, k = y.shape
    for r in range(m):
        t = r
        for i in range(k):
            yi = y[r, i]
            e = ey[r, i]
            l1b[t, i] = (-yi if yi > 0.0 else 0.0) - ly[r, i]
            d = 1.0 / (1.0 + e)
            b = d if yi >= 0.0 else e * d
            ob = e * d if yi >= 0.0 else d
            zt = z[r, i]
            mii[r, i] = ob + b * W[i, i] * sig[t, i] / zt if zt >= _Z_RESCUE else 0.0


@numba.njit(cache=True)
def _prep_finish(y, ly, logW, logz, logm, logsig, l1b, lq, lmax, diag, stay):
    """Last pass of :func:`_prep` over a block (``logz = log z``, ``logm = log mii`` of pass 2):
    ``lq = log beta - log Z - lmax`` and (if ``stay``) ``diag = log M_t[i, i]``; rows whose normaliser is tiny
    (``Z_i < _Z_RESCUE``) get ``lq`` exactly in log space, and a stay factor below ``_P_SAFE`` an exact
    ``logaddexp`` of its two branches."""
    m, k = y.shape
    for r in range(m):
        t = r
        for i in range(k):
            yi = y[r, i]
            lb = (yi if yi < 0.0 else 0.0) - ly[r, i]
            if logz[r, i] >= _LOG_Z_RESCUE:
                q = -np.inf if lb == -np.inf else lb - logz[r, i] - lmax[t]
            else:
                lz = _row_logz(logW, i, logsig[t])
                q = -np.inf if lz == -np.inf or lb == -np.inf else lb - lz
            lq[t, i] = q
            if not stay:
                continue
            if logm[r, i] >= _LOG_P_SAFE:
                diag[t, i] = logm[r, i]
            elif q == -np.inf:
                diag[t, i] = l1b[t, i]
            else:
                diag[t, i] = _logaddexp(l1b[t, i], q + logW[i, i] + logsig[t, i])


# Rows per block: the block's scratch arrays are reused (in cache, no fresh pages) between the passes,
# and its (block, K) x (K, K) product ``Z = sig @ W[:K].T`` is below OpenBLAS's threshold for threading
# (m n k < 262,144 for K <= 16), so it runs in the calling thread (one threaded product over all rows
# stalled ~20x under load).
_BLOCK = 1024


def _blocks(il: np.ndarray, tl: np.ndarray, W: np.ndarray, logW: np.ndarray, out: tuple, stay: bool):
    """Compute the per-step pieces block by block: yields ``(lo, hi, logsig, lq, l1b, sig, lmax, diag)`` with
    each piece the block's rows of its array in ``out`` (``(logsig, lq, l1b, sig, lmax, diag)``, full (N, .)
    arrays), or of a reused scratch block where ``out`` has None; ``diag`` only if ``stay``.

    Six transcendental functions per element, all numpy's vectorised ones (exp, log1p of -|logit| for
    both classifiers; log of Z and of M_ii; one scalar exp/log per element, as before, cost ~5x more);
    the arithmetic around them in four fused numba passes per block."""
    n, k = il.shape
    b = min(n, _BLOCK)
    ex, ey, lx, ly, z, mii = (np.empty((b, k)) for _ in range(6))
    scratch = [np.empty((b, k)) if o is None else None for o in out]
    if out[4] is None:
        scratch[4] = np.empty(b)
    WT = np.ascontiguousarray(W[:k].T)
    with np.errstate(divide="ignore"):
        for lo in range(0, n, b):
            hi = min(n, lo + b)
            m = hi - lo
            x, y = il[lo:hi], tl[lo:hi]
            bx, by, blx, bly, bz, bm = (a[:m] for a in (ex, ey, lx, ly, z, mii))
            views = (o[lo:hi] if o is not None else c[:m] for o, c in zip(out, scratch, strict=True))
            ls, q, o1b, osig, omax, odg = views
            neg_abs(x, bx)
            neg_abs(y, by)
            np.exp(bx, out=bx)
            np.exp(by, out=by)
            np.log1p(bx, out=blx)
            np.log1p(by, out=bly)
            _prep_init(x, bx, blx, ls, osig, omax)
            np.matmul(osig, WT, out=bz)
            _prep_term(y, by, bly, W, osig, bz, o1b, bm)
            np.log(bz, out=bz)
            if stay:
                np.log(bm, out=bm)
            _prep_finish(y, bly, logW, bz, bm, ls, o1b, q, omax, odg, stay)
            yield lo, hi, ls, q, o1b, osig, omax, odg


def _prep(il: np.ndarray, tl: np.ndarray, W: np.ndarray, logW: np.ndarray, *, forward: bool = True,
          viterbi: bool = True) -> tuple:
    """Per-step log pieces for ``t >= 1`` (row 0 unused; ``il, tl (N, K)``): ``logsig[t] = log sigma(t)``,
    ``lq[t, i] = log beta_i(t) - log Z_i(t)`` with ``Z_i = sum_k W_ik sigma_k`` (``-inf`` if Z_i = 0), so
    that ``log(beta_i Init_ij) = lq_i + log W_ij + log sigma_j``; for the forward-backward passes
    ``l1b[t] = log(1 - beta(t))``, ``sig[t] = exp(logsig[t] - lmax[t])`` and ``lmax[t] = max_j logsig[t, j]``;
    for Viterbi the stay factor ``diag[t, i] = log M_t[i, i] = log((1 - beta_i) + beta_i Init_ii)``.
    Returns ``(logsig, lq, l1b, sig, lmax, diag)``, None for the pieces not asked for (fresh memory costs
    about as much as the arithmetic). The online tracker computes the same pieces one step at a time
    (:func:`_prep_step`, scalar code); both agree to rounding (tests).
    """
    n, k = il.shape
    f = (lambda *shape: np.empty(shape)) if forward else (lambda *shape: None)
    out = (np.empty((n, k)), np.empty((n, k)), f(n, k), f(n, k), f(n), np.empty((n, k)) if viterbi else None)
    for _ in _blocks(il, tl, W, logW, out, viterbi):
        pass
    for piece, row0 in zip(out, (0.0, -np.inf, 0.0, 0.0, 0.0, 0.0), strict=True):
        if piece is not None:
            piece[0] = row0
    return out


@numba.njit(cache=True)
def _predict_step(la, tp, lq, l1b, logsig, sig, t, lmax, W, logW, pred_ptr, pred_idx, src, u, xs, ys, ex, lp):
    """One step of the forward pass before the emission: ``lp[j] = log sum_i exp(la[tp, i]) M_t[i, j]``
    (``la[tp]`` the previous max-normalised log alpha; rows t of ``lq, l1b, logsig, sig`` and ``lmax``: step
    t's pieces from :func:`_prep_step`; 2-D arrays and row indices, so no row views are made per step;
    ``src, u, xs, ys, ex (K,)`` scratch). Returns the common shift ``sh``
    (``-inf``: no phase reachable, ``lp`` then unfilled).

    Inflow ``u_j = sum_i exp(la_i + lq_i - m) W_ij`` is a shifted probability-space product; a column
    whose ``u_j`` is tiny (all its predecessors far below the best source) is redone exactly in log
    space over its predecessors.
    """
    k = la.shape[1]
    mq = -np.inf
    for i in range(k):
        s = la[tp, i] + lq[t, i]
        src[i] = s
        if s > mq:
            mq = s
    for j in range(k):
        u[j] = 0.0
    if mq > -np.inf:
        for i in range(k):
            a = math.exp(src[i] - mq)
            if a != 0.0:
                for j in range(k):
                    u[j] += a * W[i, j]
    # stay branch xs_j = la_j + log(1 - beta_j); initiation branch ys_j (exact log for tiny u_j,
    # else the upper bound log sigma_j + mq of log(sigma_j u_j) + mq, since u_j <= K)
    sh = -np.inf
    for j in range(k):
        x = la[tp, j] + l1b[t, j]
        xs[j] = x
        if x > sh:
            sh = x
        if u[j] >= _U_SAFE:
            ex[j] = False
            y = logsig[t, j] + mq
        else:
            ex[j] = True
            cm = -np.inf
            for pp in range(pred_ptr[j], pred_ptr[j + 1]):
                i = pred_idx[pp]
                c = src[i] + logW[i, j]
                if c > cm:
                    cm = c
            if cm == -np.inf:
                y = -np.inf
            else:
                s = 0.0
                for pp in range(pred_ptr[j], pred_ptr[j + 1]):
                    i = pred_idx[pp]
                    s += math.exp(src[i] + logW[i, j] - cm)
                y = logsig[t, j] + cm + math.log(s)
        ys[j] = y
        if y > sh:
            sh = y
    if sh == -np.inf:
        return -np.inf
    f = math.exp(mq + lmax - sh) if mq > -np.inf else 0.0
    for j in range(k):
        if ex[j]:
            yj = math.exp(ys[j] - sh)
        elif f < 1e300:
            yj = sig[t, j] * u[j] * f
        else:
            yj = math.exp(ys[j] - sh) * u[j]
        pj = math.exp(xs[j] - sh) + yj
        if pj >= _P_SAFE:
            lp[j] = math.log(pj) + sh
        else:
            # far below the step's best: combine exactly in log space
            yl = ys[j] if ex[j] else (ys[j] + math.log(u[j]) if u[j] > 0.0 else -np.inf)
            lp[j] = _logaddexp(xs[j], yl)
    return sh


@numba.njit(cache=True)
def _forward(log_emit, init_logit, W, logW, logsig, lq, l1b, sig, lmax, pred_ptr, pred_idx, la):
    """Forward pass.  ``la[t] = log alpha_t - max_j log alpha_t`` (filtered, max-normalised).

    Inflow ``u_j = sum_i exp(la_i + lq_i - m) W_ij`` is a shifted probability-space product; a column
    whose ``u_j`` is tiny (all its predecessors far below the best source) is redone exactly in log
    space over its predecessors.  Returns the log-likelihood (``-inf`` if impossible).
    """
    n, k = log_emit.shape
    src = np.empty(k)
    u = np.empty(k)
    xs = np.empty(k)
    ys = np.empty(k)
    ex = np.empty(k, dtype=np.bool_)
    ls0 = np.empty(k)
    _fill_logsig(init_logit, 0, ls0)
    m = _start_scores(log_emit, logW, ls0, la[0])
    if m == -np.inf:
        return -np.inf
    for j in range(k):
        la[0, j] -= m
    ll = m
    for t in range(1, n):
        mq = -np.inf
        for i in range(k):
            s = la[t - 1, i] + lq[t, i]
            src[i] = s
            if s > mq:
                mq = s
        for j in range(k):
            u[j] = 0.0
        if mq > -np.inf:
            for i in range(k):
                a = math.exp(src[i] - mq)
                if a != 0.0:
                    for j in range(k):
                        u[j] += a * W[i, j]
        # stay branch xs_j = la_j + log(1 - beta_j); initiation branch ys_j (exact log for tiny u_j,
        # else the upper bound log sigma_j + mq of log(sigma_j u_j) + mq, since u_j <= K)
        sh = -np.inf
        for j in range(k):
            x = la[t - 1, j] + l1b[t, j]
            xs[j] = x
            if x > sh:
                sh = x
            if u[j] >= _U_SAFE:
                ex[j] = False
                y = logsig[t, j] + mq
            else:
                ex[j] = True
                cm = -np.inf
                for pp in range(pred_ptr[j], pred_ptr[j + 1]):
                    i = pred_idx[pp]
                    c = src[i] + logW[i, j]
                    if c > cm:
                        cm = c
                if cm == -np.inf:
                    y = -np.inf
                else:
                    s = 0.0
                    for pp in range(pred_ptr[j], pred_ptr[j + 1]):
                        i = pred_idx[pp]
                        s += math.exp(src[i] + logW[i, j] - cm)
                    y = logsig[t, j] + cm + math.log(s)
            ys[j] = y
            if y > sh:
                sh = y
        if sh == -np.inf:
            return -np.inf
        f = math.exp(mq + lmax[t] - sh) if mq > -np.inf else 0.0
        m = -np.inf
        for j in range(k):
            if ex[j]:
                yj = math.exp(ys[j] - sh)
            elif f < 1e300:
                yj = sig[t, j] * u[j] * f
            else:
                yj = math.exp(ys[j] - sh) * u[j]
            pj = math.exp(xs[j] - sh) + yj
            if pj >= _P_SAFE:
                v = math.log(pj) + sh + log_emit[t, j]
            else:
                # far below the step's best: combine exactly in log space
                yl = ys[j] if ex[j] else (ys[j] + math.log(u[j]) if u[j] > 0.0 else -np.inf)
                v = _logaddexp(xs[j], yl) + log_emit[t, j]
            la[t, j] = v
            if v > m:
                m = v
        if m == -np.inf:
            return -np.inf
        for j in range(k):
            la[t, j] -= m
        ll += m
    s = 0.0
    for j in range(k):
        s += math.exp(la[n - 1, j])
    return ll + math.log(s)


@numba.njit(cache=True)
def _backward(log_emit, W, logW, logsig, lq, l1b, succ_ptr, succ_idx, la, term_post, enter_post, acc,
              direct):
    """Backward pass and posteriors.  Overwrites ``la`` with ``gamma`` in place.

    With ``y_j = log sigma_j + log e_t(j) + log b_t(j)`` and ``g = exp(y - max y)``, ``v = W @ g``:
    the two branches of ``alpha_{t-1}(i) b_{t-1}(i)`` are ``exp(la_i + log(1-beta_i) + log e_t(i) +
    log b_t(i))`` (stay) and ``exp(la_i + lq_i + max y) v_i`` (terminate), both shifted by a common
    maximum; ``xi_ij = c_i W_ij g_j`` with ``c_i = exp(la_i + lq_i + max y - L_t)`` so the factorised
    transition counts are ``W * acc``.  Rows with tiny ``v_i`` are done exactly (``direct``).  Then
    ``log b_{t-1} = log gamma_{t-1} - la_{t-1}``.  Returns False on numerical breakdown.
    """
    n, k = la.shape
    lbt = np.zeros(k)
    yv = np.empty(k)
    g = np.empty(k)
    v = np.empty(k)
    z1 = np.empty(k)
    z2 = np.empty(k)
    e2 = np.empty(k)
    exact = np.empty(k, dtype=np.bool_)
    for i in range(k):
        for j in range(k):
            acc[i, j] = 0.0
            direct[i, j] = 0.0
    s = 0.0
    for j in range(k):
        e = math.exp(la[n - 1, j])
        g[j] = e
        s += e
    for j in range(k):
        gj = g[j] / s
        lbt[j] = math.log(gj) - la[n - 1, j] if gj > 0.0 else -np.inf
        la[n - 1, j] = gj
    for t in range(n - 1, 0, -1):
        my = -np.inf
        for j in range(k):
            y = logsig[t, j] + log_emit[t, j] + lbt[j]
            yv[j] = y
            if y > my:
                my = y
        for j in range(k):
            g[j] = 0.0 if my == -np.inf else math.exp(yv[j] - my)
        sh = -np.inf
        for i in range(k):
            ai = la[t - 1, i]
            x = ai + l1b[t, i] + log_emit[t, i] + lbt[i]
            z1[i] = x
            if x > sh:
                sh = x
            sv = 0.0
            for j in range(k):
                sv += W[i, j] * g[j]
            v[i] = sv
            w = ai + lq[t, i]
            if sv >= _U_SAFE:
                exact[i] = False
                w += my
            else:
                exact[i] = True
                cm = -np.inf
                for pp in range(succ_ptr[i], succ_ptr[i + 1]):
                    j = succ_idx[pp]
                    x = logW[i, j] + yv[j]
                    if x > cm:
                        cm = x
                if cm == -np.inf or w == -np.inf:
                    w = -np.inf
                else:
                    sv = 0.0
                    for pp in range(succ_ptr[i], succ_ptr[i + 1]):
                        j = succ_idx[pp]
                        sv += math.exp(logW[i, j] + yv[j] - cm)
                    w += cm + math.log(sv)
            z2[i] = w
            if w > sh:
                sh = w
        if not (sh > -np.inf and sh < np.inf):
            return False
        S = 0.0
        for i in range(k):
            e1 = math.exp(z1[i] - sh)
            e = math.exp(z2[i] - sh)
            if exact[i]:
                t2 = e
            else:
                t2 = e * v[i]
            e2[i] = e
            z1[i] = e1
            z2[i] = t2
            S += e1 + t2
        if not (S > 0.0 and S < np.inf):
            return False
        inv = 1.0 / S
        L = sh + math.log(S)
        for j in range(k):
            enter_post[t, j] = 0.0
        for i in range(k):
            term_post[t, i] = z2[i] * inv
            if exact[i]:
                a = la[t - 1, i] + lq[t, i]
                if a > -np.inf:
                    for pp in range(succ_ptr[i], succ_ptr[i + 1]):
                        j = succ_idx[pp]
                        x = math.exp(a + logW[i, j] + yv[j] - L)
                        direct[i, j] += x
                        enter_post[t, j] += x
            else:
                ci = e2[i] * inv
                if ci != 0.0:
                    for j in range(k):
                        x = ci * g[j]
                        acc[i, j] += x
                        enter_post[t, j] += x * W[i, j]
        for i in range(k):
            gi = (z1[i] + z2[i]) * inv
            ai = la[t - 1, i]
            lbt[i] = math.log(gi) - ai if gi > 0.0 else -np.inf
            la[t - 1, i] = gi
    for j in range(k):
        term_post[0, j] = 0.0
        enter_post[0, j] = la[0, j]
    return True


# ----------------------------------------------------------------------------------------------
# online filtering: one step of the forward pass at a time (the tracker)
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _start_log(il, logW, ls0, out):
    """``out[j] = log Init_{START, j}`` at step 0 from its initiation logits ``il (1, K)`` (``ls0 (K,)``
    scratch); False when START reaches no phase."""
    k = il.shape[1]
    for j in range(k):
        ls0[j] = _log_sigmoid(il[0, j])
    logz = _row_logz(logW, k, ls0)
    if logz == -np.inf:
        return False
    for j in range(k):
        out[j] = logW[k, j] + ls0[j] - logz
    return True


@numba.njit(cache=True)
def _online_predict(t, la_prev, il, tl, W, logW, pred_ptr, pred_idx, work, ex, lp):
    """``lp[j] = log sum_i exp(la_prev_i) M_t[i, j]`` (t >= 1) or ``log Init_{START, j}`` (t = 0), up to a
    common constant, from step t's logits ``il, tl (1, K)``; ``la_prev (1, K)``; ``work (9, K)`` and ``ex (K,)``
    scratch.  Returns False when no phase is reachable.  The same arithmetic as :func:`_forward`'s step t."""
    if t == 0:
        return _start_log(il, logW, work[0], lp)
    st, logsig, lq, l1b = work[0:1], work[1:2], work[2:3], work[3:4]
    lm = _prep_step(il, tl, 0, W, logW, st, logsig, lq, l1b)
    sh = _predict_step(la_prev, 0, lq, l1b, logsig, st, 0, lm, W, logW, pred_ptr, pred_idx, work[4], work[5],
                       work[6], work[7], ex, lp)
    return sh > -np.inf


@numba.njit(cache=True)
def _online_step(t, la_prev, le, il, tl, W, logW, pred_ptr, pred_idx, work, ex, lp, la):
    """Step t of the forward pass: ``lp`` as :func:`_online_predict`, then ``la = lp + le - max`` (the
    filtered log alpha ``(1, K)``, max-normalised, exactly :func:`_forward`'s ``la[t]``).  Returns the max (the
    step's log normaliser, ``-inf`` when the data are impossible)."""
    k = le.shape[0]
    if not _online_predict(t, la_prev, il, tl, W, logW, pred_ptr, pred_idx, work, ex, lp):
        return -np.inf
    m = -np.inf
    for j in range(k):
        v = lp[j] + le[j]
        la[0, j] = v
        if v > m:
            m = v
    if m == -np.inf:
        return -np.inf
    for j in range(k):
        la[0, j] -= m
    return m


@numba.njit(cache=True)
def _online_run(le, il, tl, W, logW, pred_ptr, pred_idx, pred, filt, inc):
    """:func:`_online_step` over every row: ``pred (N, K)`` predictive and ``filt (N, K)`` filtered
    probabilities, ``inc (N,)`` log p(x_t | x_<t); returns the number of steps done (< N: impossible)."""
    n, k = le.shape
    work = np.empty((9, k))
    ex = np.empty(k, dtype=np.bool_)
    lp = np.empty(k)
    la_prev = np.zeros((1, k))
    la = np.empty((1, k))
    lse_prev = 0.0
    for t in range(n):
        m = _online_step(t, la_prev, le[t], il[t:t + 1], tl[t:t + 1], W, logW, pred_ptr, pred_idx, work, ex, lp, la)
        if m == -np.inf:
            return t
        _normalise_log(lp, pred[t])
        lse = _normalise_log(la[0], filt[t])
        inc[t] = m + lse - (lse_prev if t > 0 else 0.0)
        lse_prev = lse
        for j in range(k):
            la_prev[0, j] = la[0, j]
    return n


@numba.njit(cache=True)
def _online_min_predict(t, la_prev, il, tl, W, logW, pred_ptr, pred_idx, work, lp):
    """The predictive step of the forward pass restricted to paths whose every segment but the current one
    lasts at least ``d >= 2`` steps (the paths :func:`_viterbi_min` maximises over): ``lp (K, d)``, log
    sum over such paths of P(rho_0..rho_t = (j, age a), data of steps 0..t-1), up to a common constant, from
    ``la_prev (K, d)`` (step t-1's filtered log alpha over (phase, age), max-normalised; a + 1 steps into the
    segment, a = d - 1: d or more) and step t's logits ``il, tl (1, K)``; ``work (9, K)`` scratch. A segment
    is left only at a = d - 1 and only for another phase (re-entering j continues j's segment: its
    ``M_t[j, j]``). Exact log-space arithmetic (logaddexp per term). Returns False when no state is reachable.
    """
    k, d = lp.shape
    if t == 0:
        if not _start_log(il, logW, work[0], work[1]):
            return False
        for j in range(k):
            lp[j, 0] = work[1, j]
            for a in range(1, d):
                lp[j, a] = -np.inf
        return True
    st, logsig, lq, l1b = work[0:1], work[1:2], work[2:3], work[3:4]
    _prep_step(il, tl, 0, W, logW, st, logsig, lq, l1b)
    ok = False
    for j in range(k):
        # enter j (age 0) from another phase at age d - 1
        c = -np.inf
        for pp in range(pred_ptr[j], pred_ptr[j + 1]):
            i = pred_idx[pp]
            if i != j:
                c = _logaddexp(c, la_prev[i, d - 1] + lq[0, i] + logW[i, j])
        lp[j, 0] = c + logsig[0, j]
        # stay: M_t[j, j] = (1 - beta_j) + beta_j Init_jj
        stay = _logaddexp(l1b[0, j], lq[0, j] + logW[j, j] + logsig[0, j])
        full = _logaddexp(la_prev[j, d - 2], la_prev[j, d - 1])
        for a in range(d - 2, 0, -1):
            lp[j, a] = la_prev[j, a - 1] + stay
        lp[j, d - 1] = full + stay
        for a in range(d):
            if lp[j, a] > -np.inf:
                ok = True
    return ok


@numba.njit(cache=True)
def _online_min_step(t, la_prev, le, il, tl, W, logW, pred_ptr, pred_idx, work, lp, la):
    """:func:`_online_min_predict`, then ``la = lp + le (per phase) - max`` (``(K, d)``); returns the max
    (``-inf``: the data are impossible on every such path)."""
    k, d = lp.shape
    if not _online_min_predict(t, la_prev, il, tl, W, logW, pred_ptr, pred_idx, work, lp):
        return -np.inf
    m = -np.inf
    for j in range(k):
        for a in range(d):
            v = lp[j, a] + le[j]
            la[j, a] = v
            if v > m:
                m = v
    if m == -np.inf:
        return -np.inf
    for j in range(k):
        for a in range(d):
            la[j, a] -= m
    return m


@numba.njit(cache=True)
def _phase_log(x, out):
    """``out[j] = log sum_a exp(x[j, a])`` of ``x (K, d)``."""
    k, d = x.shape
    for j in range(k):
        v = -np.inf
        for a in range(d):
            v = _logaddexp(v, x[j, a])
        out[j] = v


@numba.njit(cache=True)
def _online_min_run(le, il, tl, W, logW, pred_ptr, pred_idx, d, pred, filt, inc):
    """:func:`_online_min_step` over every row (as :func:`_online_run`; probabilities per phase, summed over
    ages); returns the number of steps done."""
    n, k = le.shape
    work = np.empty((9, k))
    lp = np.empty((k, d))
    la_prev = np.zeros((k, d))
    la = np.empty((k, d))
    x = np.empty(k)
    lse_prev = 0.0
    for t in range(n):
        m = _online_min_step(t, la_prev, le[t], il[t:t + 1], tl[t:t + 1], W, logW, pred_ptr, pred_idx, work,
                             lp, la)
        if m == -np.inf:
            return t
        _phase_log(lp, x)
        _normalise_log(x, pred[t])
        _phase_log(la, x)
        lse = _normalise_log(x, filt[t])
        inc[t] = m + lse - (lse_prev if t > 0 else 0.0)
        lse_prev = lse
        for j in range(k):
            for a in range(d):
                la_prev[j, a] = la[j, a]
    return n


@numba.njit(cache=True)
def _normalise_log(x, out):
    """``out = exp(x - max x) / sum``; returns ``log sum_j exp(x_j)``."""
    k = x.shape[0]
    mx = -np.inf
    for j in range(k):
        if x[j] > mx:
            mx = x[j]
    s = 0.0
    for j in range(k):
        e = math.exp(x[j] - mx) if mx > -np.inf else 0.0
        out[j] = e
        s += e
    for j in range(k):
        out[j] /= s
    return mx + math.log(s)


# ----------------------------------------------------------------------------------------------
# Viterbi (log space)
# ----------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _viterbi_steps(le, logWT, logsig, lq, diag, r0, delta, bp):
    """Viterbi's max-product over rows ``r0..`` of a block of steps (every array the block's rows), the
    scores ``delta (K,)`` carried in place; ``bp[r, j]`` the phase step r came from; ``logWT = log W[:K].T``
    (contiguous). Returns False when no phase is reachable.

    ``log M_t[i, j] = lq_i + log W_ij + logsig_j`` for j != i (leave i for j) and ``diag_j`` for j = i
    (stay, or terminate and re-enter j; it bounds the i = j leave term, so the max may include it).
    Ties keep staying, then the first predecessor."""
    m, k = le.shape
    g = np.empty(k)
    new = np.empty(k)
    for r in range(r0, m):
        for i in range(k):
            g[i] = delta[i] + lq[r, i]
        best = -np.inf
        for j in range(k):
            off = -np.inf
            oarg = j
            for i in range(k):
                v = g[i] + logWT[j, i]
                if v > off:
                    off = v
                    oarg = i
            a = delta[j] + diag[r, j]
            b = off + logsig[r, j]
            if a >= b:
                v = a + le[r, j]
                bp[r, j] = j
            else:
                v = b + le[r, j]
                bp[r, j] = oarg
            new[j] = v
            best = v if v > best else best
        if best == -np.inf:
            return False
        for j in range(k):
            delta[j] = new[j]
    return True


@numba.njit(cache=True)
def _trace_back(delta, bp, path):
    """``path`` from the last step's scores ``delta (K,)`` and back-pointers ``bp (N, K)``; returns the best score."""
    n = bp.shape[0]
    best = -np.inf
    arg = 0
    for j in range(delta.shape[0]):
        if delta[j] > best:
            best = delta[j]
            arg = j
    path[n - 1] = arg
    for t in range(n - 1, 0, -1):
        arg = bp[t, arg]
        path[t - 1] = arg
    return best


def _viterbi_start(le: np.ndarray, il: np.ndarray, logW: np.ndarray) -> np.ndarray | None:
    """Step 0's scores ``log Init_{START, j}(0) + log e_0(j)``, shape (K,); None when no phase can start."""
    k = le.shape[1]
    ls0, delta = np.empty(k), np.empty(k)
    _fill_logsig(il, 0, ls0)
    return None if _start_scores(le, logW, ls0, delta) == -np.inf else delta


@numba.njit(cache=True)
def _viterbi_min(log_emit, init_logit, logW, logsig, lq, diag, d, path):
    """Viterbi over paths whose every segment (run of one phase) lasts at least ``d >= 2`` steps.

    State (j, a): phase j, a + 1 steps into its segment (a = d - 1: d or more). A segment is left
    only from a = d - 1, and only for another phase (re-entering j continues j's segment). The path
    must end in a = d - 1, unless no such path exists (the demo is shorter than the constraint
    allows), then the best end of any age is taken.
    """
    n, k = log_emit.shape
    delta = np.full((k, d), -np.inf)
    new = np.empty((k, d))
    ls0 = np.empty(k)
    bp = np.empty((n, k), dtype=np.int32)  # backpointer of (j, a = 0): the phase left
    _fill_logsig(init_logit, 0, ls0)
    d0 = np.empty(k)
    if _start_scores(log_emit, logW, ls0, d0) == -np.inf:
        return -np.inf
    for j in range(k):
        delta[j, 0] = d0[j]
    # (j, a >= 1) always came from (j, a - 1) except (j, d - 1), which may have come from itself
    stay_full = np.zeros((n, k), dtype=np.bool_)
    for t in range(1, n):
        best = -np.inf
        for j in range(k):
            off = -np.inf
            oarg = j
            for i in range(k):
                if i != j:
                    c = delta[i, d - 1] + lq[t, i] + logW[i, j]
                    if c > off:
                        off = c
                        oarg = i
            e = log_emit[t, j]
            new[j, 0] = off + logsig[t, j] + e
            bp[t, j] = oarg
            for a in range(1, d - 1):
                new[j, a] = delta[j, a - 1] + diag[t, j] + e
            grow = delta[j, d - 2]
            keep = delta[j, d - 1]
            stay_full[t, j] = keep > grow
            new[j, d - 1] = (keep if keep > grow else grow) + diag[t, j] + e
            for a in range(d):
                if new[j, a] > best:
                    best = new[j, a]
        if best == -np.inf:
            return -np.inf
        for j in range(k):
            for a in range(d):
                delta[j, a] = new[j, a]
    best = -np.inf
    arg = 0
    age = d - 1
    for j in range(k):
        if delta[j, d - 1] > best:
            best = delta[j, d - 1]
            arg = j
    if best == -np.inf:
        for j in range(k):
            for a in range(d):
                if delta[j, a] > best:
                    best = delta[j, a]
                    arg = j
                    age = a
    path[n - 1] = arg
    for t in range(n - 1, 0, -1):
        if age == 0:
            arg = bp[t, arg]
            age = d - 1
        elif age == d - 1 and stay_full[t, arg]:
            pass
        else:
            age -= 1
        path[t - 1] = arg
    return best


# ----------------------------------------------------------------------------------------------
# Python wrappers
# ----------------------------------------------------------------------------------------------


def _as_float_2d(name, x, shape=None):
    try:
        a = np.ascontiguousarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a float array: {exc}") from None
    if a.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if np.isnan(a).any():
        raise ValueError(f"{name} must not contain NaN")
    return a


def _validate(log_emit, init_logit, term_logit, allowed, pi):
    """Check shapes/values; return contiguous float64 inputs and row-normalised ``W``, ``log W``."""
    le = _as_float_2d("log_emit", log_emit)
    n, k = le.shape
    if n < 1 or k < 1:
        raise ValueError(f"log_emit must have shape (N, K) with N >= 1 and K >= 1, got {le.shape}")
    if le.max() == np.inf:  # one reduction (np.isposinf builds two masks)
        raise ValueError("log_emit must not contain +inf")
    il = _as_float_2d("init_logit", init_logit, (n, k))
    tl = _as_float_2d("term_logit", term_logit, (n, k))
    W, logW = transition_weights(allowed, pi, k)
    return le, il, tl, W, logW


def transition_weights(allowed, pi, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Checked ``W = allowed * pi`` with each row scaled to max 1, and ``log W`` (``-inf`` where forbidden):
    shapes (K + 1, K), row K the START."""
    al = np.asarray(allowed)
    if k is None:
        k = al.shape[1] if al.ndim == 2 else -1
    if al.shape != (k + 1, k):
        raise ValueError(f"allowed must have shape (K + 1, K) = {(k + 1, k)}, got {al.shape}")
    if al.dtype != np.bool_:
        if al.dtype.kind not in "biuf" or not np.isin(al, (0, 1)).all():
            raise ValueError("allowed must be a boolean array (or 0/1 values)")
        al = al.astype(bool)
    pr = np.asarray(pi, dtype=np.float64)
    if pr.shape != (k + 1, k):
        raise ValueError(f"pi must have shape (K + 1, K) = {(k + 1, k)}, got {pr.shape}")
    if not np.isfinite(pr).all() or (pr < 0).any():
        raise ValueError("pi must be finite and >= 0")
    W = np.where(al, pr, 0.0)
    rmax = W.max(axis=1)
    W = np.ascontiguousarray(W / np.where(rmax > 0, rmax, 1.0)[:, None])
    with np.errstate(divide="ignore"):
        logW = np.log(W)
    return W, logW


def _csr(mask):
    """Row-wise nonzero pattern of a boolean matrix as (ptr, idx) int64 arrays."""
    ptr = np.zeros(mask.shape[0] + 1, dtype=np.int64)
    ptr[1:] = np.cumsum(mask.sum(1))
    return ptr, np.ascontiguousarray(np.nonzero(mask)[1], dtype=np.int64)


def _run_forward(le, il, tl, W, logW, pieces=None):
    n, k = le.shape
    logsig, lq, l1b, sig, lmax, _ = pieces if pieces is not None else _prep(il, tl, W, logW, viterbi=False)
    pred_ptr, pred_idx = _csr((W[:k] > 0).T)
    la = np.empty((n, k))
    ll = _forward(le, il, W, logW, logsig, lq, l1b, sig, lmax, pred_ptr, pred_idx, la)
    return float(ll), (logsig, lq, l1b, la)


def forward_backward(log_emit, init_logit, term_logit, allowed, pi) -> Posterior:
    """Posterior marginals of the STARHMM for one demo (forward-backward, see module notes).

    Parameters
    ----------
    log_emit : array_like, shape (N, K)
        ``log p(x_t | rho_t = i)``.
    init_logit : array_like, shape (N, K)
        Logit of node j's initiation classifier at the state that starts step t.
    term_logit : array_like, shape (N, K)
        Logit of node i's termination classifier at the same state (row 0 unused).
    allowed : array_like of bool, shape (K + 1, K)
        ``allowed[i, j]``: j is a successor of i; row K = START's allowed first phases.
    pi : array_like, shape (K + 1, K)
        Non-negative weights ``pi_ij``; ``W = allowed * pi``.

    Returns
    -------
    Posterior
        ``loglik`` and the posterior arrays (see :class:`Posterior`).  If no path has positive
        probability, ``loglik = -inf`` and every posterior array is filled with NaN.

    Notes
    -----
    ``P(eps_{t-1} = 1, rho_{t-1} = i, rho_t = j | data) = alpha_{t-1}(i) beta_i(t) Init_ij(t)
    e_t(j) b_t(j) / L``, computed without an ``N x K x K`` array.  Time ``O(N K^2)``, memory
    ``O(N K)``.  Raises ``FloatingPointError`` if a backward normaliser is not finite (should not
    happen when ``loglik`` is finite).
    """
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    n, k = le.shape
    ll, (logsig, lq, l1b, la) = _run_forward(le, il, tl, W, logW)
    if ll == -np.inf:
        nan = np.full((n, k), np.nan)
        return Posterior(-np.inf, nan, nan.copy(), nan.copy(), np.full((k + 1, k), np.nan))
    term_post = np.empty((n, k))
    enter_post = np.empty((n, k))
    acc = np.empty((k, k))
    direct = np.empty((k, k))
    succ_ptr, succ_idx = _csr(W[:k] > 0)
    ok = _backward(le, W, logW, logsig, lq, l1b, succ_ptr, succ_idx, la, term_post, enter_post, acc, direct)
    if not ok:
        raise FloatingPointError("forward_backward: backward recursion broke down numerically")
    gamma = la
    trans = np.empty((k + 1, k))
    trans[:k] = W[:k] * acc + direct
    trans[k] = gamma[0]
    return Posterior(ll, gamma, term_post, enter_post, trans)


def log_likelihood(log_emit, init_logit, term_logit, allowed, pi) -> float:
    """Marginal log-likelihood ``log sum_rho P(rho, data)`` (forward pass only).

    Same parameters as :func:`forward_backward`; returns ``-inf`` if no path is possible.
    """
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    return _run_forward(le, il, tl, W, logW)[0]


def viterbi(log_emit, init_logit, term_logit, allowed, pi, min_steps: int = 1) -> tuple[np.ndarray, float]:
    """Most probable phase path under ``M_t`` (termination marginalised), in log space.

    Same parameters as :func:`forward_backward`; ``min_steps > 1`` restricts the maximisation to
    paths whose every segment (maximal run of one phase) lasts at least ``min_steps`` steps (the
    joint probability is the model's, unchanged; see :func:`_viterbi_min`).

    Returns
    -------
    path : ndarray of int64, shape (N,)
        ``argmax_rho P(rho, data)``; ``np.full(N, -1)`` if no path has positive probability.
    logp : float
        ``log P(path, data)``; ``-inf`` if no path is possible.

    Notes
    -----
    With ``min_steps = 1`` the per-step pieces are computed block by block into reused scratch and the
    recursion runs on each block as it is made (nothing of size N x K but the back-pointers);
    :func:`log_likelihood_and_viterbi` runs the same recursion on the forward pass's pieces.
    """
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    if int(min_steps) != 1:
        return _run_viterbi(le, il, logW, _prep(il, tl, W, logW, forward=False), min_steps)
    n, k = le.shape
    fail = np.full(n, -1, dtype=np.int64), -np.inf
    delta = _viterbi_start(le, il, logW)
    if delta is None:
        return fail
    bp = np.empty((n, k), dtype=np.int32)
    logWT = np.ascontiguousarray(logW[:k].T)
    for lo, hi, ls, q, _, _, _, dg in _blocks(il, tl, W, logW, (None,) * 6, True):
        if not _viterbi_steps(le[lo:hi], logWT, ls, q, dg, 1 if lo == 0 else 0, delta, bp[lo:hi]):
            return fail
    path = np.empty(n, dtype=np.int64)
    return path, float(_trace_back(delta, bp, path))


def _run_viterbi(le, il, logW, pieces, min_steps):
    """Viterbi on precomputed pieces (:func:`_prep` with ``viterbi=True``)."""
    n, k = le.shape
    logsig, lq, diag = pieces[0], pieces[1], pieces[5]
    if int(min_steps) < 1:
        raise ValueError(f"min_steps must be >= 1, got {min_steps}")
    path = np.empty(n, dtype=np.int64)
    fail = np.full(n, -1, dtype=np.int64), -np.inf
    if int(min_steps) > 1:
        logp = float(_viterbi_min(le, il, logW, logsig, lq, diag, int(min_steps), path))
        return fail if logp == -np.inf else (path, logp)
    delta = _viterbi_start(le, il, logW)
    bp = np.empty((n, k), dtype=np.int32)
    logWT = np.ascontiguousarray(logW[:k].T)
    if delta is None or not _viterbi_steps(le, logWT, logsig, lq, diag, 1, delta, bp):
        return fail
    return path, float(_trace_back(delta, bp, path))


def log_likelihood_and_viterbi(log_emit, init_logit, term_logit, allowed, pi,
                               min_steps: int = 1) -> tuple[float, np.ndarray, float]:
    """:func:`log_likelihood` and :func:`viterbi` of one demo from one computation of the per-step pieces:
    ``(loglik, path, logp)``."""
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    pieces = _prep(il, tl, W, logW)
    ll = _run_forward(le, il, tl, W, logW, pieces)[0]
    path, logp = _run_viterbi(le, il, logW, pieces, min_steps)
    return ll, path, logp


def filtered(log_emit, init_logit, term_logit, allowed, pi) -> tuple[np.ndarray, float]:
    """The forward pass's normalised messages ``P(rho_t = j | data of steps 0..t)``, shape (N, K), and the
    log-likelihood (``-inf``, with every row NaN, when no path is possible)."""
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    ll, (_, _, _, la) = _run_forward(le, il, tl, W, logW)
    if ll == -np.inf:
        return np.full(le.shape, np.nan), ll
    out = np.exp(la - la.max(axis=1, keepdims=True))
    return out / out.sum(axis=1, keepdims=True), ll


def predecessors(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR ``(ptr, idx)`` of each phase's possible predecessors (START left out), from ``W (K + 1, K)``."""
    k = W.shape[1]
    return _csr((W[:k] > 0).T)


def online_filter(log_emit, init_logit, term_logit, allowed, pi, min_steps: int = 1
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The online filter over a whole demo, one step at a time: ``pred (N, K)`` with row t
    ``P(rho_t | steps 0..t-1, s_t)`` (before step t's emission), ``filt (N, K)`` with row t
    ``P(rho_t | steps 0..t)``, ``inc (N,)`` ``log p(x_t | x_<t)``; rows from an impossible step on are NaN.
    ``min_steps > 1``: over the paths whose every segment but the current one lasts at least ``min_steps``
    steps (those :func:`viterbi` maximises over with the same ``min_steps``; ``inc`` then sums to the log of
    P(data, such a path), not of p(data))."""
    le, il, tl, W, logW = _validate(log_emit, init_logit, term_logit, allowed, pi)
    n, k = le.shape
    ptr, idx = predecessors(W)
    pred = np.full((n, k), np.nan)
    filt = np.full((n, k), np.nan)
    inc = np.full(n, np.nan)
    if int(min_steps) < 1:
        raise ValueError(f"min_steps must be >= 1, got {min_steps}")
    if int(min_steps) == 1:
        done = _online_run(le, il, tl, W, logW, ptr, idx, pred, filt, inc)
    else:
        done = _online_min_run(le, il, tl, W, logW, ptr, idx, int(min_steps), pred, filt, inc)
    if done < n:
        inc[done] = -np.inf
    return pred, filt, inc
