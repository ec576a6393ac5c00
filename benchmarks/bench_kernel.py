"""Benchmark: STARHMM kernels vs hmmlearn's compiled log-space HMM routines.

Both sides get the same ``(T, K)`` log-emission matrix; the STARHMM model uses constant (bias-only)
logits, which makes it a stationary HMM whose transition matrix and start distribution are handed to
hmmlearn.  Forward-backward timings include posteriors on both sides (gamma and transition counts /
xi sum).  Run ``python benchmarks/bench_kernel.py`` to print the result as JSON.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from itmcd_cli.model import kernels  # noqa: E402


def _model(T: int, K: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    allowed = rng.random((K + 1, K)) < 0.5
    allowed[np.arange(K), np.arange(K)] = True
    allowed[K, 0] = True
    pi = rng.uniform(0.1, 1.0, size=(K + 1, K))
    b_init = rng.normal(size=K)
    b_term = rng.normal(size=K) - 1.0
    log_emit = rng.normal(scale=3.0, size=(T, K))
    init_logit = np.tile(b_init, (T, 1))
    term_logit = np.tile(b_term, (T, 1))
    # equivalent stationary HMM
    W = np.where(allowed, pi, 0.0)
    sig = 1.0 / (1.0 + np.exp(-b_init))
    init = W * sig[None, :]
    init /= init.sum(1, keepdims=True)
    beta = 1.0 / (1.0 + np.exp(-b_term))
    transmat = beta[:, None] * init[:K] + np.diag(1.0 - beta)
    startprob = init[K]
    return (log_emit, init_logit, term_logit, allowed, pi), startprob, transmat


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(repeats: int = 7) -> dict:
    """Time forward-backward (with posteriors) and Viterbi at T=100,000, K=10; medians of ``repeats``."""
    from hmmlearn import _hmmc
    from scipy.special import logsumexp

    repeats = max(5, int(repeats))
    T, K = 100_000, 10
    args, startprob, transmat = _model(T, K)
    log_emit = args[0]

    t0 = time.perf_counter()
    kernels.forward_backward(*args)
    compile_s = time.perf_counter() - t0

    def hmmlearn_fb():
        with np.errstate(divide="ignore", under="ignore"):
            _, fwd = _hmmc.forward_log(startprob, transmat, log_emit)
            bwd = _hmmc.backward_log(startprob, transmat, log_emit)
            log_gamma = fwd + bwd
            log_gamma -= logsumexp(log_gamma, axis=1, keepdims=True)
            gamma = np.exp(log_gamma)
            xi = np.exp(_hmmc.compute_log_xi_sum(fwd, transmat, bwd, log_emit))
        return gamma, xi

    def hmmlearn_viterbi():
        with np.errstate(divide="ignore"):
            return _hmmc.viterbi(startprob, transmat, log_emit)

    it_fb = _median_time(lambda: kernels.forward_backward(*args), repeats)
    hm_fb = _median_time(hmmlearn_fb, repeats)
    it_v = _median_time(lambda: kernels.viterbi(*args), repeats)
    hm_v = _median_time(hmmlearn_viterbi, repeats)
    return {
        "kernel": {"T": T, "K": K, "itmcd_s": it_fb, "hmmlearn_s": hm_fb, "ratio": it_fb / hm_fb,
                   "compile_s": compile_s},
        "viterbi": {"T": T, "K": K, "itmcd_s": it_v, "hmmlearn_s": hm_v, "ratio": it_v / hm_v},
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
