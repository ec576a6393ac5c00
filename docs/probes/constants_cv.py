"""Exploratory (docs/choices.md 40, docs/results.md "Probes after round 30"): the block's colour as a regressor.

    python -m itmcd_cli.experiments.seeds --seeds 188 --out /tmp/f6 --jobs 2
    python docs/probes/constants_cv.py /tmp/f6/seed188/work/seed188

On a run folder's edge-addition pool (red blocks sorted from the table, blue ones from the gripper) and
labels: each node of the initial model refitted on its labelled segments (ridge 0.01, the model's scales),
its leave-one-segment-out log-likelihood (each segment held out of the fit and scored) and its dynamics'
log-likelihood over the corrective blue demo's first 45 steps (the reach from the start to the table block),
with the colour channels among the regressors and with them held at their mean (not regressors).
"""

import sys
from pathlib import Path

import numpy as np

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.learn import init_user
from itmcd_cli.model import dynamics, starhmm

work = Path(sys.argv[1])
ds = read_demoset(work / "demos/pool_red_blueheld")
task = init_user.read_task(work / "tasks/edge_addition/RB_held.yaml")
per_demo, _ = init_user.step_of_time(ds, task, "demos")
hyper = {**starhmm.DEFAULT_HYPER, "ridge": 0.01}
pool = [starhmm.Steps(d.states[:-1], d.actions[:-1], d.states[1:], None) for d in ds.demos]
scales = starhmm.Scales.of(pool, hyper)
S, A, S1 = starhmm.stacked(pool)
step = np.concatenate([st[:-1] for st in per_demo])
demo = np.concatenate([np.full(len(st) - 1, i) for i, st in enumerate(per_demo)])
blue = read_demoset(work / "demos/corr_blue").demos[0]
reach = (blue.states[:45], blue.actions[:45], blue.states[1:46])
colour = [ds.state_names.index(c) for c in ("r", "g", "b")]


def fit(S, S1, w):
    return dynamics.fit_dynamics(S, A, S1, w, floor=scales.floor, ridge=0.01, offset=False, col_scale=scales.col_scale)


for tag, held in (("colour a regressor", False), ("colour held at its mean", True)):
    S_, S1_, R = S.copy(), S1.copy(), [x.copy() for x in reach]
    if held:
        mu = S[:, colour].mean(axis=0)
        for X in (S_, S1_, R[0], R[2]):
            X[:, colour] = mu
    for k, name in enumerate(s["name"] for s in task["steps"]):
        cv = 0.0
        for d in np.unique(demo[step == k]):
            out = (step == k) & (demo == d)
            dyn = fit(S_, S1_, ((step == k) & (demo != d)).astype(float))
            cv += dynamics.log_emission([dyn], S_[out], A[out], S1_[out]).sum()
        full = fit(S_, S1_, (step == k).astype(float))
        print(f"{tag:24s} {name:10s} held-out {cv:9.0f}  blue reach {dynamics.log_emission([full], *R).sum():8.0f}")
