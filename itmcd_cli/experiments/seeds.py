"""Fig. 6 decisions over several seeds (``make reproduce-seeds``) and over a range of hyper-parameters
(``make reproduce-sensitivity``): runs :mod:`itmcd_cli.experiments.reproduce` and tabulates decisions and margins.

Run: ``python -m itmcd_cli.experiments.seeds --seeds 0 1 2 3 4 --out results/seeds``
     ``python -m itmcd_cli.experiments.seeds --sensitivity --seeds 0 --out results/sensitivity``
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from itmcd_cli import api
from itmcd_cli.experiments import reproduce

PAPER = {"node_addition": {"red": "R", "green": "RG", "blue": "RGB"},
         "node_modification": {"left_model_right_demo": "LR", "right_model_left_demo": "LR"},
         "edge_addition": {"blue_from_table": "RB"}}
DECISIONS = [(exp, key) for exp, d in PAPER.items() for key in d]
# each varies one hyper-parameter of the base configuration
SENSITIVITY = [{"cov_floor": 0.001}, {"cov_floor": 0.1}, {"l2": 0.1}, {"l2": 10.0}]


def run_one(seed: int, out: Path, hyper: dict, penalty: str, criterion: str, jobs: int) -> dict:
    return reproduce.run_seed(seed, out, hyper=hyper, penalty=penalty, criterion=criterion, jobs=jobs,
                              pictures=False)


def table(rows: list[tuple[str, dict]], criterion: str) -> str:
    """Markdown: one row per run, one column per decision, ``label (margin)``; mismatches marked."""
    head = "| run | " + " | ".join(f"{exp.replace('_', ' ')}: {key}" for exp, key in DECISIONS) + " | matches |"
    lines = [head, "|" + "---|" * (len(DECISIONS) + 2), "| paper | " + " | ".join(
        PAPER[exp][key] for exp, key in DECISIONS) + " | |"]
    for name, s in rows:
        cells, hits = [], 0
        for exp, key in DECISIONS:
            label = s["fig6"][exp][key]
            m = s["margins"][key][criterion]
            ok = label == PAPER[exp][key]
            hits += ok
            cells.append(f"{label if ok else f'**{label}**'} ({m['selected']}, {m['margin']})")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {hits}/{len(DECISIONS)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", type=Path, default=Path("results/seeds"))
    ap.add_argument("--preset", default=None, choices=list(api.PRESETS), help="default: recommended")
    ap.add_argument("--hyper", action="append", default=[], help="hyper-parameters on top of the preset's (JSON "
                    "object or KEY=VALUE, repeatable)")
    ap.add_argument("--penalty", default=None, choices=api.PENALTIES, help="default: the preset's")
    ap.add_argument("--criterion", default=None, choices=api.CRITERIA, help="default: the preset's")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--sensitivity", action="store_true", help="vary cov_floor and l2 around --hyper")
    a = ap.parse_args(argv)
    conf = api.get_preset(a.preset)
    base = {**conf.hyper, **api.parse_hyper(a.hyper)}
    a.criterion, a.penalty = a.criterion or conf.criterion, a.penalty or conf.penalty
    rows = []
    configs = [("base", base)] + ([(json.dumps(v), {**base, **v}) for v in SENSITIVITY] if a.sensitivity else [])
    for cname, hyper in configs:
        for seed in a.seeds:
            tag = f"seed{seed}" if not a.sensitivity else f"{'-'.join(f'{k}{v}' for k, v in hyper.items())}_seed{seed}"
            s = run_one(seed, a.out / tag, hyper, a.penalty, a.criterion, a.jobs)
            rows.append((f"{cname} seed {seed}" if a.sensitivity else f"seed {seed}", s))
    title = "Sensitivity of the Fig. 6 decisions" if a.sensitivity else "Fig. 6 decisions by seed"
    text = (f"# {title}\n\nconfiguration: hyper {json.dumps(base)}, penalty {a.penalty}, criterion {a.criterion}; "
            f"cells: outcome (selected candidate, {a.criterion.upper()} margin to the runner-up); "
            f"**bold** = differs from the paper.\n\n" + table(rows, a.criterion))
    for other in (c for c in api.CRITERIA if c != a.criterion):
        text += f"\nThe same runs decided by {other.upper()} (margins in {other.upper()}):\n\n" + table(
            [(n, {**s, "fig6": _refig(s, other)}) for n, s in rows], other)
    text += "\nrun time per seed (s): " + ", ".join(f"{n}: {s['seconds']}" for n, s in rows) + "\n"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / ("sensitivity.md" if a.sensitivity else "seeds.md")).write_text(text)
    (a.out / "runs.json").write_text(json.dumps([{"run": n, **s} for n, s in rows], indent=2) + "\n")
    print(text)
    return 0


def _refig(summary: dict, criterion: str) -> dict:
    """Fig. 6 labels had ``criterion`` decided: relabel from the recorded per-criterion selections."""
    out = json.loads(json.dumps(summary["fig6"]))
    for exp, key in DECISIONS:
        chosen = summary["margins"][key][criterion]["selected"]
        if exp == "node_addition":
            out[exp][key] = chosen
        else:
            out[exp][key] = summary["labels"][key].get(chosen, "?")
    return out


if __name__ == "__main__":
    sys.exit(main())
