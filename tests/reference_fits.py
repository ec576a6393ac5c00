"""Shared checks of the fits against reference optimisers run to convergence (imported by test modules)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from itmcd_cli.model import classifiers


def assert_initiation_reaches_reference(Wt, Phi, enter, rows, W, *, l2: float, free: np.ndarray,
                                        maxiter: int = 10_000) -> classifiers.InitiationFit:
    """From ``Wt``, the Newton initiation fit converges (in < 50 steps) to the optimum scipy's BFGS reaches at
    gtol 1e-10, to 1e-6 in the objective; returns the fit."""

    def neg(x):
        M = Wt.copy()
        M[free] = x.reshape(-1, Wt.shape[1])
        J, g = classifiers.initiation_objective(M, Phi, enter, rows, W, l2, free)
        return -J, -g[free].ravel()

    ref = minimize(neg, Wt[free].ravel(), jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": maxiter})
    fit = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=l2, free=free)
    J = classifiers.initiation_objective(fit.Wt, Phi, enter, rows, W, l2, free)[0]
    assert fit.converged and fit.iterations < 50
    assert abs(J - (-ref.fun)) <= 1e-6
    return fit
