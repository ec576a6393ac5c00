"""Make the shipped example (seeded): a known 3-node chain model and 4 demos sampled from it.

Writes data/example/model.yaml and data/example/demos/ (an itmcd demo set). See data/README.md.
Run: .venv/bin/python data/make_example.py
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from itmcd_cli.formats import Demo, DemoSet, output_dir, write_demoset
from itmcd_cli.model import write_model
from itmcd_cli.sample import example_chain, sample_demo
from itmcd_cli.starhmm import fsa_structure

SEED = 20180521
HERE = Path(__file__).resolve().parent / "example"


def main() -> None:
    rng = np.random.default_rng(SEED)
    model = example_chain()
    model = model.with_(provenance={"tool": "itmcd", "script": "data/make_example.py", "seed": SEED})
    structure = fsa_structure(model)
    demos = []
    for i in range(4):
        s0 = rng.normal(0.0, 0.02, size=2)
        s, a, _ = sample_demo(model, structure, s0, 400, rng, stop_at=2)
        demos.append(Demo(f"chain_{i:03d}", np.arange(len(s)) / 10.0, s, a, source={"sampled": "example_chain"}))
    ds = DemoSet(model.state_names, model.action_names, 10.0, tuple(demos),
                 provenance={"script": "data/make_example.py", "seed": SEED})
    if HERE.exists():
        shutil.rmtree(HERE)
    with output_dir(HERE) as tmp:
        write_model(tmp / "model.yaml", model)
        (tmp / "demos").mkdir()
        write_demoset(tmp / "demos", ds)
    print(f"wrote {HERE}")


if __name__ == "__main__":
    main()
