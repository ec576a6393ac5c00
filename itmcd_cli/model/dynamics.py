"""Linear-Gaussian dynamics and policies, fitted by weighted least squares.

Dynamics: s_{t+1} ~ N(A s_t + B a_t (+ c), Sigma). The fit regresses the increment s_{t+1} - s_t on
the standardised regressors [s_t, a_t (, 1)] with a small ridge (so A is shrunk towards the identity),
and Sigma is the weighted residual covariance constrained to Sigma >= diag(floor): the constrained
maximum-likelihood estimate (eigenvalues of the floor-whitened covariance clipped at 1). The floor is
a fraction of each state dimension's one-step-increment variance, so a change of units changes no
decision and constant channels cannot make Sigma singular.

Policy: a_t ~ N(K s_t + k, Sigma), by the same penalised regression of a_t on the standardised s_t (k
unpenalised) with Sigma >= diag(a fraction of each action dimension's variance).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from itmcd_cli.model.task import Dynamics, Heading, Policy, column_scale

LOG_2PI = float(np.log(2 * np.pi))
CONSTANT_RATIO = 1e-6  # a channel that never moves: its floor relative to the least-moving channel's


def increment_floor(steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]], fraction: float) -> np.ndarray:
    """``fraction`` × per-dimension variance of s_{t+1} - s_t over all steps; shape (n,).

    A dimension whose increments are all zero falls back to its variance across demos (a value constant
    within each demo, such as a block's colour), and one that never changes at all to ``CONSTANT_RATIO`` ×
    the smallest positive increment variance of the others (1 when none moves): the training data say it
    does not move, so a later demo in which it does is a change no model trained here explains, whatever the
    channel's unit. (It fell back to 1 before: a button moving 3 cm was noise in metres and a new sub-task in
    millimetres.)
    """
    d = np.vstack([s1 - s for s, _, s1 in steps])
    v = d.var(axis=0)
    allv = np.vstack([s for s, _, _ in steps]).var(axis=0)
    moving = v[v > 0]
    still = CONSTANT_RATIO * float(moving.min()) if moving.size else 1.0
    v = np.where(v > 0, v, np.where(allv > 0, allv, still))
    return fraction * v


def action_floor(A: np.ndarray, fraction: float) -> np.ndarray:
    """``fraction`` × per-dimension variance of the actions ``A (N, m)``; a constant action falls back to 1."""
    v = A.var(axis=0) if len(A) else np.ones(A.shape[1])
    return fraction * np.where(v > 0, v, 1.0)


def above_floor(Sigma: np.ndarray, floor: np.ndarray) -> bool:
    """Whether Sigma (n, n) >= diag(floor (n,)): the floor-whitened covariance has eigenvalues >= 1 (to 1e-9)."""
    f = np.sqrt(floor)
    return bool(np.linalg.eigvalsh(Sigma / np.outer(f, f)).min() >= 1.0 - 1e-9)


def floor_covariance(S: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """argmax of the Gaussian likelihood over Sigma >= diag(floor) given the empirical covariance S (n, n)."""
    f = np.sqrt(floor)
    Sw = S / np.outer(f, f)
    lam, U = np.linalg.eigh((Sw + Sw.T) / 2)
    X = (U * np.maximum(lam, 1.0)) @ U.T
    out = X * np.outer(f, f)
    return (out + out.T) / 2


def _design(S: np.ndarray, A: np.ndarray, offset: bool) -> np.ndarray:
    cols = [S, A] + ([np.ones((len(S), 1))] if offset else [])
    return np.hstack(cols)


@numba.njit(cache=True)
def _packed_grams(Z, w, ia, ib):
    """``M[k, p] = sum_t w[t, k] Z[t, ia[p]] Z[t, ib[p]]``: (K, P), one pass over the steps for every node."""
    N = Z.shape[0]
    K = w.shape[1]
    P = ia.shape[0]
    M = np.zeros((K, P))
    zz = np.empty(P)
    for t in range(N):
        for p in range(P):
            zz[p] = Z[t, ia[p]] * Z[t, ib[p]]
        for k in range(K):
            wk = w[t, k]
            if wk != 0.0:
                for p in range(P):
                    M[k, p] += wk * zz[p]
    return M


def _grams(Z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``M[k] = Z^T diag(w[:, k]) Z``: the weighted Gram matrix of ``Z (N, q)`` per column of ``w (N, K)``,
    (K, q, q)."""
    q = Z.shape[1]
    ia, ib = np.triu_indices(q)
    Mp = _packed_grams(np.ascontiguousarray(Z, float), np.ascontiguousarray(w, float), ia, ib)
    M = np.empty((w.shape[1], q, q))
    M[:, ia, ib] = Mp
    M[:, ib, ia] = Mp
    return M


