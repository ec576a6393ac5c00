"""`correct` wall time with --jobs 1 and 2, and one EM iteration against one forward-backward.

Data: a 3-node chain right -> up -> left on a 2-D point (the primitives of
:func:`itmcd_cli.model.sample.example_chain`, slowed down so a demo lasts about 300 steps). Four prior demos
of the chain and four corrective demos of the chain followed by a fourth primitive (`down`), so K = 2
(11 candidates) has something to find: 8 demos of about 300 steps.

- ``jobs1_s`` / ``jobs2_s``: ``corrections.correct(..., jobs=1 | 2)`` in this process, both warm: jobs = 1
  after a K = 0 warm-up call, jobs = 2 after a first jobs = 2 call that starts the loky workers and loads
  numba's cache in them (``jobs2_cold_s``);
- ``em_iteration_s``: one ``starhmm.e_step`` + ``starhmm.m_step`` on the 8 demos, every node free
  (best of several); ``forward_backward_s``: ``kernels.forward_backward`` on the same demos with the
  phase inputs precomputed (best of several); both with one BLAS thread, as candidates run
  (``em_iteration_default_threads_s``: the EM iteration with the process's default BLAS threads).

``python benchmarks/bench_correct.py`` prints the JSON.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from itmcd_cli.learn import corrections
from itmcd_cli.model import kernels, starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo
from itmcd_cli.model.task import Node, Policy

STEPS = 300


def lin(feats, wx: float, wy: float, c: float) -> np.ndarray:
    return np.array([c + wx * feats.mean[0] + wy * feats.mean[1], wx * feats.scale[0], wy * feats.scale[1]])


def models():
    """(3-node chain, 4-node chain with `down` after `left`), primitives slowed to ~300 steps per demo."""
    base = example_chain("chain3-slow")
    f = base.features
    sp = 0.002**2 * np.eye(2)
    speeds = {"right": (0.008, 0.0), "up": (0.0, 0.01), "left": (-0.016, 0.0)}  # 125 + 50 + 125 steps
    nodes = tuple(replace(nd, policy=Policy(np.zeros((2, 2)), np.array(speeds[nd.name]), sp)) for nd in base.nodes)
    chain3 = base.with_(nodes=nodes)
    left = nodes[2]
    down = Node(3, "down", lin(f, -30, 0, 0), lin(f, 0, -30, 22.5), replace(left.dynamics, B=np.eye(2)),
                Policy(np.zeros((2, 2)), np.array([0.0, -0.01]), sp))  # from y = 1 down to y < 0.75: 25 steps
    chain4 = chain3.with_(name="chain4", nodes=nodes + (down,), edges=((0, 1), (1, 2), (2, 3)))
    return chain3, chain4


def demos(model, count: int, stop: int, prefix: str, rng) -> DemoSet:
    st = starhmm.fsa_structure(model)
    out = []
    for i in range(count):
        s, a, _ = sample_demo(model, st, np.zeros(2), 2 * STEPS, rng, stop_at=stop)
        out.append(Demo(f"{prefix}{i}", np.arange(len(s)) * 0.05, s, a))
    return DemoSet(model.state_names, model.action_names, 20.0, tuple(out))


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run() -> dict:
    warnings.simplefilter("ignore")
    chain3, chain4 = models()
    rng = np.random.default_rng(0)
    prior = demos(chain3, 4, 2, "p", rng)
    corr = demos(chain4, 4, 3, "c", rng)
    all_demos = list(prior.demos) + list(corr.demos)
    K = 2

    corrections.correct(chain3, prior, corr, 0, seed=0, jobs=1)  # warm-up: numba cache, imports
    t0 = time.perf_counter()
    r1 = corrections.correct(chain3, prior, corr, K, seed=0, jobs=1)
    jobs1 = time.perf_counter() - t0
    t0 = time.perf_counter()
    corrections.correct(chain3, prior, corr, K, seed=0, jobs=2)
    jobs2_cold = time.perf_counter() - t0
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    r2 = corrections.correct(chain3, prior, corr, K, seed=0, jobs=2)
    jobs2 = time.perf_counter() - t0
    busy = sum(e["runtime_s"] for _, e in r2)  # time the workers spent inside candidates
    assert [e["em"]["loglik_trace"] for _, e in r1] == [e["em"]["loglik_trace"] for _, e in r2]

    # one EM iteration vs one forward-backward, every node free, on the 8 demos
    hyper = starhmm.hyper_of(chain3)
    steps = starhmm.prepare(chain3, all_demos)
    scales = starhmm.Scales.of(steps, hyper)
    structure = starhmm.Structure(starhmm.fsa_structure(chain3).allowed, np.ones(chain3.kappa, bool))
    nodes = tuple(chain3.nodes)
    posts = starhmm.e_step(nodes, structure, steps)
    nodes = starhmm.m_step(nodes, structure, steps, posts, hyper, scales)  # a realistic (non-true) start
    allowed, pi = structure.kernel_args()
    inputs = [starhmm.phase_inputs(nodes, st) for st in steps]

    def fb():
        for x in inputs:
            kernels.forward_backward(*x, allowed, pi)

    def em():
        p = starhmm.e_step(nodes, structure, steps)
        starhmm.m_step(nodes, structure, steps, p, hyper, scales)

    with threadpool_limits(1):  # as every candidate runs (corrections.run_candidate)
        fb_s = best_of(fb, 20)
        em_s = best_of(em, 7)
        e_s = best_of(lambda: starhmm.e_step(nodes, structure, steps), 7)
    em_threads_s = best_of(em, 3)  # the process default (OpenBLAS threads), as a bare starhmm.fit_em runs
    return {"correct": {
        "nodes": chain3.kappa, "demos": len(all_demos), "steps": int(round(np.mean([d.steps for d in all_demos]))),
        "K": K, "candidates": len(r1),
        "jobs1_s": round(jobs1, 3), "jobs2_s": round(jobs2, 3), "jobs2_cold_s": round(jobs2_cold, 3),
        "speedup": round(jobs1 / jobs2, 3),
        # on a shared machine the speed-up alone means little: the 1-minute load average before the run,
        # and the share of the two workers' wall time spent inside candidates (1.0 = no idle, no overhead)
        "load_avg_1min": round(load, 2), "efficiency": round(busy / (2 * jobs2), 3),
        "em_iteration_s": round(em_s, 5), "forward_backward_s": round(fb_s, 5), "em_over_fb": round(em_s / fb_s, 2),
        "e_step_s": round(e_s, 5), "m_step_s": round(em_s - e_s, 5),
        "em_iteration_default_threads_s": round(em_threads_s, 5),
        "em_iterations": [e["em"]["iterations"] for _, e in r1],
    }}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
