"""The paper's Fig. 6 experiments, small (3 demos per pool, K = 1), through the whole pipeline."""

from __future__ import annotations

import json

import pytest

from itmcd_cli.experiments import reproduce
from itmcd_cli.experiments.seeds import PAPER

BASE_MOD = {"nodes": ["grasp", "return", "sort_red"], "edges": ["grasp->sort_red", "sort_red->return"],
            "start": ["grasp"]}
BASE_EDGE = {"nodes": ["grasp", "return", "sort_blue", "sort_red"],
             "edges": ["grasp->sort_red", "sort_blue->return", "sort_red->return"], "start": ["grasp", "sort_blue"]}


def test_classify_modification_from_structure():
    same = {**BASE_MOD, "changed": False}
    assert reproduce.classify_modification(BASE_MOD, same, "L") == "L"
    assert reproduce.classify_modification(BASE_MOD, {**BASE_MOD, "changed": True}, "L") == "LR"
    looped = {**BASE_MOD, "edges": [*BASE_MOD["edges"], "return->grasp"], "changed": True}
    assert reproduce.classify_modification(BASE_MOD, looped, "L") == "LR"
    added = {**BASE_MOD, "nodes": [*BASE_MOD["nodes"], "new_1"], "edges": ["grasp->new_1", "new_1->return"],
             "changed": False}
    assert reproduce.classify_modification(BASE_MOD, added, "R") == "L/R"


def test_classify_edge_from_structure():
    assert reproduce.classify_edge(BASE_EDGE, {**BASE_EDGE, "changed": True}) == "RB*"
    rb = {**BASE_EDGE, "edges": [*BASE_EDGE["edges"], "grasp->sort_blue"], "changed": True}
    assert reproduce.classify_edge(BASE_EDGE, rb) == "RB"
    other = {**BASE_EDGE, "edges": [*BASE_EDGE["edges"], "return->sort_blue"], "changed": True}
    assert reproduce.classify_edge(BASE_EDGE, other) == "other"
    node = {**BASE_EDGE, "nodes": [*BASE_EDGE["nodes"], "new_1"], "changed": False}
    assert reproduce.classify_edge(BASE_EDGE, node) == "R/B"


@pytest.mark.filterwarnings("ignore")
def test_small_experiments_reproduce_fig6(tmp_path):
    out = tmp_path / "results"
    hyper = {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50}  # the Makefile's HYPER and CRITERION
    code = reproduce.main(["--seed", "0", "--out", str(out), "--pool", "3", "--max-new", "1", "--jobs", "1",
                           "--hyper", json.dumps(hyper), "--penalty", "refit", "--criterion", "mixed",
                           "--no-pictures"])
    assert code == 0
    fig6 = json.loads((out / "fig6.json").read_text())
    assert fig6 == PAPER
    # the tables and reports a reader looks at are there and agree with the decisions
    for colour, model in PAPER["node_addition"].items():
        report = json.loads((out / "node_addition" / colour / "report.json").read_text())
        assert report["selected"] == model
        assert sorted(m["name"] for m in report["models"]) == ["R", "RG", "RGB"]
    md = (out / "edge_addition" / "scores.md").read_text()
    assert "no-update" in md and "**" in md
    # the record of which decisions select flagged as extrapolating agrees with the reports; R, which has no
    # green primitive, explains the green demo with nodes away from their data (sort_red never saw green)
    summary = json.loads((out / "summary_seed0.json").read_text())
    for exp in PAPER:
        for key in PAPER[exp]:
            report = json.loads((out / exp / key / "report.json").read_text())
            m = summary["margins"][key]["mixed"]
            assert m["flagged"] == bool((report.get("extrapolating") or {}).get(m["selected"]))
    green = json.loads((out / "node_addition" / "green" / "report.json").read_text())
    assert green["extrapolated"]["R"] and all(e["share"] > 0.05 for e in green["extrapolated"]["R"].values())
