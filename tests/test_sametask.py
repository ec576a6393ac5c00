"""The same-task / new-sub-task experiment (itmcd_cli.experiments.sametask) on one small case, end to end
through the API (simulate -> MCAP -> ingest -> init user -> correct -> select)."""

from __future__ import annotations

import json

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
