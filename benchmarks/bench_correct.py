"""`correct` wall time with --jobs 1 and 2, and one EM iteration against one forward-backward.

Data: a 3-node chain right -> up -> left on a 2-D point (the primitives of
:func:`itmcd_cli.model.sample.example_chain`, slowed down so a demo lasts about 300 steps). Four prior demos
of the chain and four corrective demos of the chain followed by a fourth primitive (`down`), so K = 2
(11 candidates) has something to find: 8 demos of about 300 steps.

- ``jobs1_s`` / ``jobs2_s``: ``corrections.correct(..., jobs=1 | 2)`` in this process after a K = 0 warm-up
  (imports, numba cache): the workers of jobs = 2 are forked from it, so they start warm; best of
  ``REPEAT`` alternating runs, each with its CPU seconds (``*_cpu_s``; for jobs = 2 this process plus its
  workers) and the 1-minute load average before it;
- ``speedup`` = jobs1_s / jobs2_s, ``efficiency`` = speedup / 2: wall clock. This machine shares its 2
  cores between sessions (kernel autogroup scheduling is on), not processes: when other sessions are busy
  the parallel run gets the share the serial one got and the wall-clock speed-up falls towards 1,
  whatever the code does. Hence CPU time, which the others' load barely moves:
  ``cpu_efficiency`` = ``cpu_speedup`` / 2, ``cpu_speedup`` = the least jobs1_cpu_s / ``jobs2_cpu_span_s``,
  the least over the jobs = 2 runs of the CPU seconds of the busier worker (``jobs2_busiest_worker_cpu_s``;
  each worker's whole life: start, tasks, exit) or half the run's CPU seconds if more (the parent's own
  work takes a core from the workers): the speed-up with two free cores, if no worker waits (the target:
  >= 0.9);
  ``work_ratio`` = jobs1_cpu_s / jobs2_cpu_s (the parent and its workers; 1.0 = the parallel run does no
  work the serial one does not: forking, pickling, loading caches twice all lower it);
  ``jobs2_core_share`` = jobs2_cpu_s / (2 jobs2_s), the share of the two cores' wall time the parallel run
  got (lowered by idle workers and by other sessions); ``load_avg_*`` the 1-minute load average before;
- ``cli_jobs1_s`` / ``cli_jobs2_s``: the whole ``itmcd correct`` in a fresh process on the same data written
  to files (cold: imports, numba cache loaded by the workers, reading, writing), best of ``REPEAT``,
  with ``cli_speedup`` and ``cli_work_ratio`` (CPU seconds of the process and its workers);
- ``em_iteration_s``: one ``starhmm.e_step`` + ``starhmm.m_step`` on the 8 demos, every node free
  (best of several); ``forward_backward_s``: ``kernels.forward_backward`` on the same demos with the
  phase inputs precomputed (best of several); both with one BLAS thread, as candidates run
  (``em_iteration_default_threads_s``: the EM iteration with the process's default BLAS threads).

``python benchmarks/bench_correct.py`` prints the JSON.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from itmcd_cli.learn import corrections
from itmcd_cli.model import kernels, starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo
from itmcd_cli.model.task import Node, Policy

STEPS = 300
REPEAT = 3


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


def children_cpu() -> float:
    """CPU seconds of this process's finished (waited-for) children and their descendants."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(fn) -> tuple[float, float, float, object]:
    """(wall s, CPU s of this process and of the children it waited for, 1-minute load before, result)."""
    load = os.getloadavg()[0]
    c0, k0, t0 = time.process_time(), children_cpu(), time.perf_counter()
    out = fn()
    wall = time.perf_counter() - t0
    return wall, time.process_time() - c0 + children_cpu() - k0, load, out


def best(runs: list) -> tuple[float, float, float]:
    """The run with the least wall time (the least disturbed on a shared machine): (wall, CPU, load)."""
    return min(r[:3] for r in runs)


def _write_cpu(folder: Path) -> None:
    t = os.times()
    (folder / f"{os.getpid()}.cpu").write_text(repr(t.user + t.system))


def per_worker_cpu(fn) -> tuple[object, list[float]]:
    """(``fn()``, CPU seconds of each --jobs worker it ran): each worker writes its own as it exits (a forked
    worker's CPU clock starts at zero). Forking platforms only (elsewhere the list is empty)."""
    import multiprocessing.util

    real = corrections._worker_start
    with tempfile.TemporaryDirectory() as tmp:
        def start(*args) -> None:
            real(*args)
            multiprocessing.util.Finalize(None, _write_cpu, args=(Path(tmp),), exitpriority=0)

        corrections._worker_start = start
        try:
            out = fn()
        finally:
            corrections._worker_start = real
        return out, [float(f.read_text()) for f in Path(tmp).glob("*.cpu")]


