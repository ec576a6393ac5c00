"""Make the shipped example (seeded): a known 3-node chain model and 4 demos sampled from it.

Writes data/example/model.yaml and data/example/demos/ (an itmcd demo set). See data/README.md.
Run: .venv/bin/python data/make_example.py
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from itmcd_cli.io.demoset import write_demoset
from itmcd_cli.io.files import output_dir
from itmcd_cli.io.model_file import write_model
from itmcd_cli.model.demos import DemoSet
from itmcd_cli.model.sample import example_chain, example_demos

SEED = 20180521
HERE = Path(__file__).resolve().parent / "example"


def main() -> None:
    rng = np.random.default_rng(SEED)
    model = example_chain()
    model = model.with_(provenance={"tool": "itmcd", "script": "data/make_example.py", "seed": SEED})
    demos, _ = example_demos(4, rng, ids="chain_{i:03d}")
    demos = [replace(d, source={"sampled": "example_chain"}) for d in demos]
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
