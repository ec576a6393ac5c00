"""The (s, a) Gaussian mixture kept in a model: fitting, scoring, anomalies (paper §IV-E-2, §IV-F).

Points are the step pairs x_t = [s_t, a_t], t = 1..N, standardised by the mixture's own center and
scale. Fitting uses scikit-learn's GaussianMixture (full covariances, seeded); only plain arrays are
stored.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture

from itmcd_cli.model.task import GMM, column_scale

REG_COVAR = 1e-4     # added to the diagonal of every component's covariance (standardised units)
ANOMALY_QUANTILE = 0.01  # a corrective point is anomalous when it scores below this quantile of training points


def points(demos) -> np.ndarray:
    """Step pairs [s_t, a_t], t = 1..T-1, of all demos: (sum N, n + m)."""
    return np.vstack([np.hstack([d.states[:-1], d.actions[:-1]]) for d in demos])


def fit_gmm(X: np.ndarray, n_components: int, rng: np.random.Generator, *, center=None, scale=None) -> GMM:
    """GMM with ``n_components`` over the rows of ``X (P, n+m)`` (standardised by center/scale)."""
    if center is None:
        center, scale = column_scale(X)
    Z = (X - center) / scale
    gm = GaussianMixture(n_components=n_components, covariance_type="full", reg_covar=REG_COVAR,
                         n_init=3, random_state=int(rng.integers(2**31 - 1)))
    gm.fit(Z)
    return GMM(gm.weights_.copy(), gm.means_.copy(), gm.covariances_.copy(), np.asarray(center), np.asarray(scale))


def fit_gmm_bic(X: np.ndarray, components: range, rng: np.random.Generator) -> GMM:
    """The GMM whose component count (from ``components``) has the lowest BIC."""
    center, scale = column_scale(X)
    Z = (X - center) / scale
    best, best_bic = None, np.inf
    for c in components:
        if c > len(Z):
            break
        gm = GaussianMixture(n_components=c, covariance_type="full", reg_covar=REG_COVAR, n_init=2,
                             random_state=int(rng.integers(2**31 - 1))).fit(Z)
        b = gm.bic(Z)
        if b < best_bic:
            best, best_bic = gm, b
    return GMM(best.weights_.copy(), best.means_.copy(), best.covariances_.copy(), center, scale)


def component_logpdf(gmm: GMM, X: np.ndarray) -> np.ndarray:
    """log w_c + log N(z; mu_c, Sigma_c) for each row of ``X`` (raw units): (P, C)."""
    Z = (X - gmm.center) / gmm.scale
    out = np.empty((len(Z), len(gmm.weights)))
    D = Z.shape[1]
    for c in range(len(gmm.weights)):
        L = np.linalg.cholesky(gmm.covariances[c])
        R = np.linalg.solve(L, (Z - gmm.means[c]).T)
        out[:, c] = (np.log(gmm.weights[c]) - 0.5 * np.sum(R * R, axis=0) - 0.5 * D * np.log(2 * np.pi)
                     - np.sum(np.log(np.diag(L))))
    return out


def score_samples(gmm: GMM, X: np.ndarray) -> np.ndarray:
    """Log-density of each row under the mixture (standardised space): (P,)."""
    return logsumexp(component_logpdf(gmm, X), axis=1)


def anomaly_threshold(gmm: GMM, X_train: np.ndarray, quantile: float = ANOMALY_QUANTILE,
                      margin: float = 0.0) -> float:
    """The log-density below which a point is anomalous: the ``quantile`` of the training points' scores
    minus ``margin`` nats."""
    return float(np.quantile(score_samples(gmm, X_train), quantile) - float(margin))


def anomalies(gmm: GMM, threshold: float, X_new: np.ndarray, min_points: int) -> np.ndarray:
    """Indices of rows of ``X_new`` whose log-density is below ``threshold`` (:func:`anomaly_threshold` or
    :func:`heldout_threshold`; differences of log-densities do not depend on units).

    At least ``min_points`` rows are returned (the lowest-scoring ones), so a new-node GMM can be fitted.
    """
    s = score_samples(gmm, X_new)
    idx = np.flatnonzero(s < threshold)
    if len(idx) < min_points:
        idx = np.sort(np.argsort(s, kind="stable")[: min(min_points, len(s))])
    return idx


def _leave_one_out(gmm: GMM, demos, rng: np.random.Generator):
    """Per demo: a mixture with ``gmm``'s number of components (and standardisation) fitted on the other
    demos' points, those points, and the left-out demo's points."""
    for i in range(len(demos)):
        X_tr = points([d for j, d in enumerate(demos) if j != i])
        X_te = points([demos[i]])
        yield fit_gmm(X_tr, min(len(gmm.weights), len(X_tr)), rng, center=gmm.center, scale=gmm.scale), X_tr, X_te


def heldout_flag_share(gmm: GMM, demos, rng: np.random.Generator, *, quantile: float = ANOMALY_QUANTILE,
                       margin: float = 0.0) -> float | None:
    """How often the in-sample anomaly rule flags ordinary steps it has not seen: leave each demo out, fit a
    mixture on the others' points (:func:`_leave_one_out`), and count the left-out demo's points below that
    mixture's threshold; the pooled share (None with fewer than 2 demos). Near the quantile for a mixture
    that generalises; far above it when the mixture over-fits its demos."""
    if len(demos) < 2:
        return None
    flagged = total = 0
    for g, X_tr, X_te in _leave_one_out(gmm, demos, rng):
        flagged += int(np.sum(score_samples(g, X_te) < anomaly_threshold(g, X_tr, quantile, margin)))
        total += len(X_te)
    return flagged / total


def heldout_threshold(gmm: GMM, demos, rng: np.random.Generator, *, quantile: float = ANOMALY_QUANTILE,
                      margin: float = 0.0) -> float:
    """The anomaly threshold calibrated on unseen steps: the ``quantile`` of each demo's points scored by a
    mixture fitted without it (:func:`_leave_one_out`), pooled, minus ``margin`` nats. A mixture scores its
    own training points higher than new steps of the same task (by tens of nats when it over-fits a few
    demos), so the in-sample quantile flags ordinary new steps; this one flags about ``quantile`` of them.
    With fewer than 2 demos: the in-sample threshold."""
    if len(demos) < 2:
        return anomaly_threshold(gmm, points(demos), quantile, margin)
    held = np.concatenate([score_samples(g, X_te) for g, _, X_te in _leave_one_out(gmm, demos, rng)])
    return float(np.quantile(held, quantile) - float(margin))


def join(old: GMM, new: GMM, n_old: int, n_new: int) -> GMM:
    """The components of ``new`` (fitted in its own standardisation) added to ``old``.

    ``new``'s components are mapped into ``old``'s standardised space; weights by point counts.
    """
    a = new.scale / old.scale
    b = (new.center - old.center) / old.scale
    means = new.means * a + b
    covs = new.covariances * np.outer(a, a)
    tot = n_old + n_new
    w = np.r_[old.weights * n_old / tot, new.weights * n_new / tot]
    return GMM(w, np.vstack([old.means, means]), np.concatenate([old.covariances, covs]), old.center, old.scale)
