"""The rollout experiment runner (make reproduce-rollouts), reduced: node addition only, 2 demos per pool,
2 episodes per model and scenario."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from itmcd_cli.experiments import rollouts


def test_reduced_rollout_experiment(tmp_path):
    doc = rollouts.run(tmp_path / "res", tmp_path / "work", episodes=2, jobs=1, parts=["node_addition"], pool=2)
    saved = json.loads((tmp_path / "res" / "rollouts.json").read_text())
    assert saved["cases"] == json.loads(json.dumps(doc["cases"]))
    assert [c["case"] for c in doc["cases"]] == ["green_demo", "blue_demo"]
    for c in doc["cases"]:
        roles = [m["role"] for m in c["models"]]
        assert roles.count("initial") == 1 and roles.count("selected") == 1, roles
        assert {m["name"] for m in c["models"]} == {"R", "RG", "RGB"}
        for m in c["models"]:
            assert set(m["results"]) == set(c["corrected"] + c["original"])
            for r in m["results"].values():
                assert sum(r["ends"].values()) == 2 and 0.0 <= r["success_rate"] <= 1.0
    md = (tmp_path / "res" / "rollouts.md").read_text()
    assert "| RG |" in md and "**(a) green**" in md and "(b) red" in md
    # the selected model of each case, tracked on new demos of each of its scenarios
    rows = {(r["case"], r["scenario"]): r for r in doc["tracking"]}
    assert set(rows) == {(c["case"], s) for c in doc["cases"] for s in c["corrected"] + c["original"]}
    for r in rows.values():
        assert r["demos"] == rollouts.TRACK_DEMOS and r["steps"] > 0 and 0.0 <= r["worst_demo"] <= r["agreement"] <= 1
    assert "### Tracking: the selected models" in md and "| node addition: green_demo |" in md


def test_pooled_agreement_weighs_each_demo_by_its_steps():
    res = SimpleNamespace(tracks=[SimpleNamespace(phase=np.zeros(10)), SimpleNamespace(phase=np.zeros(30))],
                          viterbi_agreement=[1.0, 0.5])
    assert rollouts.pooled_agreement(res) == (25 / 40, 40)


def test_selected_model_is_the_initial_one_when_the_selection_kept_it():
    kept = {"models": [{"name": "R", "role": "initial"}, {"name": "RG", "role": "rejected"},
                       {"name": "RGB", "role": "rejected"}]}
    assert rollouts.selected_model(kept)["name"] == "R"
    chose = {"models": [{"name": "R", "role": "initial"}, {"name": "RG", "role": "selected"}]}
    assert rollouts.selected_model(chose)["name"] == "RG"