def cli_runs(chain3, prior, corr, K: int) -> dict:
    """``itmcd correct --jobs 1 | 2`` in fresh processes on files (alternating, best of REPEAT)."""
    from itmcd_cli.io.demoset import write_demoset
    from itmcd_cli.io.files import output_dir
    from itmcd_cli.io.model_file import write_model

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_model(root / "model.yaml", chain3)
        for name, ds in (("prior", prior), ("corr", corr)):
            with output_dir(root / name) as d:
                write_demoset(d, ds)

        def cli(jobs: int, rep: int):
            out = root / f"c{jobs}-{rep}"
            args = [sys.executable, "-m", "itmcd_cli", "correct", "--model", root / "model.yaml", "--prior",
                    root / "prior", "--corrective", root / "corr", "--max-new", str(K), "--seed", "0", "--quiet",
                    "--jobs", str(jobs), "--out", out]
            return lambda: subprocess.run([str(a) for a in args], check=True, capture_output=True)

        runs: dict = {1: [], 2: []}
        for rep in range(REPEAT):
            for jobs in (1, 2):
                runs[jobs].append(timed(cli(jobs, rep)))
    (w1, c1, _), (w2, c2, load) = best(runs[1]), best(runs[2])
    return {"cli_jobs1_s": round(w1, 3), "cli_jobs2_s": round(w2, 3), "cli_speedup": round(w1 / w2, 3),
            "cli_jobs1_cpu_s": round(c1, 3), "cli_jobs2_cpu_s": round(c2, 3),
            "cli_work_ratio": round(c1 / c2, 3), "cli_load_avg_1min": round(load, 2)}


def run() -> dict:
    warnings.simplefilter("ignore")
    chain3, chain4 = models()
    rng = np.random.default_rng(0)
    prior = demos(chain3, 4, 2, "p", rng)
    corr = demos(chain4, 4, 3, "c", rng)
    all_demos = list(prior.demos) + list(corr.demos)
    K = 2

    corrections.correct(chain3, prior, corr, 0, seed=0, jobs=1)  # warm-up: numba cache, imports
    runs: dict = {1: [], 2: []}
    for _ in range(REPEAT):  # alternating, so that a change of the machine's load hits both
        for jobs in (1, 2):
            runs[jobs].append(timed(lambda jobs=jobs: per_worker_cpu(
                lambda: corrections.correct(chain3, prior, corr, K, seed=0, jobs=jobs))))
    (jobs1, cpu1, load1), (jobs2, cpu2, load2) = best(runs[1]), best(runs[2])
    r1, r2 = runs[1][0][3][0][0], runs[2][0][3][0][0]
    # per jobs = 2 run, the busiest worker's CPU seconds, or half the run's CPU seconds if more (the parent's
    # own work, fitting the base GMM as the workers start, takes a core from them): on a machine with a
    # free core per worker (and no worker waiting) the parallel run's wall time
    busiest = min(max(r[3][1]) for r in runs[2]) if all(r[3][1] for r in runs[2]) else None
    span = busiest and min(max(max(r[3][1]), r[1] / 2) for r in runs[2])
    cpu1_best = min(r[1] for r in runs[1])
    assert [e["em"]["loglik_trace"] for _, e in r1] == [e["em"]["loglik_trace"] for _, e in r2]
    cli = cli_runs(chain3, prior, corr, K)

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
        "jobs1_s": round(jobs1, 3), "jobs2_s": round(jobs2, 3),
        "speedup": round(jobs1 / jobs2, 3), "efficiency": round(jobs1 / (2 * jobs2), 3),
        "jobs1_cpu_s": round(cpu1, 3), "jobs2_cpu_s": round(cpu2, 3), "work_ratio": round(cpu1 / cpu2, 3),
        "jobs2_busiest_worker_cpu_s": busiest and round(busiest, 3), "jobs2_cpu_span_s": span and round(span, 3),
        "cpu_speedup": span and round(cpu1_best / span, 3), "cpu_efficiency": span and round(cpu1_best / (2 * span), 3),
        "jobs2_core_share": round(cpu2 / (2 * jobs2), 3),
        "load_avg_1min": round(load2, 2), "load_avg_1min_jobs1": round(load1, 2), "repeat": REPEAT,
        **cli,
        "em_iteration_s": round(em_s, 5), "forward_backward_s": round(fb_s, 5), "em_over_fb": round(em_s / fb_s, 2),
        "e_step_s": round(e_s, 5), "m_step_s": round(em_s - e_s, 5),
        "em_iteration_default_threads_s": round(em_threads_s, 5),
        "em_iterations": [e["em"]["iterations"] for _, e in r1],
    }}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
