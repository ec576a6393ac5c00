"""Exploratory: `init --method gmm --components auto` with `merge_primitives` on generated push demo sets.

    python docs/probes/merge_push.py [n=DEMOS] [fwd] [SEED ...]     (default: 4 demos, seeds 0-9)

Per seed (operator alice / bob / carol by seed mod 3, demos ``reach.generate(op, n, 1000 seed + 1)``):
GMM components, segment types, merges, nodes, demos whose sequence revisits a node, and the most used
node of each labelled phase (reach, push, retract). docs/choices.md 21 quotes its output.
"""

import sys

import numpy as np

from itmcd_cli import api
from itmcd_cli.learn.init_gmm import init_gmm, per_step_nodes
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.sim import reach

args = sys.argv[1:]
n = next((int(a[2:]) for a in args if a.startswith("n=")), 4)
structure = "forward" if "fwd" in args else "all"
seeds = [int(a) for a in args if a.isdigit()] or list(range(10))
hyper = {**api.get_preset(None).hyper, "merge_primitives": True}
nodes, good = [], []
for seed in seeds:
    op = ("alice", "bob", "carol")[seed % 3]
    eps = reach.generate(op, n, 1000 * seed + 1)
    ds = DemoSet(reach.STATE_NAMES, reach.ACTION_NAMES, 10.0, tuple(Demo(e.id, e.t, e.states, e.actions) for e in eps))
    model, _, summ = init_gmm(ds, "g", rng=np.random.default_rng(seed), components="auto", hyper=hyper,
                              structure=structure)
    seqs = list(summ["sequences"].values())
    node = np.concatenate(per_step_nodes(model, ds.demos))
    lab = np.concatenate([np.array(e.labels[:-1]) for e in eps])
    main = [int(np.bincount(node[lab == ph]).argmax()) for ph in ("reach", "push", "retract")]
    nodes.append(summ["nodes"])
    good.append(main == [0, 1, 2])
    revisits = sum(len(q) != len(set(q)) for q in seqs)
    print(seed, op, "components", summ["components"], "types", summ["segment_types"], "merges", len(summ["merges"]),
          "nodes", summ["nodes"], "revisiting demos", revisits, "phases", main, flush=True)
print(f"3 nodes in {sum(k == 3 for k in nodes)} of {len(nodes)}; phases one per node in {sum(good)} of {len(good)}")
