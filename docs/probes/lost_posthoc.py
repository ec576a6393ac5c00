# Exploratory (docs/results.md "Held-out lost calibration"): python docs/probes/lost_posthoc.py results/rollouts.json
"""Post hoc: each rollout cell's outcomes under the in-sample and held-out lost thresholds (both - margin).
Episodes are run once with no lost stop; an episode is lost under threshold t if 2 consecutive steps' best
emission fall below t before it ends (deterministic executor: identical up to the stop)."""
import json, sys
from pathlib import Path
import numpy as np
from itmcd_cli.io.model_file import read_model
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.model.execute import ActionLimits, execute, lowest_best_emission, heldout_lowest_best_emission, LOST_STEPS
from itmcd_cli.sim.env import ENVIRONMENTS
from itmcd_cli.model.task import check_demos

res = json.load(open(sys.argv[1]))
margin = float(sys.argv[2]) if len(sys.argv) > 2 else 50.0
E, first = res["episodes"], res["episode_seed"]
def lost_at(best, t):
    below = best < t
    for k in range(LOST_STEPS - 1, len(best)):
        if below[k - LOST_STEPS + 1:k + 1].all(): return k
    return None
tot = {"in": 0, "ho": 0, "none": 0}
for case in res["cases"]:
    print("##", case["experiment"], case["case"])
    for mdl in case["models"]:
        m = read_model(Path(mdl["path"]))
        train = []
        for t in m.trained_on:
            ds = read_demoset(Path(t["path"])); train += [d for d in ds.demos if d.steps >= 2]
        t_in = lowest_best_emission(m, train) - margin
        t_ho = heldout_lowest_best_emission(m, train) - margin
        limits = ActionLimits.of((d.actions for d in train), m)
        row = [f"{mdl['name']:>16} {mdl['role']:>8} thr in {t_in:8.1f} ho {t_ho:8.1f}"]
        for scen in mdl["results"]:
            env = ENVIRONMENTS["blocksort"](40.0)
            eps = execute(m, env, scen, list(range(first, first + E)), lost_threshold=-np.inf, limits=limits)
            out = {}
            for key, t in (("in", t_in), ("ho", t_ho), ("none", -np.inf)):
                succ = sum(1 for e in eps if e.end == "success" and lost_at(e.max_log_emit, t) is None)
                out[key] = succ
            reported = round(mdl["results"][scen]["success_rate"] * E)
            row.append(f"{scen}: rep {reported} in {out['in']} ho {out['ho']} none {out['none']}")
        print("  ", " | ".join(row), flush=True)
