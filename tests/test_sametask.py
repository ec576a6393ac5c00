"""The same-task / new-sub-task experiment (itmcd_cli.experiments.sametask) on one small case, end to end
through the API (simulate -> MCAP -> ingest -> init user -> correct -> select)."""

from __future__ import annotations

import json

import yaml

from itmcd_cli.experiments import sametask


def test_task_spec():
    spec = sametask.task_spec("press")
    assert [s["name"] for s in spec["steps"]] == ["reach", "push", "press", "retract"]
    assert spec["edges"] == [["reach", "push"], ["push", "press"], ["press", "retract"]]
    assert sametask.operators_of(0) == ("alice", "bob") and sametask.operators_of(2) == ("carol", "alice")


def test_one_case_json_and_the_new_subtask_grows(tmp_path):
    doc = sametask.run([0], tmp_path / "res", tmp_path / "work", jobs=2, gmm=False)
    saved = json.loads((tmp_path / "res" / "sametask.json").read_text())
    assert saved == json.loads(json.dumps(doc))
    assert (tmp_path / "res" / "sametask.md").read_text().startswith("# same task")
    case = saved["cases"][0]
    assert case["base_operator"] == "alice" and case["other_operator"] == "bob"
    assert case["init_user"]["fsa"]["nodes"] == ["push", "reach", "retract"]
    for kind in ("same", "new"):
        r = case[kind]
        assert {"scenario", "selected", "nodes_added", "edges_added", "fsa", "sequences"} <= set(r)
        assert r["criterion"] == "mixed"          # the defaults: what a user gets
        assert len(r["sequences"]) == 2
    assert saved["summary"]["new"]["of"] == 1 and saved["summary"]["same"]["of"] == 1
    # a genuinely new sub-task (the plunger follows the gripper; no base primitive explains it) adds a node
    assert case["new"]["nodes_added"] == 1
    assert saved["summary"]["new"]["grew"] == 1
    # the same task by another operator (bob after alice) is absorbed: no node added (the fresh cases show
    # where it is not: docs/results.md, "Fresh evaluation")
    assert case["same"]["nodes_added"] == 0 and saved["summary"]["same"]["grew"] == 0


def test_the_new_subtask_decision_does_not_depend_on_the_buttons_unit(tmp_path):
    """bob's short press (seed 1's base operator), the button channel in metres and in millimetres: the same
    decision, the selected model's FSA (with the floor's old fallback of 1 for a channel that never moved,
    metres gave `mod` and millimetres `add1`). Candidates that end in the same FSA (`add1`, `edge+add1`) are
    the same decision; which of them scores higher can move with the unit of a channel the prior demos never
    moved (its standardisation has no scale: docs/choices.md 28)."""
    from dataclasses import replace

    from itmcd_cli import api
    from itmcd_cli.io.demoset import read_demoset, write_demoset

    base = tmp_path / "src"
    rec = {}
    for tag, scenario, seed in (("init", "bob", 11), ("new", "bob-press", 12)):
        r = api.simulate("push", scenario, n=3 if tag == "init" else 1, seed=seed, out=base / "rec" / tag)
        rec[tag] = api.ingest(sorted(r.glob("*.mcap")), mapping=r / "mapping.yaml", out=base / tag).out
    spec = base / "task.yaml"
    spec.write_text(json.dumps(sametask.task_spec()))
    chosen = {}
    for unit, scale in (("m", 1.0), ("mm", 1000.0)):
        root = tmp_path / unit
        sets = {}
        for tag, path in rec.items():
            ds = read_demoset(path)
            i = list(ds.state_names).index("btn")
            demos = []
            for d in ds.demos:
                s = d.states.copy()
                s[:, i] *= scale
                demos.append(replace(d, states=s))
            (root / tag).mkdir(parents=True)
            write_demoset(root / tag, replace(ds, demos=tuple(demos)))
            sets[tag] = root / tag
        m = api.init(sets["init"], out=root / "model", method="user", task=spec, name="b", seed=1)
        c = api.correct(m.path, prior=sets["init"], corrective=sets["new"], out=root / "c", max_new=1, jobs=2,
                        seed=1)
        api.select(sets["new"], out=root / "s", candidates=c.out)
        sel = yaml.safe_load((root / "s" / "selected" / "model.yaml").read_text())
        chosen[unit] = ([nd["name"] for nd in sel["nodes"]], sorted(map(tuple, sel["edges"])), sel["start"])
    assert chosen["m"] == chosen["mm"], chosen
    assert len(chosen["m"][0]) == 4  # the press is a new node
