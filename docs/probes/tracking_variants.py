"""Exploratory (docs/choices.md 23): the tracking table of a rollout run, with and without the model's
minimum phase, in the filter and in the Viterbi path it is compared with.

    python -m itmcd_cli.experiments.rollouts --seed 0 --out /tmp/rr --work /tmp/rr/w0 --label rr0 --jobs 2
    python docs/probes/tracking_variants.py /tmp/rr/rr0.json /tmp/rr/w0

Per row (selected model x scenario, the 5 tracking demos of the run): the share of steps whose filtered most
probable phase is the Viterbi phase, for the filter over every path (``f1``) or over the paths whose earlier
phases last ``min_phase`` (``fd``, the tracker since docs/choices.md 23), against Viterbi over every path
(``v1``) or the min-phase one (``vd``, the model's segmentation). ``fd/vd`` is the tracking table's number,
``f1/v1`` the one before.
"""

import json
import sys
from pathlib import Path

import numpy as np

from itmcd_cli.experiments.rollouts import selected_model
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model import kernels, starhmm

doc = json.loads(Path(sys.argv[1]).read_text())
work = Path(sys.argv[2])
print(f"{'case':24} {'model':10} {'scenario':10}  f1/v1  fd/vd  fd/v1  f1/vd")
met = {"f1/v1": 0, "fd/vd": 0}
for row in doc["tracking"]:
    case = next(c for c in doc["cases"] if c["case"] == row["case"])
    m = read_model(selected_model(case)["path"])
    demos = [d for d in read_demoset(work / "track" / "demos" / row["scenario"]).demos if d.steps >= 2]
    args = starhmm.fsa_structure(m).kernel_args()
    d = starhmm.model_min_steps(m)
    hits = {k: 0 for k in ("f1/v1", "fd/vd", "fd/v1", "f1/vd")}
    total = 0
    for st in starhmm.prepare(m, demos):
        inputs = starhmm.phase_inputs(m.nodes, st)
        f = {1: np.argmax(kernels.online_filter(*inputs, *args, 1)[1], axis=1),
             d: np.argmax(kernels.online_filter(*inputs, *args, d)[1], axis=1)}
        v = {1: kernels.viterbi(*inputs, *args, min_steps=1)[0], d: kernels.viterbi(*inputs, *args, min_steps=d)[0]}
        for k, (a, b) in {"f1/v1": (1, 1), "fd/vd": (d, d), "fd/v1": (d, 1), "f1/vd": (1, d)}.items():
            hits[k] += int(np.sum(f[a] == v[b]))
        total += st.N
    share = {k: h / total for k, h in hits.items()}
    for k in met:
        met[k] += share[k] >= 0.95
    print(f"{row['case']:24} {row['model']:10} {row['scenario']:10}  " +
          "  ".join(f"{100 * share[k]:5.1f}" for k in ("f1/v1", "fd/vd", "fd/v1", "f1/vd")))
print(f"rows >= 95%: f1/v1 {met['f1/v1']}, fd/vd {met['fd/vd']} of {len(doc['tracking'])}")
