"""Benchmark: per-step latency of the online tracker at K = 10 (n = 11 states, m = 3 actions, as blocksort).

``filter_step_us``: one :meth:`PhaseFilter.step` call from Python (the compiled forward step, given the step's
log emission and logits); ``filter_loop_us``: the same steps in one compiled loop (:func:`kernels.online_filter`,
per step); ``filter_min10_*``: the same with ``min_steps = 10`` (the recommended ``min_phase`` 1 s at 10 Hz:
the filter over phase and age); ``predict_us``: :meth:`Tracker.predict` (logits of s_t through
starhmm.phase_inputs + the compiled predictive); ``update_us``: :meth:`Tracker.update` (the step's
emission and logits through starhmm.phase_inputs + the compiled step). Medians over repeats. Run
``python benchmarks/bench_track.py``.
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
from itmcd_cli.model.task import Dynamics, Features, Model, Node, Policy  # noqa: E402
from itmcd_cli.model.tracking import PhaseFilter, Tracker  # noqa: E402


def random_model(K: int, n: int, m: int, seed: int = 0) -> Model:
    rng = np.random.default_rng(seed)
    nodes = []
    for i in range(K):
        Q = rng.normal(size=(n, n))
        dyn = Dynamics(np.eye(n) + 0.01 * rng.normal(size=(n, n)), rng.normal(size=(n, m)),
                       0.01 * (Q @ Q.T / n + np.eye(n)))
        nodes.append(Node(i, f"n{i}", rng.normal(size=n + 1), rng.normal(size=n + 1) - 1.0, dyn,
                          Policy(rng.normal(size=(m, n)), rng.normal(size=m), np.eye(m))))
    edges = tuple((i, j) for i in range(K) for j in range(K) if i != j and rng.random() < 0.4)
    return Model("bench", tuple(f"s{i}" for i in range(n)), tuple(f"a{i}" for i in range(m)),
                 Features(np.zeros(n), np.ones(n)), tuple(nodes), edges, (0, 1))


def per_step(fn, steps: int, repeats: int) -> float:
    fn(min(steps, 50))  # warm-up (compilation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(steps)
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times) * 1e6


def run(K: int = 10, n: int = 11, m: int = 3, T: int = 2000, repeats: int = 5) -> dict:
    rng = np.random.default_rng(1)
    model = random_model(K, n, m)
    S = rng.normal(size=(T + 1, n))
    A = rng.normal(size=(T + 1, m))
    tracker = Tracker(model)
    rep = tracker.replay(S, A)
    le = rep.log_emit
    from itmcd_cli.model import starhmm

    st = starhmm.prepare(model, [type("D", (), {"states": S, "actions": A})()])[0]
    _, il, tl = starhmm.phase_inputs(model.nodes, st)
    allowed, pi = starhmm.fsa_structure(model).kernel_args()
    filters = {d: PhaseFilter(allowed, pi, d) for d in (1, 10)}

    def filter_steps(d):
        def go(k):
            filt = filters[d]
            filt.reset()
            for t in range(k):
                filt.step(le[t], il[t], tl[t])
        return go

    def loop(d):
        return lambda k: kernels.online_filter(le[:k], il[:k], tl[:k], allowed, pi, d)

    def predict(k):
        tracker.reset()
        for t in range(k):
            tracker.predict(S[t])

    def update(k):
        tracker.reset()
        for t in range(k):
            tracker.update(S[t], A[t], S[t + 1])

    return {"tracker": {
        "K": K, "n": n, "m": m, "steps": T,
        "filter_step_us": per_step(filter_steps(1), T, repeats),
        "filter_loop_us": per_step(loop(1), T, repeats),
        "filter_min10_step_us": per_step(filter_steps(10), T, repeats),
        "filter_min10_loop_us": per_step(loop(10), T, repeats),
        "predict_us": per_step(predict, T // 4, repeats),
        "update_us": per_step(update, T // 4, repeats),
        "target_us": 20.0,
    }}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