def _penalised_gram(M: np.ndarray, reg: np.ndarray, lam: float, n_pen: int) -> np.ndarray:
    """The regressors ``reg``'s block of the Gram matrix ``M``, with ``lam`` added to the first ``n_pen``
    diagonal entries (the penalised ones; the rest are intercepts): a new array."""
    G = M[np.ix_(reg, reg)]
    G[np.arange(n_pen), np.arange(n_pen)] += lam
    return G


def _ridge_from_gram(M: np.ndarray, reg: np.ndarray, tgt: np.ndarray, weight: float, lam: float,
                     n_pen: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted ridge regression from the Gram matrix ``M (q, q)`` of [regressors, targets] (weights summing
    to ``weight``): the targets ``tgt`` on the (standardised) regressors ``reg (p,)``, the first ``n_pen``
    of them penalised, the rest (intercepts) free. Maximises
    sum_t w_t log N(y_t; C^T x_t, Sigma) - lam/2 tr(Sigma^-1 C_pen^T C_pen) over C and Sigma.

    Returns ``C (p, len(tgt))`` and the unconstrained optimum of Sigma, (weighted residual scatter +
    lam C_pen^T C_pen) / weight = (Y^T W Y - C^T X^T W Y) / weight (as G C = X^T W Y, G = X^T W X + lam).
    """
    G = _penalised_gram(M, reg, lam, n_pen)
    b = M[np.ix_(reg, tgt)]
    C = np.linalg.solve(G, b)
    Sig = (M[np.ix_(tgt, tgt)] - b.T @ C) / weight
    return C, (Sig + Sig.T) / 2


def _raw_inverse_gram(M: np.ndarray, reg: np.ndarray, lam: float, n_pen: int, sc: np.ndarray) -> np.ndarray:
    """(G + lam I_pen)^-1 of the standardised regressors ``reg`` of the Gram matrix ``M``, rescaled to the raw
    regressors (divided by ``sc (p,)``, their scales, on both sides): :attr:`Dynamics.V`."""
    V = np.linalg.inv(_penalised_gram(M, reg, lam, n_pen)) / np.outer(sc, sc)
    return (V + V.T) / 2


def demo_constants(demos_states) -> np.ndarray:
    """State channels constant within every demo but not across them, ``(n,)`` bool, from each demo's
    ``states (T, n)``: a demo's context, such as the colour of the block it sorts (docs/choices.md 40).
    A node's regression on such a channel can only fit per-demo offsets (with a few demos, any of them) and
    extrapolates to a demo whose value none of its segments had; :func:`fit_dynamics_nodes` and
    :func:`fit_policy` leave them out of the regressors (``constants``)."""
    states = [np.asarray(s, float) for s in demos_states]
    if not states:
        return np.zeros(0, bool)
    within = np.all([np.ptp(s, axis=0) == 0 for s in states], axis=0)
    return within & (np.ptp(np.vstack(states), axis=0) > 0)


def _state_regressors(n: int, constants: np.ndarray | None) -> np.ndarray:
    """Indices of the state channels a node regresses on: all but the ``constants (n,)``."""
    return np.arange(n) if constants is None else np.flatnonzero(~np.asarray(constants, bool))


def fit_dynamics_nodes(
    S: np.ndarray, A: np.ndarray, S1: np.ndarray, w: np.ndarray, *, floor: np.ndarray, ridge: float,
    offset: bool, col_scale: np.ndarray | None = None, ref_weight: np.ndarray | None = None,
    action_floor: np.ndarray | None = None, constants: np.ndarray | None = None,
) -> tuple[list[Dynamics | None], list[Policy | None]]:
    """:func:`fit_dynamics` for every column of the weights ``w (N, K)`` (``ref_weight (K,)``), and, given
    ``action_floor (m,)``, :func:`fit_policy` with the same weights and ridges (else the policies are None).

    All from one standardised design Z = [s_t, a_t, 1, s_{t+1} - s_t] (regressors divided by ``col_scale``):
    one weighted Gram matrix Z^T diag(w_k) Z per node holds every regression's normal equations and
    residual scatter. ``constants (n,)`` bool: state channels left out of the regressors (their
    coefficients 0, :func:`demo_constants`). Returns (dynamics, policies), lists of K.
    """
    n, m = S.shape[1], A.shape[1]
    if col_scale is None:
        col_scale = regressor_scale(S, A, offset)
    cs = np.asarray(col_scale, float)[: n + m]
    Z = np.hstack([S / cs[:n], A / cs[n:], np.ones((len(S), 1)), S1 - S])
    w = np.asarray(w, float)
    M = _grams(Z, w)
    weights = w.sum(axis=0)
    lams = ridge * (weights if ref_weight is None else np.asarray(ref_weight, float))
    inc = np.arange(n + m + 1, 2 * n + m + 1)  # the increments' columns
    keep = _state_regressors(n, constants)
    reg_dyn = np.r_[keep, np.arange(n, n + m + 1 if offset else n + m)]
    n_pen = len(keep) + m  # the offset, last, is not penalised
    q = n + m + int(offset)
    sc = np.r_[cs, 1.0][reg_dyn]
    dyns: list[Dynamics | None] = []
    pols: list[Policy | None] = []
    for k in range(w.shape[1]):
        W, lam = float(weights[k]), float(lams[k])
        if W < len(reg_dyn) + 1:
            dyns.append(None)
        else:
            C, Sig = _ridge_from_gram(M[k], reg_dyn, inc, W, lam, n_pen)
            coef = np.zeros((q, n))
            coef[reg_dyn] = C / sc[:, None]
            V = np.zeros((q, q))
            V[np.ix_(reg_dyn, reg_dyn)] = _raw_inverse_gram(M[k], reg_dyn, lam, n_pen, sc)
            dyns.append(Dynamics(np.eye(n) + coef[:n].T, coef[n:n + m].T, floor_covariance(Sig, floor),
                                 coef[-1] if offset else None, V))
        if action_floor is None or W < n + 2 or m == 0:
            pols.append(None)
        else:
            pols.append(_policy_from_gram(M[k], n, m, cs, W, lam, action_floor, keep))
    return dyns, pols


def fit_dynamics(
    S: np.ndarray, A: np.ndarray, S1: np.ndarray, w: np.ndarray, *, floor: np.ndarray, ridge: float,
    offset: bool, col_scale: np.ndarray | None = None, ref_weight: float | None = None,
    constants: np.ndarray | None = None,
) -> Dynamics | None:
    """Penalised weighted least squares of ``S1 (N, n)`` on ``S (N, n)``, ``A (N, m)`` with weights ``w (N,)``.

    Maximises sum_t w_t log N(s'_t; A s_t + B a_t (+ c), Sigma) - :func:`ridge_penalty` over the
    coefficients and then Sigma >= diag(floor): the ridge ``lam = ridge × ref_weight`` (default
    ``sum(w)``, the node's weight; EM fixes it at the start of a run) acts on the standardised,
    non-offset coefficients of the increment regression (``col_scale`` standardises the regressors;
    default their unweighted std) in the Sigma^-1 metric, so the coefficients are a plain ridge solution
    and Sigma = (weighted residual scatter + lam K) / sum(w), K = C_std^T C_std. Returns None when the
    weights carry less than one effective sample per regressor (the caller keeps the old dynamics).
    """
    dyns, _ = fit_dynamics_nodes(S, A, S1, np.asarray(w, float)[:, None], floor=floor, ridge=ridge,
                                 offset=offset, col_scale=col_scale, constants=constants,
                                 ref_weight=None if ref_weight is None else np.array([ref_weight], float))
    return dyns[0]


def fit_policy(
    S: np.ndarray, A: np.ndarray, w: np.ndarray, *, floor: np.ndarray, ridge: float,
    col_scale: np.ndarray | None = None, ref_weight: float | None = None, constants: np.ndarray | None = None,
) -> Policy | None:
    """Linear-Gaussian policy a = K s + k + noise: the same penalised weighted least squares as
    :func:`fit_dynamics` (ridge ``ridge × ref_weight`` on the standardised K in the Sigma^-1 metric, k
    free, Sigma >= diag(floor (m,))), regressing ``A (N, m)`` on ``S (N, n)`` but the ``constants`` with
    weights ``w (N,)``.
    ``col_scale``: the states' std (n,) (default: their unweighted std), or the regressors' (n+m(+1),),
    whose action part then standardises the target too (the same result up to rounding). None when the
    weights carry less than one effective sample per regressor, or there are no actions.
    """
    n, m = S.shape[1], A.shape[1]
    W = float(np.sum(w))
    if W < n + 2 or m == 0:
        return None
    if col_scale is None:
        col_scale = regressor_scale(S, S[:, :0], False)
    lam = ridge * (W if ref_weight is None else ref_weight)
    cs = np.asarray(col_scale, float)
    cs = cs[: n + m] if len(cs) >= n + m else np.r_[cs[:n], np.ones(m)]
    M = _grams(np.hstack([S / cs[:n], A / cs[n:], np.ones((len(S), 1))]), np.asarray(w, float)[:, None])[0]
    return _policy_from_gram(M, n, m, cs, W, lam, floor, _state_regressors(n, constants))


def _policy_from_gram(M: np.ndarray, n: int, m: int, cs: np.ndarray, weight: float, lam: float,
                      floor: np.ndarray, keep: np.ndarray) -> Policy:
    """The policy from the Gram matrix ``M`` of [s / cs_s, a / cs_a, 1, ...] (``cs (n+m,)``): a / cs_a
    regressed on [s_keep / cs_s, 1] (``keep``: the state channels regressed on), then back to a's units (the
    ridge in the Sigma^-1 metric does not depend on the target's scale)."""
    C, Sig = _ridge_from_gram(M, np.r_[keep, n + m], np.arange(n, n + m), weight, lam, len(keep))
    coef = np.zeros((n + 1, m))
    coef[np.r_[keep, n]] = C / np.r_[cs[keep], 1.0][:, None] * cs[n:]
    return Policy(coef[:n].T, coef[n], floor_covariance(Sig * np.outer(cs[n:], cs[n:]), floor))


def binary_channels(A: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: the action channels of ``A (N, m)`` that only ever take 0 or 1 (a gripper command)."""
    return np.all((A == 0.0) | (A == 1.0), axis=0)


PACE_QUANTILE = 0.9
"""Which quantile of the steps' speed :func:`pace` reads: a demonstrator's fast strokes (the median falls in
the slow starts, stops and pauses, which vary between demos of one demonstrator)."""


def pace(A: np.ndarray) -> float:
    """How fast ``A (N, m)`` moves: the :data:`PACE_QUANTILE` quantile over the steps of the norm of the
    non-binary action channels (:func:`binary_channels`: commands such as a gripper's are not movement),
    in action units; 0 without such a channel."""
    move = ~binary_channels(A)
    if not move.any() or not len(A):
        return 0.0
    return float(np.quantile(np.linalg.norm(A[:, move], axis=1), PACE_QUANTILE))


def pace_span(actions) -> tuple[float, float]:
    """(slowest, fastest) :func:`pace` of the demos' actions ``(T_d, m)`` (each without its last step)."""
    paces = [pace(np.asarray(a, float)) for a in actions]
    return float(min(paces)), float(max(paces))


def pace_factor(A: np.ndarray, span: tuple[float, float] | None) -> float:
    """How much faster than the demos of ``span`` (:func:`pace_span`) a demo with actions ``A (N, m)`` moves:
    1 within the span (the paces a model's demos already vary by), else its :func:`pace` over the nearer end
    of the span; 1 without a span or with a span that does not move."""
    if span is None or span[0] <= 0:
        return 1.0
    p = pace(A)
    return p / span[0] if p < span[0] else p / span[1] if p > span[1] else 1.0


def paced(pol: Policy, factor: float, move: np.ndarray) -> Policy:
    """``pol`` for a demonstrator ``factor`` times as fast: the mean of the ``move (m,)`` channels scaled,
    a -> N(D (K s + k), Sigma) with D = diag(factor on ``move``, 1 elsewhere); Sigma unchanged."""
    f = np.where(move, float(factor), 1.0)
    return Policy(pol.K * f[:, None], pol.k * f, pol.Sigma)


ENTER_LEVEL = 0.05
"""Significance level at which :func:`goal_regression` lets a context column enter (Bonferroni-corrected for
the columns it chose among, and, for a column the goal does not track, for the model's goal regressions): the
conventional 5%."""


def _rss(Z: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Least squares of ``y (N,)`` on ``Z (N, p)``: (residual sum of squares, coefficients (p,))."""
    coef = np.linalg.lstsq(Z, y, rcond=None)[0]
    r = y - Z @ coef
    return float(r @ r), coef


def goal_regression(X: np.ndarray, y: np.ndarray, family: int = 1) -> tuple[np.ndarray, float]:
    """Where a segment ends, ``y (N,)`` (one row per segment), as an affine function of the context ``X (N, c)``
    at its start: forward stepwise selection from the constant. The column that most lowers the residual sum of
    squares enters while its partial F test (1 and N - p residual degrees of freedom, p the coefficients with
    it) is significant after a Bonferroni correction for the columns it was chosen among, with at least 2
    residual degrees of freedom (a variance estimated from one residual has no precision: its 90% interval
    spans a factor of ~1000, from two ~60). The level is :data:`ENTER_LEVEL` for a column the end *tracks*
    (its coefficient consistent with 1 by a two-sided 5% t test: the segment ends where that channel is, a
    gripper at a block's x), and :data:`ENTER_LEVEL` / ``family`` for any other, ``family`` the number of goal
    regressions of the model (docs/choices.md 30): a model executes every goal, and one chance column in any of
    them sends the gripper beside a bin (rollout rounds 14 and 16: a shade of red entered with 5 segments at
    Bonferroni p 0.026 and 0.042, coefficients -1.4 and -0.28). A handful of segments cannot fit many
    columns: with 4 segments the leave-one-segment-out criterion used before let the red channel (which
    varies by +-0.05 within red blocks) enter a grasp's goal next to the block's x, its left-out error 7
    times lower by chance, so the gripper stopped up to 5 cm beside red blocks of other shades and sorted
    nothing (node modification, right model: 5 of 20 dev episodes). Returns ``(coef (c,), intercept)``."""
    from scipy.stats import f as f_dist  # here: scipy.stats costs ~0.3 s at import, and only init needs it
    from scipy.stats import t as t_dist

    N, c = X.shape

    def design(cols: list[int]) -> np.ndarray:
        return np.hstack([X[:, cols], np.ones((N, 1))])

    chosen: list[int] = []
    rss, coef = _rss(design([]), y)
    while len(chosen) + 4 <= N:
        trials = [(_rss(design(chosen + [j]), y), j) for j in range(c) if j not in chosen]
        if not trials:
            break
        (rss1, cf), j = min(trials, key=lambda t: t[0][0])
        dof = N - len(chosen) - 2
        gain = rss - rss1
        if not gain > 1e-12 * max(rss, float(y @ y), 1e-300):
            break
        p = 0.0 if rss1 <= 0 else float(f_dist.sf(gain / (rss1 / dof), 1, dof))
        Z = design(chosen + [j])
        se = np.sqrt(rss1 / dof * np.linalg.pinv(Z.T @ Z)[len(chosen), len(chosen)])
        tracks = abs(cf[len(chosen)] - 1.0) <= se * t_dist.ppf(0.975, dof)
        if p * len(trials) * (1 if tracks else family) >= ENTER_LEVEL:
            break
        rss, coef = rss1, cf
        chosen.append(j)
    out = np.zeros(c)
    out[chosen] = coef[:-1]
    return out, float(coef[-1])


def fit_goal_policy(
    S: np.ndarray, A: np.ndarray, w: np.ndarray, w_gain: np.ndarray, starts: np.ndarray, ends: np.ndarray,
    dyn: Dynamics, moves: np.ndarray, *, floor: np.ndarray, ridge: float, col_scale: np.ndarray | None = None,
    family: int = 1, constants: np.ndarray | None = None,
) -> Policy | None:
    """A policy a = K s + k that drives the state towards the end of the node's segments (docs/choices.md 19).

    ``w (N,)`` the node's step weights, ``w_gain (N,)`` the steps the gains are fitted on (the segments'
    decelerating part: from each segment's fastest step on); ``starts, ends (N_seg, n)`` each segment's
    first and last state; ``dyn`` the node's dynamics; ``moves (n, m)``: how far a unit of each action
    moves each state channel, in that channel's noise stds, in every phase (the minimum over the model's
    nodes: a gripper moves in every phase, a block only while held).

    1. An action channel j *acts* when a typical action of it (its std) moves some state channel by more
       than one noise std (``moves``); its target channel i(j) is the one it moves most. The node's
       *context* is the state channels none of its actions moves under ``dyn`` (a block on the table while
       reaching for it; its colour).
    2. Where a target channel ends is regressed on the context at the segment's start
       (:func:`goal_regression`, forward selection by partial F tests, one of ``family`` goal regressions of
       the model): the goal g_i(s).
    3. An acting channel is a proportional controller, a_j = gamma_j (g_i(s) - s_i) / B_ij (i = i(j)),
       gamma_j fitted through the origin on ``w_gain``: its closed loop stops where the target channel
       reaches the goal. A binary (0/1) channel, a command such as a gripper's, is the node's mean command
       (the executor thresholds it: the command the node holds; it changes with the phase, as a linear
       function of the state extrapolates it anywhere); other channels are the plain :func:`fit_policy` rows.

    Sigma: the weighted residual covariance, floored. None when :func:`fit_policy` is None (its ``constants``
    as there).
    """
    base = fit_policy(S, A, w, floor=floor, ridge=ridge, col_scale=col_scale, constants=constants)
    if base is None:
        return None
    n = S.shape[1]
    on = w > 0
    astd = A[on].std(axis=0)
    ctx = np.flatnonzero((action_effect(dyn) * astd).max(axis=1) <= 1.0)
    K, k = base.K.copy(), base.k.copy()
    binary = binary_channels(A[on])
    K[binary], k[binary] = 0.0, (w[on] @ A[on][:, binary]) / float(w[on].sum())
    for j in np.flatnonzero(moves.max(axis=0) * astd > 1.0):
        i = int(np.argmax(moves[:, j]))
        Gi = np.zeros(n)
        Gi[ctx], g0 = goal_regression(starts[:, ctx], ends[:, i], family)
        Gi[i] -= 1.0                                               # g_i(s) - s_i = Gi s + g0
        u = (S @ Gi + g0) / dyn.B[i, j]                            # the action that closes the gap in one step
        den = float(np.sum(w_gain * u * u))
        if den <= 0:
            continue
        gamma = float(np.sum(w_gain * A[:, j] * u)) / den
        K[j], k[j] = gamma * Gi / dyn.B[i, j], gamma * g0 / dyn.B[i, j]
    Res = A - S @ K.T - k
    Sig = (Res * w[:, None]).T @ Res / float(w.sum())
    return Policy(K, k, floor_covariance(Sig, floor))


def log_vmf(kappa: np.ndarray, cos: np.ndarray, d: int) -> np.ndarray:
    """log von Mises-Fisher density on the unit sphere S^(d-1) (d >= 2) at cosine ``cos`` to the mean
    direction, concentration ``kappa`` >= 0 (elementwise): kappa cos + log C_d(kappa), C_d = kappa^(d/2-1) /
    ((2 pi)^(d/2) I_(d/2-1)(kappa)); at kappa -> 0 the uniform density, 1 / |S^(d-1)|."""
    from scipy.special import gammaln, ive
    kappa, cos = np.broadcast_arrays(np.asarray(kappa, float), np.asarray(cos, float))
    nu = d / 2 - 1
    k = np.maximum(kappa, 1e-300)
    with np.errstate(divide="ignore"):
        out = kappa * (cos - 1.0) + nu * np.log(k) - (d / 2) * LOG_2PI - np.log(ive(nu, k))
    uniform = -(math.log(2.0) + (d / 2) * math.log(math.pi) - float(gammaln(d / 2)))
    return np.where(kappa < 1e-8, uniform, out)


def heading_terms(h: Heading, S: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(r2 (N,), cos (N,))``: each step's squared speed |a_t[channels]|^2 and the cosine between a_t[channels]
    and the heading's direction K s_t + k (both 0 where either vector is 0)."""
    a = np.asarray(A, float)[:, list(h.channels)]
    u = np.asarray(S, float) @ h.K.T + h.k
    r2 = np.einsum("ij,ij->i", a, a)
    nu = np.sqrt(np.einsum("ij,ij->i", u, u))
    ok = (r2 > 0) & (nu > 0)
    cos = np.zeros(len(a))
    cos[ok] = np.einsum("ij,ij->i", a[ok], u[ok]) / (np.sqrt(r2[ok]) * nu[ok])
    return np.where(ok, r2, 0.0), np.clip(cos, -1.0, 1.0)


def fit_heading(pol: Policy, S: np.ndarray, A: np.ndarray, w: np.ndarray) -> Heading | None:
    """The heading of a controller ``pol`` (docs/choices.md 38): its rows of the non-binary action channels
    (of the weighted steps), and the spread s2 maximising sum_t w_t log vMF(cos_t; r2_t / s2) over the steps
    ``S (N, n)``, ``A (N, m)``, ``w (N,)`` (a bounded 1-D search in log s2). None with fewer than 2 such
    channels or no weighted step that moves."""
    from scipy.optimize import minimize_scalar
    w = np.asarray(w, float)
    on = w > 0
    if not on.any():
        return None
    J = np.flatnonzero(~binary_channels(A[on]))
    if J.size < 2:
        return None
    h = Heading(tuple(int(j) for j in J), pol.K[J].copy(), pol.k[J].copy(), 1.0)
    r2, cos = heading_terms(h, S[on], A[on])
    use = r2 > 0
    if not use.any():
        return None
    r2, cos, wu = r2[use], cos[use], w[on][use]
    ref = float(np.median(r2))
    res = minimize_scalar(lambda x: -float(wu @ log_vmf(r2 / (ref * math.exp(x)), cos, J.size)),
                          bounds=(-20.0, 20.0), method="bounded", options={"xatol": 1e-6})
    return Heading(h.channels, h.K, h.k, ref * math.exp(float(res.x)))


def log_heading(headings: list[Heading | None], S: np.ndarray, A: np.ndarray, pace: float = 1.0) -> np.ndarray:
    """log vMF of each step's moving-action direction under each node's heading, ``(N, kappa)``, with
    concentration |a|^2 / (pace^2 s2): a demo moving ``pace`` times as fast as the model's training demos
    (:func:`pace_factor`, docs/choices.md 32) is as sure of its direction as they were at their speed, not
    pace^2 times surer. A node without a heading gets the uniform density over the other nodes' channels'
    directions (every node's, when none has a heading: a constant that leaves every comparison as it was)."""
    out = np.zeros((len(S), len(headings)))
    known = [h for h in headings if h is not None]
    d = len(known[0].channels) if known else 2
    for i, h in enumerate(headings):
        if h is None:
            out[:, i] = log_vmf(0.0, 0.0, d)
        else:
            r2, cos = heading_terms(h, S, A)
            out[:, i] = log_vmf(r2 / (pace * pace * h.spread), cos, len(h.channels))
    return out


def move_norm(dyn: Dynamics, a: np.ndarray) -> np.ndarray:
    """How far actions ``a (..., m)`` move the state under ``dyn``, in its noise metric: sqrt((B a)^T
    Sigma^-1 (B a)), ``(...)``."""
    move = np.asarray(a, float) @ dyn.B.T
    return np.sqrt(np.einsum("...i,...i->...", move, np.linalg.solve(dyn.Sigma, move[..., None])[..., 0]))


def action_effect(dyn: Dynamics) -> np.ndarray:
    """How far a unit of each action moves each state channel under ``dyn``, in that channel's noise stds:
    ``|B_ij| / sqrt(Sigma_ii)``, (n, m)."""
    return np.abs(dyn.B) / np.sqrt(np.diag(dyn.Sigma))[:, None]


def ridge_penalty(dyn: Dynamics, col_scale: np.ndarray, lam: float) -> float:
    """lam/2 tr(Sigma^-1 C_std^T C_std), C_std = [(A - I)^T; B^T] scaled by the regressors' std."""
    if lam == 0:
        return 0.0
    n, m = dyn.B.shape
    C = np.vstack([(dyn.A - np.eye(n)).T, dyn.B.T]) * col_scale[: n + m, None]
    return float(0.5 * lam * np.trace(np.linalg.solve(dyn.Sigma, C.T @ C)))


def policy_ridge_penalty(pol: Policy, col_scale: np.ndarray, lam: float) -> float:
    """lam/2 tr(Sigma^-1 K_std^T K_std), K_std = K^T scaled by the states' std ``col_scale[:n]``."""
    if lam == 0:
        return 0.0
    n = pol.K.shape[1]
    C = pol.K.T * col_scale[:n, None]
    return float(0.5 * lam * np.trace(np.linalg.solve(pol.Sigma, C.T @ C)))


def regressor_scale(S: np.ndarray, A: np.ndarray, offset: bool) -> np.ndarray:
    return column_scale(_design(S, A, offset))[1]


ROW_BLOCK = 8192  # rows per product in log_normals: bounds the whitened (rows, K q) block's memory


def log_normals(D: np.ndarray, maps: np.ndarray, Sigmas: np.ndarray) -> np.ndarray:
    """log N(R_i d_t; 0, Sigma_i) for every row ``d_t`` of ``D (N, p)`` and every i: (N, K).

    ``maps (K, q, p)``: the linear maps R_i giving each density's residual from a row; ``Sigmas (K, q, q)``.
    All densities in one product: with L_i the Cholesky factor of Sigma_i, the whitened residual
    z_ti = (L_i^-1 R_i) d_t is a block of row t of D @ M, M (p, K q) stacking the (L_i^-1 R_i)^T, and
    log N = -|z_ti|^2 / 2 - log det L_i - q/2 log 2 pi. Raises LinAlgError when a Sigma_i is not positive
    definite.
    """
    N, K, q = D.shape[0], maps.shape[0], maps.shape[1]
    if K == 0 or q == 0:
        return np.zeros((N, K))
    L = np.linalg.cholesky(Sigmas)
    M = (np.linalg.inv(L) @ maps).transpose(2, 0, 1).reshape(D.shape[1], K * q)
    const = -0.5 * q * LOG_2PI - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    out = np.empty((N, K))
    for a in range(0, N, ROW_BLOCK):
        Z = (D[a:a + ROW_BLOCK] @ M).reshape(-1, K, q)
        out[a:a + ROW_BLOCK] = const - 0.5 * np.einsum("tkr,tkr->tk", Z, Z)
    return out


def log_emission(dyns: list[Dynamics], S: np.ndarray, A: np.ndarray, S1: np.ndarray) -> np.ndarray:
    """log N(s_{t+1}; A_i s_t + B_i a_t (+ c_i), Sigma_i) for every step and node: (N, kappa).

    The residual is formed from the increment, s_{t+1} - s_t - (A_i - I) s_t - B_i a_t - c_i (rows
    [s_{t+1} - s_t, s_t, a_t, 1] of :func:`log_normals`): with A_i near I, as fitted, states far from 0
    with a tight Sigma lose far fewer digits than to s_{t+1} - A_i s_t (tests/test_emission.py: 30-40x
    closer to extended precision than per-node triangular solves of s_{t+1} - A_i s_t).
    """
    (N, n), K = S.shape, len(dyns)
    D = np.hstack([S1 - S, S, A, np.ones((N, 1))])
    eye = np.eye(n)
    maps = [np.hstack([eye, eye - d.A, -d.B, -(d.c if d.c is not None else np.zeros(n))[:, None]]) for d in dyns]
    return log_normals(D, np.array(maps).reshape(K, n, D.shape[1]), np.array([d.Sigma for d in dyns]).reshape(K, n, n))


def log_policy(pols: list[Policy], S: np.ndarray, A: np.ndarray) -> np.ndarray:
    """log N(a_t; K_i s_t + k_i, Sigma_i) for every step and node: (N, kappa) (rows [a_t, s_t, 1] of
    :func:`log_normals`)."""
    (N, m), K = A.shape, len(pols)
    D = np.hstack([A, S, np.ones((N, 1))])
    maps = [np.hstack([np.eye(m), -p.K, -p.k[:, None]]) for p in pols]
    return log_normals(D, np.array(maps).reshape(K, m, D.shape[1]), np.array([p.Sigma for p in pols]).reshape(K, m, m))
