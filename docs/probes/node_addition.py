"""Exploratory (docs/results.md, round 6 and "Edge addition: what the data support"): why R explains a green demo.

    python -m itmcd_cli.experiments.seeds --seeds 54 60 --out /tmp/f6 --jobs 2
    python docs/probes/node_addition.py /tmp/f6 54 60

For each seed (a run folder of ``experiments.seeds``) and each test demo (red, green, blue), under the given
models R, RG, RGB: the Viterbi path's log-probability split into emissions and transitions, the path's runs,
and at each hand-over the leaving node's termination and the entered node's initiation probability. Then the
node-addition decisions (AIC, as Fig. 6a) with the nodes' covariances as fitted (in sample) and replaced by
their leave-one-demo-out residual covariance (each node refitted on its labelled segments of the other pool
demos, floored as in the fit), and the count of decisions as in the paper under each.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.special import expit

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.task import n_params

PAPER = {"red": "R", "green": "RG", "blue": "RGB"}


def heldout_covariances(model, pool):
    """The model with each node's Sigma from leave-one-demo-out residuals on its labelled pool segments."""
    hyper, names = starhmm.hyper_of(model), [nd.name for nd in model.nodes]
    steps = starhmm.prepare(model, pool.demos)
    label = np.concatenate([[pool.label_names[i] if i >= 0 else "" for i in d.labels[:-1]] for d in pool.demos])
    scales = starhmm.Scales.of(steps, hyper)
    S, A, S1 = starhmm.stacked(steps)
    onehot = np.stack([(label == nm).astype(float) for nm in names], 1)
    demo_of = np.repeat(np.arange(len(steps)), [st.N for st in steps])
    resid = [[] for _ in names]
    for d in range(len(steps)):
        dyns, _ = dynamics.fit_dynamics_nodes(S, A, S1, onehot * (demo_of != d)[:, None], floor=scales.floor,
                                              ridge=hyper["ridge"], offset=hyper["offset"], col_scale=scales.col_scale)
        for i, f in enumerate(dyns):
            idx = (demo_of == d) & (onehot[:, i] > 0)
            if f is not None and idx.any():
                resid[i].append(S1[idx] - f.mean(S[idx], A[idx]))
    nodes = []
    for i, nd in enumerate(model.nodes):
        if resid[i]:
            r = np.vstack(resid[i])
            nd = replace(nd, dynamics=replace(nd.dynamics, Sigma=dynamics.floor_covariance(r.T @ r / len(r),
                                                                                          scales.floor)))
        nodes.append(nd)
    return model.with_(nodes=tuple(nodes))


def viterbi(model, ds):
    steps = starhmm.prepare(model, ds.demos)
    return steps, starhmm.viterbi(model.nodes, starhmm.fsa_structure(model), steps)


runs = Path(sys.argv[1])
hits = {"in sample": 0, "held out": 0}
for seed in map(int, sys.argv[2:]):
    work = runs / f"seed{seed}" / "work" / f"seed{seed}"
    pool = read_demoset(work / "demos" / "pool_rgb")
    models = {n: read_model(work / "models" / "node_addition" / n / "model.yaml") for n in PAPER.values()}
    held = {n: heldout_covariances(m, pool) for n, m in models.items()}
    print(f"seed {seed}")
    for colour, want in PAPER.items():
        ds = read_demoset(work / "demos" / f"test_{colour}")
        in_sample = {}
        for name, m in models.items():
            names = [nd.name for nd in m.nodes]
            (st,), ((path, lp),) = viterbi(m, ds)
            in_sample[name] = lp
            emit = starhmm.phase_inputs(m.nodes, st)[0][np.arange(st.N), path].sum()
            runs_ = [names[path[0]]] + [names[b] for a, b in zip(path[:-1], path[1:], strict=True) if a != b]
            hand = [f"{names[path[t - 1]]}->{names[path[t]]} term {expit(m.nodes[path[t - 1]].term @ st.Phi[t]):.3g} "
                    f"init {expit(m.nodes[path[t]].init @ st.Phi[t]):.3g}"
                    for t in range(1, st.N) if path[t] != path[t - 1]]
            print(f"  {colour:5s} {name:3s} {lp:9.1f} = emissions {emit:9.1f} + transitions {lp - emit:6.1f}  "
                  f"{'-'.join(runs_)}  [{'; '.join(hand)}]")
        held_ll = {n: sum(v for _, v in viterbi(m, ds)[1]) for n, m in held.items()}
        for tag, ms, ll in (("in sample", models, in_sample), ("held out", held, held_ll)):
            aic = {n: 2 * n_params(m) - 2 * ll[n] for n, m in ms.items()}
            pick = min(aic, key=aic.get)
            hits[tag] += pick == want
            print(f"  {colour:5s} covariances {tag}: Viterbi " + ", ".join(f"{n} {v:.1f}" for n, v in ll.items())
                  + f"; AIC picks {pick} (paper {want})")
print("decisions as in the paper:", hits, "of", 3 * (len(sys.argv) - 2))
