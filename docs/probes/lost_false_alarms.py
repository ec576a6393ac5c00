# Exploratory (docs/results.md "Held-out lost calibration"): PYTHONHASHSEED=0 python docs/probes/lost_false_alarms.py results/rollouts.json
"""Share of new demonstrator demos (never trained on) that each lost threshold would flag (2 consecutive steps
below it): in-sample min - 50, held-out min - 50, min of both - 50."""
import json, sys
from pathlib import Path
import numpy as np
from itmcd_cli.io.model_file import read_model
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.model.execute import lowest_best_emission, heldout_lowest_best_emission, LOST_STEPS
from itmcd_cli.model.tracking import Tracker
from itmcd_cli.sim import blocksort
res = json.load(open(sys.argv[1]))
N = 20
def flagged(best, t):
    below = best < t
    return any(below[k - LOST_STEPS + 1:k + 1].all() for k in range(LOST_STEPS - 1, len(best)))
cells = []
for case in res["cases"]:
    for mdl in case["models"]:
        if mdl["role"] != "selected": continue
        m = read_model(Path(mdl["path"]))
        train = []
        for t in m.trained_on:
            ds = read_demoset(Path(t["path"])); train += [d for d in ds.demos if d.steps >= 2]
        t_in = lowest_best_emission(m, train) - 50; t_ho = heldout_lowest_best_emission(m, train) - 50
        tr = Tracker(m)
        out = []
        for scen in mdl["results"]:
            eps = blocksort.generate(scen, N, 777000 + hash(scen) % 1000)
            bests = [tr.replay(e.states, e.actions).log_emit.max(axis=1) for e in eps]
            f = [sum(flagged(b, t) for b in bests) for t in (t_in, t_ho, min(t_in, t_ho))]
            out.append(f"{scen}: in {f[0]} ho {f[1]} min {f[2]} /{N}")
        print(case["experiment"], case["case"], mdl["name"], f"thr {t_in:.1f} {t_ho:.1f}", " | ".join(out), flush=True)
