"""Benchmark: a whole ``itmcd score`` process against a whole hmmlearn process on the same files.

T = 200,000 steps, kappa = 10 (the random model of ``bench_em``, written as a model file and a demo set).
The hmmlearn process loads the same demo (npz) and model (YAML), builds the Gaussian log-emissions of the
10 nodes with numpy, and runs hmmlearn's compiled forward pass and Viterbi with a fixed transition matrix;
``itmcd score --json`` does the same with the STARHMM's state-dependent transitions. Medians of 5 runs
after one warm-up, which fills the numba cache and Python's bytecode cache (PYTHONDONTWRITEBYTECODE is
dropped for these runs: an installed package has its bytecode, as hmmlearn's does; without it every run
compiles itmcd's modules from source, ~30 ms). Wall time is the target; CPU time (user + sys of the process)
is recorded beside it because it moves less with the machine's load (the hmmlearn process's BLAS is
multi-threaded, so a loaded machine slows it more than itmcd, which uses one BLAS thread).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_em import random_model  # noqa: E402

from itmcd_cli.io.demoset import write_demoset  # noqa: E402
from itmcd_cli.io.model_file import write_model  # noqa: E402
from itmcd_cli.model.demos import Demo, DemoSet  # noqa: E402

HMMLEARN = r'''
import sys, numpy as np, yaml
from hmmlearn import _hmmc
doc = yaml.load(open(sys.argv[1]), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
z = np.load(sys.argv[2])
S, A = z["states"][:-1], z["actions"][:-1]
S1 = z["states"][1:]
K = len(doc["nodes"])
ll = np.empty((len(S), K))
for i, nd in enumerate(doc["nodes"]):
    dyn = nd["dynamics"]
    mean = S @ np.array(dyn["A"]).T + A @ np.array(dyn["B"]).T
    Sig = np.array(dyn["Sigma"])
    L = np.linalg.cholesky(Sig)
    r = np.linalg.solve(L, (S1 - mean).T)
    ll[:, i] = -0.5 * (r * r).sum(0) - np.log(np.diag(L)).sum() - 0.5 * S.shape[1] * np.log(2 * np.pi)
start = np.full(K, 1.0 / K)
trans = np.full((K, K), 0.01 / (K - 1))
np.fill_diagonal(trans, 0.99)
logprob, _ = _hmmc.forward_log(start, trans, ll)
vlp, path = _hmmc.viterbi(start, trans, ll)
print(logprob, vlp)
'''


def make_files(root: Path, T: int = 200_000, kappa: int = 10) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    n, m = 6, 2
    model = random_model(kappa, n, m, rng)
    states = np.cumsum(rng.normal(scale=0.1, size=(T, n)), axis=0)
    actions = rng.normal(size=(T, m))
    (root / "demos").mkdir()
    write_demoset(root / "demos", DemoSet(model.state_names, model.action_names, 10.0,
                                          (Demo("bench", np.arange(T) / 10.0, states, actions),)))
    write_model(root / "model.yaml", model)
    return root / "model.yaml", root / "demos"


def timed(cmd: list[str], runs: int = 5) -> tuple[float, float]:
    """Median wall and CPU seconds of ``runs`` runs of ``cmd`` after one warm-up (numba, bytecode, file caches).

    Both processes get one BLAS/OpenMP thread (itmcd's CLI limits its numeric work to one anyway): with the
    default two, the reference's idle BLAS threads spin and, on a shared machine, made the hmmlearn process
    ~3x slower (2.4 s against 0.8 s), which flattered the ratio."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    walls, cpus = [], []
    for _ in range(runs):
        r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=env)
        t1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        walls.append(t1 - t0)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def run() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        model, demos = make_files(Path(tmp))
        script = Path(tmp) / "hmmlearn_score.py"
        script.write_text(HMMLEARN)
        env_py = sys.executable
        it, it_cpu = timed([env_py, "-m", "itmcd_cli", "score", "--model", str(model), "--demos", str(demos),
                            "--json"])
        hm, hm_cpu = timed([env_py, str(script), str(model), str(demos / "bench.npz")])
    return {"score_process": {"T": 200_000, "K": 10, "itmcd_s": round(it, 3), "hmmlearn_s": round(hm, 3),
                              "ratio": round(it / hm, 3), "itmcd_cpu_s": round(it_cpu, 3),
                              "hmmlearn_cpu_s": round(hm_cpu, 3), "cpu_ratio": round(it_cpu / hm_cpu, 3),
                              "load_avg_1min": round(os.getloadavg()[0], 2)}}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
