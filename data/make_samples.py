"""Make the shipped recordings (seeded). See data/README.md.

- data/sample/: one block-sorting demonstration as a ROS 2 MCAP recording and as CSV, with mappings
  (the ingest example).
- data/blocksort/: the node-addition experiment of `make demo`: a pool of 4 red, 4 green and 4 blue
  sorting demonstrations, one test demonstration per colour, and the task specs of models R, RG, RGB.
- data/push/tasks/: the task specs of the pushing domain (`itmcd sim push`): push.yaml (reach -> push ->
  retract) and push-press.yaml (with the press step before retract).

Run: .venv/bin/python data/make_samples.py
"""

from __future__ import annotations

import shutil
from pathlib import Path

from itmcd_cli.experiments.reproduce import task_spec
from itmcd_cli.experiments.sametask import task_spec as push_task_spec
from itmcd_cli.io.files import dump_yaml
from itmcd_cli.sim import blocksort, write_dataset

HERE = Path(__file__).resolve().parent
SEED = 2018


def main() -> None:
    sample = HERE / "sample"
    shutil.rmtree(sample, ignore_errors=True)
    episode = blocksort.generate("red", 1, SEED)
    write_dataset(sample / "mcap", episode, domain="blocksort", fmt="mcap")
    write_dataset(sample / "csv", episode, domain="blocksort", fmt="csv")

    root = HERE / "blocksort"
    shutil.rmtree(root, ignore_errors=True)
    pool = [ep for k, c in enumerate(("red", "green", "blue")) for ep in blocksort.generate(c, 4, SEED + 1 + k)]
    write_dataset(root / "pool", pool, domain="blocksort", fmt="mcap")
    for k, c in enumerate(("red", "green", "blue")):
        test = blocksort.generate(c, 1, SEED + 11 + k)
        test = [ep.segment(0, len(ep), id=f"test_{c}") for ep in test]
        write_dataset(root / f"test_{c}", test, domain="blocksort", fmt="mcap")
    tasks = root / "tasks"
    tasks.mkdir()
    for name, cols in (("R", ["red"]), ("RG", ["red", "green"]), ("RGB", ["red", "green", "blue"])):
        (tasks / f"{name}.yaml").write_text(dump_yaml(task_spec(cols)))
    push_tasks()
    print(f"wrote {sample}, {root} and {HERE / 'push' / 'tasks'}")


def push_tasks() -> None:
    tasks = HERE / "push" / "tasks"
    shutil.rmtree(tasks, ignore_errors=True)
    tasks.mkdir(parents=True)
    (tasks / "push.yaml").write_text(dump_yaml(push_task_spec()))
    (tasks / "push-press.yaml").write_text(dump_yaml(push_task_spec("press")))


if __name__ == "__main__":
    main()
