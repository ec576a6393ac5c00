"""The log-emission (one stacked product for all nodes) against per-node densities and extended precision."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from itmcd_cli.model import dynamics
from itmcd_cli.model.task import Dynamics, Policy


def _spd(rng, n: int, scale: float = 1.0, cond: float = 10.0) -> np.ndarray:
    U = np.linalg.qr(rng.normal(size=(n, n)))[0]
    return (U * (scale * np.logspace(0, -np.log10(cond), n))) @ U.T


def _dyns(rng, k: int, n: int, m: int, offset: bool, **spd) -> list[Dynamics]:
    return [Dynamics(np.eye(n) + 0.05 * rng.normal(size=(n, n)), rng.normal(size=(n, m)), _spd(rng, n, **spd),
                     rng.normal(size=n) if offset else None) for _ in range(k)]


def _steps(rng, N: int, n: int, m: int, loc: float = 0.0):
    s = loc + np.cumsum(rng.normal(scale=0.1, size=(N + 1, n)), axis=0)
    return s[:-1], rng.normal(size=(N, m)), s[1:]


@pytest.mark.parametrize("offset", [False, True])
@pytest.mark.parametrize("N", [1, 3, 2 * dynamics.ROW_BLOCK + 5])  # one row, a few, several row blocks
def test_log_emission_equals_per_node_densities(offset, N):
    rng = np.random.default_rng(N + offset)
    n, m, k = 5, 2, 4
    dyns = _dyns(rng, k, n, m, offset, scale=0.01, cond=1e3)
    S, A, S1 = _steps(rng, N, n, m)
    got = dynamics.log_emission(dyns, S, A, S1)
    ref = np.column_stack([np.atleast_1d(multivariate_normal(np.zeros(n), d.Sigma).logpdf(S1 - d.mean(S, A)))
                           for d in dyns])
    assert got.shape == (N, k)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_log_policy_equals_per_node_densities():
    rng = np.random.default_rng(3)
    n, m, k, N = 4, 3, 5, 500
    pols = [Policy(rng.normal(size=(m, n)), rng.normal(size=m), _spd(rng, m, cond=100.0)) for _ in range(k)]
    S, A, _ = _steps(rng, N, n, m)
    got = dynamics.log_policy(pols, S, A)
    ref = np.column_stack([multivariate_normal(p.k, p.Sigma).logpdf(A - S @ p.K.T) for p in pols])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_no_actions_and_no_nodes():
    rng = np.random.default_rng(4)
    S, A, S1 = _steps(rng, 7, 3, 0)
    pols = [Policy(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 0)))] * 2
    assert np.array_equal(dynamics.log_policy(pols, S, A), np.zeros((7, 2)))
    assert dynamics.log_emission([], S, A, S1).shape == (7, 0)
    assert dynamics.log_emission(_dyns(rng, 2, 3, 0, False), S, A, S1).shape == (7, 2)


def test_not_positive_definite_raises():
    rng = np.random.default_rng(5)
    d = _dyns(rng, 2, 3, 1, False)
    bad = Dynamics(d[1].A, d[1].B, -np.eye(3))
    with pytest.raises(np.linalg.LinAlgError):
        dynamics.log_emission([d[0], bad], *_steps(rng, 4, 3, 1))


def _reference(dyn: Dynamics, S, A, S1) -> np.ndarray:
    """log N in extended precision (np.longdouble: a 64-bit mantissa on x86) from the same float64 inputs."""
    ld = np.longdouble
    Sig = dyn.Sigma.astype(ld)
    n = len(Sig)
    L = np.zeros_like(Sig)
    for j in range(n):
        L[j, j] = np.sqrt(Sig[j, j] - (L[j, :j] ** 2).sum())
        for i in range(j + 1, n):
            L[i, j] = (Sig[i, j] - (L[i, :j] * L[j, :j]).sum()) / L[j, j]
    R = S1.astype(ld) - S.astype(ld) @ dyn.A.astype(ld).T - A.astype(ld) @ dyn.B.astype(ld).T
    Z = np.zeros_like(R)
    for j in range(n):
        Z[:, j] = (R[:, j] - Z[:, :j] @ L[j, :j]) / L[j, j]
    return -0.5 * ((Z * Z).sum(axis=1) + n * np.log(2 * ld(np.pi))) - np.log(np.diag(L)).sum()


def _per_node(dyn: Dynamics, S, A, S1) -> np.ndarray:
    """The previous formula: the residual s' - A s - B a, then a triangular solve with Sigma's Cholesky factor."""
    L = np.linalg.cholesky(dyn.Sigma)
    Z = np.linalg.solve(L, (S1 - dyn.mean(S, A)).T)
    return -0.5 * (np.sum(Z * Z, axis=0) + len(L) * np.log(2 * np.pi)) - np.sum(np.log(np.diag(L)))


@pytest.mark.skipif(np.finfo(np.longdouble).eps >= 1e-18, reason="needs an extended-precision long double")
@pytest.mark.parametrize("loc, scale", [(0.0, 1e-2), (1e3, 1e-6), (1e5, 1e-4), (1e3, 1e-10)])
def test_states_far_from_zero_with_a_tight_sigma_keep_their_digits(loc, scale):
    """States ~loc (millimetres, say) with Sigma at a tiny floor and A near the identity (as fitted): the
    residual of the node that generated the data is a few standard deviations, far below |s|. Against
    extended precision, the increment form is at least as accurate as the previous formula (s' - A s, then
    a triangular solve) near 0 and over 4x more accurate away from it (measured: 30-40x)."""
    rng = np.random.default_rng(6)
    n, m, N = 6, 2, 4000
    dyns = [Dynamics(np.eye(n) + 0.01 * rng.normal(size=(n, n)), rng.normal(size=(n, m)),
                     _spd(rng, n, scale=scale, cond=10.0)) for _ in range(3)]
    S, A, _ = _steps(rng, N, n, m, loc)
    S1 = dyns[0].mean(S, A) + rng.multivariate_normal(np.zeros(n), dyns[0].Sigma, size=N)
    ref = _reference(dyns[0], S, A, S1)
    err = float(np.abs(dynamics.log_emission(dyns, S, A, S1)[:, 0] - ref).max())
    err_before = float(np.abs(_per_node(dyns[0], S, A, S1) - ref).max())
    assert err * (4 if loc else 1) <= err_before
