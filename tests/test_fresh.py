"""The pre-registered evaluation's bookkeeping: verdicts against the registered targets, the table."""

from __future__ import annotations

from itmcd_cli.experiments import fresh


def _doc(fig6_hits: int, pour_correct: int, no_growth: int, added: int) -> dict:
    return {"configuration": {"hyper": {}, "criterion": "mixed", "penalty": "refit"},
            "registered": {"data": fresh.FRESH, "targets": fresh.TARGETS},
            "fig6": {"seeds": fresh.FRESH["fig6_seeds"], "decisions": 60, "as_paper": fig6_hits,
                     "misses": [{"seed": 12, "decision": "edge_addition:blue_from_table", "paper": "RB", "got": "other",
                                 "selected": "edge", "runner_up": "mod", "margin": 3.0, "within_reach": [],
                                 "flagged": True},
                                {"seed": 13, "decision": "node_modification:left_model_right_demo", "paper": "LR",
                                 "got": "L/R", "selected": "add1", "runner_up": "mod", "margin": 4.0,
                                 "within_reach": ["mod", "mod+edge"]}],
                     "flagged": {"misses": 1, "hits": 3}},
            "pouring": {"4": {"correct": pour_correct, "partial": 25 - pour_correct, "incorrect": 0,
                              "misses": [{"dataset": "i0-c1", "class": "partial", "correct_candidates": ["add2"]},
                                         {"dataset": "i1-c0", "class": "incorrect", "correct_candidates": []}]}},
            "sametask": {"same_task": {"cases": 10, "no_growth": no_growth, "no_growth_share": no_growth / 10},
                         "new_subtask": {"cases": 10, "added": added, "added_share": added / 10}},
            "real": {"parts": [{"part": "segmentation", "task": "lift", "verdict": "aligned"}]}}


def test_verdicts_follow_the_registered_targets():
    assert fresh.verdicts(_doc(57, 23, 9, 9)) == {"fig6": True, "pouring": {"4": True}, "sametask_no_growth": True,
                                                  "sametask_new_subtask": True}
    assert fresh.verdicts(_doc(56, 22, 8, 8)) == {"fig6": False, "pouring": {"4": False},
                                                  "sametask_no_growth": False, "sametask_new_subtask": False}


def test_table_names_every_result_and_miss():
    doc = _doc(50, 20, 7, 10)
    doc["verdicts"] = fresh.verdicts(doc)
    md = fresh.markdown(doc)
    first, last = fresh.FRESH["fig6_seeds"][0], fresh.FRESH["fig6_seeds"][-1]
    assert f"| Fig. 6, seeds {first}-{last} | 50/60 as in the paper | >= 57/60 | no |" in md
    assert "| pouring, data seed 4 | 20 / 5 / 0" in md
    assert "i0-c1 (partial; add2), i1-c0 (incorrect; none)" in md  # which misses a correct candidate could have avoided
    assert "seed 12 edge_addition:blue_from_table: other" in md and "over mod; within reach: none;" in md
    assert "over mod; within reach: mod, mod+edge)" in md and "1 of 2 have none" in md
    assert "within reach: none; flagged: extrapolates)" in md
    assert "flags as extrapolating: 1 of 2 misses, 3 of 50 decisions as in the paper" in md
    assert "| same task, another operator: no growth | 7/10 | >= 90% | no |" in md
    assert "| new sub-task: a node added | 10/10 | >= 90% | yes |" in md
    assert "lift segmentation | aligned" in md


def test_rounds_use_disjoint_data():
    for i, a in fresh.ROUNDS.items():
        for j, b in fresh.ROUNDS.items():
            for key in ("fig6_seeds", "pouring_data_seeds", "sametask_seeds"):
                assert i == j or not set(a[key]) & set(b[key]), (i, j, key)
    for key in ("fig6_seeds", "pouring_data_seeds", "sametask_seeds"):  # and none is development data
        assert min(fresh.FRESH[key]) >= {"fig6_seeds": 10, "pouring_data_seeds": 4, "sametask_seeds": 100}[key]
    assert fresh.FRESH == fresh.ROUNDS[max(fresh.ROUNDS)] and fresh.FRESH is not fresh.ROUNDS[max(fresh.ROUNDS)]


def test_within_reach_lists_the_candidates_with_the_papers_outcome():
    run = {"labels": {"blue_from_table": {"no-update": "RB*", "edge": "other", "mod+edge": "RB", "add1": "R/B"}}}
    assert fresh.within_reach(run, "edge_addition", "blue_from_table") == ["mod+edge"]
    run["labels"]["blue_from_table"]["mod+edge"] = "other"
    assert fresh.within_reach(run, "edge_addition", "blue_from_table") == []
    assert fresh.within_reach(run, "node_addition", "green") == ["RG"]  # the three given models include the paper's
