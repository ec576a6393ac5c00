"""Exploratory (docs/results.md "Probes after round 30"): action-by-state regressors for the distance channels.

    python -m itmcd_cli.experiments.seeds --seeds 172 --out /tmp/f6 --jobs 2
    python docs/probes/bilinear_cv.py /tmp/f6/seed172/work/seed172

A distance to a bin changes by u(e) . de, bilinear in the state and the action. On the edge-addition pool,
each labelled node's increments regressed (ridge 0.01 on standardised regressors, an intercept, no covariance
floor: a rough check, not the product's fit) on [s, a] without the colour, and on [s, a, a_xy x s_pos] (the
gripper's two action channels times the 8 position and distance channels): the leave-one-segment-out
log-likelihood, and each node's on the corrective blue demo's carry (its `sort_blue`-labelled steps; the
first 20 and all).
"""

import sys
from pathlib import Path

import numpy as np

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.learn import init_user

work = Path(sys.argv[1])
ds = read_demoset(work / "demos/pool_red_blueheld")
task = init_user.read_task(work / "tasks/edge_addition/RB_held.yaml")
per_demo, _ = init_user.step_of_time(ds, task, "demos")
names = [s["name"] for s in task["steps"]]
colour = [ds.state_names.index(c) for c in ("r", "g", "b")]
where = [ds.state_names.index(c) for c in ("e_x", "e_y", "b_x", "b_y", "d_red", "d_green", "d_blue", "d_block")]
moving = [i for i in range(len(ds.state_names)) if i not in colour]


def design(S, A, bilinear):
    S = S.copy()
    S[:, colour] = 0.0
    cols = [S, A] + ([(A[:, :2, None] * S[:, None, where]).reshape(len(S), -1)] if bilinear else [])
    return np.hstack(cols)


def fit(X, Y, w, lam=0.01):
    sd = X.std(axis=0)
    sd[sd == 0] = 1.0
    Z = np.c_[X / sd, np.ones(len(X))]
    G = (Z * w[:, None]).T @ Z
    G[np.arange(len(sd)), np.arange(len(sd))] += lam * w.sum()
    C = np.linalg.solve(G, (Z * w[:, None]).T @ Y)
    R = Y - Z @ C
    return sd, C, (R * w[:, None]).T @ R / w.sum() + 1e-10 * np.eye(Y.shape[1])


def loglik(model, X, Y):
    sd, C, Sig = model
    R = Y - np.c_[X / sd, np.ones(len(X))] @ C
    L = np.linalg.cholesky(Sig)
    z = np.linalg.solve(L, R.T)
    return float(-0.5 * (z * z).sum() - len(X) * (np.log(np.diag(L)).sum() + 0.5 * Y.shape[1] * np.log(2 * np.pi)))


S = np.vstack([d.states[:-1] for d in ds.demos])
A = np.vstack([d.actions[:-1] for d in ds.demos])
Y = np.vstack([np.diff(d.states, axis=0) for d in ds.demos])[:, moving]
step = np.concatenate([st[:-1] for st in per_demo])
demo = np.concatenate([np.full(len(st) - 1, i) for i, st in enumerate(per_demo)])
corr = read_demoset(work / "demos/corr_blue")
blue = corr.demos[0]
carry = np.flatnonzero(blue.labels[:-1] == list(corr.label_names).index("sort_blue"))
bS, bA, bY = blue.states[:-1][carry], blue.actions[:-1][carry], np.diff(blue.states, axis=0)[carry][:, moving]
for bilinear in (False, True):
    X = design(S, A, bilinear)
    for k, name in enumerate(names):
        cv = 0.0
        for d in np.unique(demo[step == k]):
            out = (step == k) & (demo == d)
            cv += loglik(fit(X, Y, ((step == k) & (demo != d)).astype(float)), X[out], Y[out])
        node = fit(X, Y, (step == k).astype(float))
        first = loglik(node, design(bS[:20], bA[:20], bilinear), bY[:20])
        whole = loglik(node, design(bS, bA, bilinear), bY)
        print(f"bilinear={bilinear!s:5} {name:9s} held-out {cv:9.0f}  carry first 20 {first:9.0f}  whole {whole:9.0f}")
