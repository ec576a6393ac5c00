"""Linear-Gaussian dynamics and policies, fitted by weighted least squares.

Dynamics: s_{t+1} ~ N(A s_t + B a_t (+ c), Sigma). The fit regresses the increment s_{t+1} - s_t on
the standardised regressors [s_t, a_t (, 1)] with a small ridge (so A is shrunk towards the identity),
and Sigma is the weighted residual covariance constrained to Sigma >= diag(floor): the constrained
maximum-likelihood estimate (eigenvalues of the floor-whitened covariance clipped at 1). The floor is
a fraction of each state dimension's one-step-increment variance, so a change of units changes no
decision and constant channels cannot make Sigma singular.
"""

from __future__ import annotations

import numpy as np

from itmcd_cli.model.task import Dynamics, Policy

LOG_2PI = float(np.log(2 * np.pi))


def increment_floor(steps: list[tuple[np.ndarray, np.ndarray, np.ndarray]], fraction: float) -> np.ndarray:
    """``fraction`` × per-dimension variance of s_{t+1} - s_t over all steps; shape (n,).

    A dimension that never changes falls back to its variance, then to 1 (any positive value is
    equivalent there: all models see the same constant).
    """
    d = np.vstack([s1 - s for s, _, s1 in steps])
    v = d.var(axis=0)
    allv = np.vstack([s for s, _, _ in steps]).var(axis=0)
    v = np.where(v > 0, v, np.where(allv > 0, allv, 1.0))
    return fraction * v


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


def fit_dynamics(
    S: np.ndarray, A: np.ndarray, S1: np.ndarray, w: np.ndarray, *, floor: np.ndarray, ridge: float,
    offset: bool, col_scale: np.ndarray | None = None, ref_weight: float | None = None,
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
    n, m = S.shape[1], A.shape[1]
    X = _design(S, A, offset)
    p = X.shape[1]
    W = float(w.sum())
    if W < p + 1:
        return None
    if col_scale is None:
        col_scale = regressor_scale(S, A, offset)
    lam = ridge * (W if ref_weight is None else ref_weight)
    Xs = X / col_scale
    Y = S1 - S
    G = (Xs * w[:, None]).T @ Xs
    reg = np.full(p, lam)
    if offset:
        reg[-1] = 0.0
    G[np.diag_indices(p)] += reg
    coef_std = np.linalg.solve(G, (Xs * w[:, None]).T @ Y)  # (p, n)
    coef = coef_std / col_scale[:, None]
    R = Y - X @ coef
    K = coef_std[: n + m].T @ coef_std[: n + m]
    Sig = ((R * w[:, None]).T @ R + lam * K) / W
    return Dynamics(np.eye(n) + coef[:n].T, coef[n:n + m].T, floor_covariance(Sig, floor),
                    coef[-1] if offset else None)


def ridge_penalty(dyn: Dynamics, col_scale: np.ndarray, lam: float) -> float:
    """lam/2 tr(Sigma^-1 C_std^T C_std), C_std = [(A - I)^T; B^T] scaled by the regressors' std."""
    if lam == 0:
        return 0.0
    n, m = dyn.B.shape
    C = np.vstack([(dyn.A - np.eye(n)).T, dyn.B.T]) * col_scale[: n + m, None]
    return float(0.5 * lam * np.trace(np.linalg.solve(dyn.Sigma, C.T @ C)))


def regressor_scale(S: np.ndarray, A: np.ndarray, offset: bool) -> np.ndarray:
    X = _design(S, A, offset)
    sc = X.std(axis=0)
    return np.where(sc > 0, sc, 1.0)


def log_emission(dyns: list[Dynamics], S: np.ndarray, A: np.ndarray, S1: np.ndarray) -> np.ndarray:
    """log N(s_{t+1}; A_i s_t + B_i a_t (+ c_i), Sigma_i) for every step and node: (N, kappa)."""
    N, n = S.shape
    out = np.empty((N, len(dyns)))
    for i, dyn in enumerate(dyns):
        L = np.linalg.cholesky(dyn.Sigma)
        R = S1 - dyn.mean(S, A)
        Z = np.linalg.solve(L, R.T)
        out[:, i] = -0.5 * (np.sum(Z * Z, axis=0) + n * LOG_2PI) - np.sum(np.log(np.diag(L)))
    return out


def fit_policy(S: np.ndarray, A: np.ndarray, w: np.ndarray, *, ridge: float = 1e-3) -> Policy | None:
    """Linear-Gaussian policy a = K s + k + noise by weighted ridge regression (standardised s).

    S : (N, n), A : (N, m), w : (N,). None when there is too little weight.
    """
    n, m = S.shape[1], A.shape[1]
    W = float(w.sum())
    if W < 2 or m == 0:
        return None
    mu = (w @ S) / W
    sc = np.sqrt((w @ (S - mu) ** 2) / W)
    sc = np.where(sc > 0, sc, 1.0)
    X = np.hstack([(S - mu) / sc, np.ones((len(S), 1))])
    G = (X * w[:, None]).T @ X
    G[np.arange(n), np.arange(n)] += ridge * W
    coef = np.linalg.solve(G, (X * w[:, None]).T @ A)  # (n+1, m)
    K = (coef[:n] / sc[:, None]).T
    k = coef[n] - K @ mu
    R = A - S @ K.T - k
    Sig = (R * w[:, None]).T @ R / W
    Sig = (Sig + Sig.T) / 2 + 1e-9 * np.eye(m) * max(1e-12, float(np.trace(Sig)) / m)
    return Policy(K, k, Sig)
