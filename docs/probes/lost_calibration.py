"""Exploratory (docs/results.md "Held-out lost calibration"): the in-sample and the held-out `lost` thresholds.

    PYTHONHASHSEED=0 python docs/probes/lost_calibration.py results/rollouts.json [MARGIN]

For every model of a rollouts run: both thresholds (the lowest best-node emission of the training demos in sample,
and with each demo left out of its nodes' fit; each minus MARGIN, default 50 nats), then per scenario

- the successes under each threshold and under none, from one run of the episodes without a stop (the executor
  is deterministic, so an episode is the same up to where a threshold would stop it);
- for the selected model, how many of 20 new demonstrator demos of the scenario each threshold flags (2
  consecutive steps below it): in sample, held out, and the minimum of both (what `api.rollout` uses).
"""

import json
import sys
from pathlib import Path

import numpy as np

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model.execute import (
    LOST_STEPS,
    ActionLimits,
    execute,
    heldout_lowest_best_emission,
    lowest_best_emission,
)
from itmcd_cli.model.tracking import Tracker
from itmcd_cli.sim import blocksort
from itmcd_cli.sim.env import ENVIRONMENTS


def flagged_at(best: np.ndarray, t: float) -> int | None:
    """The step at which ``LOST_STEPS`` consecutive best emissions below ``t`` end, or None."""
    below = best < t
    return next((k for k in range(LOST_STEPS - 1, len(best)) if below[k - LOST_STEPS + 1:k + 1].all()), None)


res = json.loads(Path(sys.argv[1]).read_text())
margin = float(sys.argv[2]) if len(sys.argv) > 2 else 50.0
seeds = list(range(res["episode_seed"], res["episode_seed"] + res["episodes"]))
for case in res["cases"]:
    print("##", case["experiment"], case["case"])
    for mdl in case["models"]:
        m = read_model(Path(mdl["path"]))
        train = [d for t in m.trained_on for d in read_demoset(Path(t["path"])).demos if d.steps >= 2]
        t_in = lowest_best_emission(m, train) - margin
        t_ho = heldout_lowest_best_emission(m, train) - margin
        limits = ActionLimits.of((d.actions for d in train), m)
        row = [f"{mdl['name']:>16} {mdl['role']:>8} threshold in {t_in:8.1f} held out {t_ho:8.1f}"]
        for scen in mdl["results"]:
            eps = execute(m, ENVIRONMENTS["blocksort"](40.0), scen, seeds, limits=limits)
            ok = {k: sum(e.end == "success" and flagged_at(e.max_log_emit, t) is None for e in eps)
                  for k, t in (("in", t_in), ("held out", t_ho), ("min", min(t_in, t_ho)), ("none", -np.inf))}
            cell = f"{scen}: " + " ".join(f"{k} {v}" for k, v in ok.items())
            if mdl["role"] == "selected":
                tracker = Tracker(m, demonstrated=False)  # the executor's emission: the lost threshold's
                bests = [tracker.replay(e.states, e.actions).log_emit.max(axis=1)
                         for e in blocksort.generate(scen, 20, 777000 + hash(scen) % 1000)]
                flags = [sum(flagged_at(b, t) is not None for b in bests) for t in (t_in, t_ho, min(t_in, t_ho))]
                cell += f" | new demos flagged in {flags[0]} held out {flags[1]} min {flags[2]} of 20"
            row.append(cell)
        print("  ", " | ".join(row), flush=True)
