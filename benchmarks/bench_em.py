"""Benchmark: one EM iteration (E-step + M-step) at T = 10,000, kappa = 10, and the kernel's peak memory.

The model is random (n = 6, m = 2, every transition allowed, all nodes free); the demo is sampled
from it. Run ``python benchmarks/bench_em.py`` to print the result as JSON.
"""

from __future__ import annotations

import json
import resource
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from itmcd_cli.model import kernels, starhmm  # noqa: E402
from itmcd_cli.model.demos import Demo  # noqa: E402
from itmcd_cli.model.task import Dynamics, Features, Model, Node  # noqa: E402


def random_model(kappa: int, n: int, m: int, rng: np.random.Generator) -> Model:
    nodes = []
    for i in range(kappa):
        A = np.eye(n) + 0.01 * rng.normal(size=(n, n))
        B = rng.normal(size=(n, m))
        nodes.append(Node(i, f"p{i}", rng.normal(size=n + 1), rng.normal(size=n + 1) - 2.0,
                          Dynamics(A, B, 0.01 * np.eye(n))))
    return Model("random", tuple(f"s{j}" for j in range(n)), tuple(f"a{j}" for j in range(m)),
                 Features(np.zeros(n), np.ones(n)), tuple(nodes), (), (0,))


def run(T: int = 10_000, kappa: int = 10, repeats: int = 5) -> dict:
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(0)
    n, m = 6, 2
    model = random_model(kappa, n, m, rng)
    states = np.cumsum(rng.normal(scale=0.1, size=(T, n)), axis=0)
    actions = rng.normal(size=(T, m))
    demo = Demo("bench", np.arange(T) / 10.0, states, actions)
    structure = starhmm.Structure(np.ones((kappa + 1, kappa), bool), np.ones(kappa, bool))
    hyper = starhmm.DEFAULT_HYPER
    steps = starhmm.prepare(model, [demo])
    scales = starhmm.Scales.of(steps, hyper)
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # as inside starhmm.fit_em
    posts = starhmm.e_step(model.nodes, structure, steps)  # warm-up (compile)
    e_t, m_t, fb_t = [], [], []
    inputs = starhmm.phase_inputs(model.nodes, steps[0])
    for _ in range(repeats):
        t0 = time.perf_counter()
        posts = starhmm.e_step(model.nodes, structure, steps)
        t1 = time.perf_counter()
        starhmm.m_step(model.nodes, structure, steps, posts, hyper, scales)
        t2 = time.perf_counter()
        kernels.forward_backward(*inputs, structure.allowed, np.ones(structure.allowed.shape))
        t3 = time.perf_counter()
        e_t.append(t1 - t0)
        m_t.append(t2 - t1)
        fb_t.append(t3 - t2)
    e, mm, fb = (statistics.median(x) for x in (e_t, m_t, fb_t))
    # a warm M-step, as later in EM: after 4 iterations (the initiation fit starts near its optimum)
    res = starhmm.fit_em(model.nodes, structure, steps, {**hyper, "max_iter": 4, "tol": 0.0})
    wposts = starhmm.e_step(res.nodes, structure, steps)
    w_t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        starhmm.m_step(res.nodes, structure, steps, wposts, hyper, scales)
        w_t.append(time.perf_counter() - t0)
    wm = statistics.median(w_t)
    return {"em_iteration": {"T": T, "K": kappa, "n": n, "m": m, "e_step_s": e, "m_step_s": mm,
                             "iteration_s": e + mm, "forward_backward_s": fb, "m_over_fb": mm / fb,
                             "warm_m_step_s": wm, "warm_m_over_fb": wm / fb}}


def peak_memory(T: int = 100_000, kappa: int = 10) -> dict:
    """Peak RSS of a fresh process that runs forward-backward at (T, kappa), against its inputs' size."""
    rng = np.random.default_rng(0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    args = (rng.normal(size=(T, kappa)), rng.normal(size=(T, kappa)), rng.normal(size=(T, kappa)) - 2,
            np.ones((kappa + 1, kappa), bool), np.ones((kappa + 1, kappa)))
    kernels.forward_backward(*args)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"memory": {"T": T, "K": kappa, "peak_rss_mb": round(after, 1), "rss_before_mb": round(before, 1),
                       "T_by_K_array_mb": round(T * kappa * 8 / 2**20, 2),
                       "T_by_K_by_K_array_mb": round(T * kappa * kappa * 8 / 2**20, 1)}}


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else "em"
    print(json.dumps(run() if which == "em" else peak_memory(), indent=2))
