"""Exploratory (docs/results.md "Probes after round 32"): is the edge experiment's wandering path EM's start?

    python -m itmcd_cli.experiments.seeds --seeds 320 --out /tmp/f6 --jobs 2
    python docs/probes/em_start.py /tmp/f6/seed320/work/seed320 [MAX_ITER]

On a run folder's edge-addition model, pool and corrective blue demo: the `mod+edge` candidate's EM (every
node free, every transition allowed, the model's scales, as `correct` fits it) from two starts, each run to
``MAX_ITER`` M-steps (default: the model's own limit):

1. the default start: the initial model's nodes, the corrective demo free to take any transition;
2. an RB start: EM first with the corrective demo held to the model's FSA plus `grasp -> sort_blue` (the
   paper's edge; the prior demos free as in 1), then released to every transition and run again.

Printed: each fit's final objective (log-likelihood minus penalties; each run's ridge is fixed by its own first
E-step, so objectives of different runs differ by that too, and the log-likelihood is printed beside it) and the
corrective demo's collapsed Viterbi path under the candidate's structure, as the FSA update takes it. If the
RB start ended higher, fitting candidates from several starts would put RB among the candidates.
"""

import sys
from dataclasses import replace
from pathlib import Path

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.learn import corrections
from itmcd_cli.model import fsa, starhmm


def main(work: Path, max_iter: int | None) -> None:
    model = read_model(work / "models/edge_addition/RB_held/model.yaml")
    prior, corr = read_demoset(work / "demos/pool_red_blueheld"), read_demoset(work / "demos/corr_blue")
    hyper = starhmm.hyper_of(model) | ({"max_iter": max_iter} if max_iter else {})
    names = [nd.name for nd in model.nodes]
    steps = starhmm.prepare(model, list(prior.demos) + list(corr.demos))
    n_prior = len(prior.demos)
    scales = starhmm.model_scales(model, steps[:n_prior])
    full = corrections.candidate_structure(model, corrections.Candidate(True, True, 0))
    rb = corrections.candidate_structure(model, corrections.Candidate(True, False, 0)).allowed.copy()
    rb[names.index("grasp"), names.index("sort_blue")] = True
    seg = starhmm.prepare(model, corr.demos, segmenting=True)
    mins = starhmm.phase_steps(corr.demos, hyper["min_phase"])

    def report(label: str, res) -> None:
        path, lp = starhmm.viterbi(res.nodes, full, seg, mins)[0]
        print(f"{label:>18}: objective {res.history[-1]:10.1f}  loglik {res.loglik:10.1f}  M-steps {res.n_iter:3d}"
              f"  converged {res.converged!s:5}  path ({lp:.1f}) {' '.join(names[q] for q in fsa.collapse(path))}")

    report("default start", starhmm.fit_em(tuple(model.nodes), full, steps, hyper, scales=scales))
    held = steps[:n_prior] + [replace(st, allowed=rb) for st in steps[n_prior:]]
    r1 = starhmm.fit_em(tuple(model.nodes), full, held, hyper, scales=scales)
    report("RB held", r1)
    report("RB start, released", starhmm.fit_em(r1.nodes, full, steps, hyper, scales=scales))


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else None)
