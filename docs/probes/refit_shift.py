"""Exploratory probe of session 2026-12-15 (docs/results.md "Round 3 results"), kept for the next session:
re-decides the selections of a `make reproduce-fresh ROUND=3` work directory (default out/fresh3) from the
saved candidates, with a refit shift term added to each candidate's mixed score. Not part of the product.

  python docs/probes/refit_shift.py sametask out/fresh3/sametask
  python docs/probes/refit_shift.py pouring out/fresh3 10 11 12
  python docs/probes/refit_shift.py fig6 out/fresh3/fig6

The shift term: a refit also pays for how far it moves each existing node's mean dynamics on the
prior demos' steps that node explained: sum_t dmu_t' Sigma_old^-1 dmu_t (score units), dmu_t the change of
A s + B a (+ c) -- the shift term of a Laplace update from the old posterior, which the determinant-only price
(laplace) leaves out."""
import collections
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from itmcd_cli import api
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.model import starhmm
from itmcd_cli.select import selection


def shift_cost(base, cand, prior_dir):
    ds = read_demoset(Path(prior_dir))
    steps = starhmm.prepare(base, ds.demos)
    paths = [p for p, _ in starhmm.viterbi(base.nodes, starhmm.fsa_structure(base), steps)]
    new = {nd.id: nd for nd in cand.nodes}
    out = 0.0
    for i, nd in enumerate(base.nodes):
        if nd.id not in new or nd.id not in cand.refit.get("share", {}):
            continue
        d0, d1 = nd.dynamics, new[nd.id].dynamics
        P = np.linalg.inv(d0.Sigma)
        for st, p in zip(steps, paths, strict=True):
            m = p == i
            if not m.any():
                continue
            dmu = st.S[m] @ (d1.A - d0.A).T + st.A[m] @ (d1.B - d0.B).T
            if d1.c is not None or d0.c is not None:
                dmu = dmu + ((d1.c if d1.c is not None else 0) - (d0.c if d0.c is not None else 0))
            out += float(np.einsum("ti,ij,tj->", dmu, P, dmu))
    return out

def decide(t, extra, price):
    t = t if price == "laplace" else dataclasses.replace(t, refit_shares=None)
    sc = {m: t.score(m, "mixed") + extra[m] for m in t.models}
    return min(sc, key=lambda m: (sc[m], t.k[m], m != "no-update", m))

def costs(cdir, prior_dir):
    cands = {m.name: m for m in api.read_candidates(cdir)}
    base = cands["no-update"]
    return {m: (shift_cost(base, c, prior_dir) if c.refit else 0.0) for m, c in cands.items()}

kind = sys.argv[1]
if kind == "pouring":
    root = Path(sys.argv[2])
    for s in sys.argv[3:]:
        d = json.load(open(root / 'pouring' / f'seed{s}.json'))
        cnt = {p: collections.Counter() for p in ("refit", "laplace")}
        for r in d['per_dataset']:
            ds = root / f'pouring-ds{s}' / 'datasets' / r['dataset']
            t = selection.read_scores_csv(ds / 'select' / 'scores.csv')
            ex = costs(ds / 'candidates', ds / 'initial')
            for p in cnt:
                cnt[p][r['candidate_classes'][decide(t, ex, p)]] += 1
        print('seed', s, {p: dict(c) for p, c in cnt.items()}, flush=True)
elif kind == "sametask":
    for k in ("same", "new"):
        res = collections.Counter()
        for sd in sorted(Path(sys.argv[2]).glob('seed*')):
            t = selection.read_scores_csv(sd / f'select_{k}' / 'scores.csv')
            ex = costs(sd / f'cands_{k}', sd / 'demos' / 'init')
            for p in ("refit", "laplace"):
                res[p] += 'add' in decide(t, ex, p)
        print(k, 'grew (of 10) with the shift term:', dict(res), flush=True)

if kind == "fig6":
    PAPER = {"left_model_right_demo": "LR", "right_model_left_demo": "LR", "blue_from_table": "RB"}
    WHERE = {"left_model_right_demo": ("node_modification", "L_right", "pool_left"),
             "right_model_left_demo": ("node_modification", "R_left", "pool_right"),
             "blue_from_table": ("edge_addition", "RB_held_blue", "pool_red_blueheld")}
    hits = collections.Counter()
    n = 0
    for sd in sorted(p for p in Path(sys.argv[2]).glob('seed*') if p.is_dir()):
        s = json.load(open(sd / f'summary_{sd.name}.json'))
        w = sd / 'work' / sd.name
        for key, (exp, cname, pool) in WHERE.items():
            t = selection.read_scores_csv(sd / exp / key / 'scores.csv')
            ex = costs(w / 'candidates' / cname, w / 'demos' / pool)
            lab = s['labels'][key]
            n += 1
            for p in ("refit", "laplace"):
                hits[p + "+shift"] += lab[decide(t, ex, p)] == PAPER[key]
                hits[p] += lab[decide(t, {m: 0.0 for m in t.models}, p)] == PAPER[key]
    print('fig6 correct-based decisions as the paper, of', n, dict(hits), flush=True)
