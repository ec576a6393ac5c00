"""The defaults are the recommended configuration; ``--preset paper`` gives the paper's exact settings.
Read back from what each command wrote (the model file's hyper-parameters, the report's criterion)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from cli_helpers import itmcd

from itmcd_cli import api
from itmcd_cli.model.starhmm import DEFAULT_HYPER

RECOMMENDED = {"ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50, "initiation_followed": True,
               "score_policy": True, "new_init": "time", "initiation_gained": True, "prune_learned": True}
PAPER = {"ridge": 1e-6, "min_phase": 0.0, "anomaly_margin": 0.0, "anomaly_heldout": False, "drop_variants": False,
         "likelihood": "dynamics", "initiation_followed": False, "merge_primitives": False, "score_policy": False,
         "score_heading": False, "new_init": "gmm", "initiation_gained": False, "prune_learned": False,
         "prior_keeps_fsa": False, "skip_constants": False}
TASK = Path(__file__).resolve().parents[1] / "data" / "blocksort" / "tasks" / "R.yaml"


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("presets")
    rec = api.simulate("blocksort", "red", n=2, seed=4, out=root / "rec")
    api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=root / "demos")
    return root


def _hyper(path) -> dict:
    return yaml.safe_load(path.read_text())["hyper"]


def test_presets_are_complete_and_differ_where_documented():
    assert set(api.PRESETS) == {"recommended", "paper"} and api.DEFAULT_PRESET == "recommended"
    assert api.PRESETS["paper"].hyper == DEFAULT_HYPER
    rec = api.PRESETS["recommended"].hyper
    assert set(rec) == set(DEFAULT_HYPER)
    assert {k: v for k, v in rec.items() if v != DEFAULT_HYPER[k]} == RECOMMENDED
    assert (api.PRESETS["recommended"].criterion, api.PRESETS["recommended"].penalty) == ("mixed", "refit")
    assert (api.PRESETS["paper"].criterion, api.PRESETS["paper"].penalty) == ("aic", "paper")


@pytest.mark.parametrize("preset, expected", [(None, RECOMMENDED), ("paper", PAPER)])
def test_init_and_select_use_the_preset(demos, preset, expected):
    tag = preset or "default"
    extra = ["--preset", preset] if preset else []
    task = str(TASK)
    r = itmcd("init", "--method", "user", "--demos", "demos", "--task", task, "--name", "R", "--out", f"R-{tag}",
              "--no-refine", *extra, cwd=demos)
    assert r.returncode == 0, r.stderr
    hyper = _hyper(demos / f"R-{tag}" / "model.yaml")
    assert {k: hyper[k] for k in expected} == expected
    r = itmcd("select", "--model", f"R-{tag}", "--demos", "demos", "--out", f"sel-{tag}", *extra, cwd=demos)
    assert r.returncode == 0, r.stderr
    report = json.loads((demos / f"sel-{tag}" / "report.json").read_text())
    prov = json.loads((demos / f"sel-{tag}" / "provenance.json").read_text())
    want = ("mixed", "refit") if preset is None else ("aic", "paper")
    assert (report["criterion"], prov["penalty"]) == want
    # an explicit option still wins over the preset
    r = itmcd("select", "--model", f"R-{tag}", "--demos", "demos", "--out", f"bic-{tag}", "--criterion", "bic",
              *extra, cwd=demos)
    assert json.loads((demos / f"bic-{tag}" / "report.json").read_text())["criterion"] == "bic"


def test_correct_keeps_the_models_hyper_unless_told(demos):
    task = str(TASK)
    itmcd("init", "--method", "user", "--demos", "demos", "--task", task, "--name", "P", "--out", "P",
          "--no-refine", "--preset", "paper", cwd=demos)
    for tag, extra, expected in (("keep", [], PAPER), ("rec", ["--preset", "recommended"], RECOMMENDED),
                                 ("over", ["--hyper", "min_phase=0.5"], {**PAPER, "min_phase": 0.5})):
        r = itmcd("correct", "--model", "P/model.yaml", "--prior", "demos", "--corrective", "demos", "--max-new", "0",
                  "--out", f"c-{tag}", "--quiet", *extra, cwd=demos)
        assert r.returncode == 0, r.stderr
        hyper = _hyper(demos / f"c-{tag}" / "edge" / "model.yaml")
        assert {k: hyper[k] for k in expected} == expected, tag


def test_unknown_preset_is_an_itmcd_error(demos):
    with pytest.raises(api.ItmcdError, match="--preset: expected one of recommended, paper, got 'fast'"):
        api.select(demos / "demos", out=demos / "x", models=[demos / "R-default"], preset="fast")
    assert not (demos / "x").exists()


def test_score_reports_label_agreement_on_labelled_demos(demos):
    """The blocksort demos carry step labels: score names the nodes and compares the segmentation with them."""
    r = itmcd("score", "--model", "R-default", "--demos", "demos", "--json", cwd=demos)
    assert r.returncode == 0, r.stderr
    for d in json.loads(r.stdout)["demos"]:
        lab = d["labels"]
        assert 0.0 <= lab["accuracy"] <= 1.0
        assert set(lab["matching"].values()) <= {"grasp", "sort_red", "return"}
        assert {s["name"] for s in d["segments"]} <= {"grasp", "sort_red", "return"}
    text = itmcd("score", "--model", "R-default", "--demos", "demos", cwd=demos).stdout
    assert "labels:" in text and "grasp×" in text
