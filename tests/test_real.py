"""The real-demo experiment's classification rules on hand-made inputs (each can fail), and the API cut."""

from __future__ import annotations

import pytest

from itmcd_cli.experiments import real


def test_gripper_events_are_sign_changes():
    assert real.gripper_events([-1, -1, 1, 1, -1]) == [{"step": 2, "kind": "close"}, {"step": 4, "kind": "open"}]
    assert real.gripper_events([-1, 0, -1, 0, 1]) == [{"step": 4, "kind": "close"}]   # zeros keep the sign
    assert real.gripper_events([1, 1, 1]) == []


def test_boundaries_phases_nearest_coverage():
    path = [0, 0, 0, 1, 1, -1, -1, 2, 2]
    assert real.boundaries(path) == [3]          # 1 -> -1 and -1 -> 2 are not boundaries
    assert real.n_phases(path) == 4
    assert real.nearest(10, [3, 14]) == 4 and real.nearest(5, []) is None
    assert real.coverage([5], 20, tol=2) == pytest.approx(5 / 20)
    assert real.coverage([0, 19], 20, tol=2) == pytest.approx(6 / 20)
    assert real.coverage([], 20) == 0.0


def test_segmentation_verdicts():
    assert real.classify_segmentation([0, 3, 10, 2], [0.2] * 4)["verdict"] == "aligned"
    # every event hit, but boundaries everywhere: chance is as high -> not aligned
    assert real.classify_segmentation([0, 1, 2, 3], [0.95] * 4)["verdict"] == "not_aligned"
    weak = real.classify_segmentation([0, 40, None, 2], [0.2] * 4)
    assert weak["verdict"] == "weak" and weak["hits"] == 2 and weak["hit_rate"] == 0.5
    assert real.classify_segmentation([11, 50, None], [0.1] * 3)["verdict"] == "not_aligned"
    assert real.classify_segmentation([], [])["verdict"] == "no_events"


def test_growth_verdicts():
    assert real.new_nodes([0, 1, 2], [0, 1, 2, 3, 4]) == [3, 4]
    assert real.new_nodes([0, 1, 2], [0, 1, 2]) == []
    assert real.classify_no_growth([False, False, True])["verdict"] == "pass"
    assert real.classify_no_growth([False, True, True])["verdict"] == "fail"
    assert real.classify_no_growth([True] * 3 + [False] * 4)["verdict"] == "fail"       # 4/7 < 2/3
    assert real.classify_no_growth([True] * 2 + [False] * 5)["verdict"] == "pass"       # 5/7 >= 2/3


def test_missing_subtask_verdicts():
    good = real.classify_cut_demo([0] * 50 + [5] * 30, cut=45, new_ids=[5])
    assert good["explained"] and good["boundary_distance"] == 5 and good["post_cut_new_share"] == pytest.approx(30 / 35)
    late = real.classify_cut_demo([0] * 70 + [5] * 10, cut=45, new_ids=[5])   # boundary 25 steps late
    assert not late["explained"] and late["boundary_distance"] == 25
    old = real.classify_cut_demo([0] * 45 + [1] * 35, cut=45, new_ids=[5])    # the switch is to an old node
    assert not old["explained"] and old["post_cut_new_share"] == 0.0
    early = real.classify_cut_demo([5] * 80, cut=45, new_ids=[5])             # new node everywhere
    assert not early["explained"] and early["boundary_distance"] is None
    assert real.classify_missing(0, [good]) == "no_growth"
    assert real.classify_missing(1, [good, good]) == "success"
    assert real.classify_missing(2, [good, late]) == "partial"


def test_demo_events_per_gripper_column():
    import numpy as np

    from itmcd_cli.api import Demo, DemoSet

    a = np.zeros((6, 3))
    a[:, 0] = [-1, -1, 1, 1, 1, -1]
    a[:, 2] = [-1, -1, -1, 1, 1, 1]
    d = Demo("handover_demo_0", np.arange(6.0), np.zeros((6, 1)), a)
    ds = DemoSet(("s",), ("gripper0", "x", "gripper1"), 20.0, (d,))
    evs = real.demo_events("handover", ds)["handover_demo_0"]
    assert [(e["gripper"], e["kind"], e["step"]) for e in evs] == [
        ("gripper0", "close", 2), ("gripper1", "close", 3), ("gripper0", "open", 5)]


def test_reduced_run_lift_segmentation(tmp_path):
    """The runner end to end on the lift demos, segmentation part only (about 30 s)."""
    import json

    assert real.main(["--out", str(tmp_path / "res"), "--work", str(tmp_path / "work"), "--jobs", "1",
                      "--parts", "lift:segmentation"]) == 0
    doc = json.loads((tmp_path / "res" / "real.json").read_text())
    assert doc["parts"] == ["lift:segmentation"] and "lift:no_growth" in doc["not_run"]
    seg = doc["results"][0]
    assert seg["part"] == "segmentation" and seg["events"] == 3     # one close per lift demo
    assert seg["verdict"] in ("aligned", "weak", "not_aligned")
    assert [p["demo"] for p in seg["per_demo"]] == ["lift_demo_1", "lift_demo_2", "lift_demo_3"]
    assert all(p["phases"] >= 1 for p in seg["per_demo"])
    assert (tmp_path / "res" / "real.md").read_text().startswith("# ITMCD on real")


def test_markdown_reports_a_part_that_errored():
    doc = {"runtime_s": 1.0, "not_run": [], "results": [
        {"part": part, "task": "lift", "verdict": "error", "error": f"m.yaml: $.x: bad {part}"}
        for part in ("segmentation", "no_growth", "missing_subtask")]}
    text = real.markdown(doc)
    for part in ("segmentation", "no_growth", "missing_subtask"):
        assert f"| lift | **error**: m.yaml: $.x: bad {part} |" in text
