"""Exploratory (docs/results.md "Edge addition: what the data support"): the edge-addition candidates of Fig. 6
scored on the corrective demo they were fitted on and on new blue-from-table demos of the same demonstrator.

    python -m itmcd_cli.experiments.seeds --seeds 0 4 51 --out /tmp/f6 --jobs 2
    python docs/probes/edge_heldout.py /tmp/f6 0 4 51

For each seed (a run folder of ``experiments.seeds``): the label each candidate's FSA gets (RB, RB*, R/B, other),
and, for every candidate (identical FSAs score alike), its Viterbi log-likelihood on the corrective demo (in
sample) and summed over 5
new demos of scenario ``blue`` (simulator seed 1000 * seed + 777, never used by the experiment). In sample is
what selection sees; held out is what the candidate would explain next time.
"""

import json
import sys
from pathlib import Path

from itmcd_cli import api
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.model_file import read_model
from itmcd_cli.select import scoring

MAPPING = Path(__file__).resolve().parents[2] / "data" / "blocksort" / "pool" / "mapping.yaml"


def total(model, ds) -> float:
    return sum(d.viterbi_loglik for d in scoring.score_model(model, ds).demos)


runs = Path(sys.argv[1])
for seed in map(int, sys.argv[2:]):
    run = runs / f"seed{seed}"
    summary = json.loads((run / f"summary_seed{seed}.json").read_text())
    labels = summary["labels"]["blue_from_table"]
    work = run / "work" / f"seed{seed}"
    cands = work / "candidates" / "RB_held_blue"
    rec = api.simulate("blocksort", "blue", n=5, seed=seed * 1000 + 777, out=run / "heldout" / "rec", force=True)
    api.ingest(sorted(Path(rec).glob("*.mcap")), mapping=MAPPING, out=run / "heldout" / "demos", force=True)
    corr, held = read_demoset(work / "demos" / "corr_blue"), read_demoset(run / "heldout" / "demos")
    report = json.loads((run / "edge_addition" / "blue_from_table" / "report.json").read_text())
    print(f"seed {seed}: selected {report['selected']} ({summary['fig6']['edge_addition']['blue_from_table']}); "
          f"RB reachable by: {[c for c, lab in labels.items() if lab == 'RB'] or 'no candidate'}")
    rows = []
    for c, lab in labels.items():
        m = read_model(cands / c / "model.yaml")
        rows.append((total(m, held), total(m, corr), c, lab))
    for h, i, c, lab in sorted(rows, reverse=True):
        print(f"  {c:14s} {lab:6s} in sample {i:9.1f}   held out (5 demos) {h:9.1f}")
