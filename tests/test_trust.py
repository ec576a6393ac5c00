"""Trust the result (issue 14): the model's sampling rate checked against every demo set it meets, warnings
when `correct --prior` or `select --demos` is not the set the model or candidates came from, output folders
that follow the umask, and `export` without Graphviz."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml
from cli_helpers import itmcd, listing, one_error_line, write_set

from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.files import output_dir, sha256_tree
from itmcd_cli.io.model_file import model_to_dict, read_model, write_model
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_demos

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "data" / "example" / "model.yaml"   # written before models recorded a rate: no rate_hz
DEMOS = ROOT / "data" / "example" / "demos"        # 10 Hz


def model_at(path: Path, rate: float | None, trained_on=()) -> Path:
    """The shipped example model, recording ``rate`` Hz and ``trained_on``."""
    write_model(path, read_model(MODEL).with_(rate_hz=rate, trained_on=tuple(trained_on)))
    return path


def demos_copy(dst: Path, *, rate: float | None = None, keep: int | None = None) -> Path:
    """A copy of the example demo set, relabelled to ``rate`` Hz and/or cut to its first ``keep`` demos."""
    shutil.copytree(DEMOS, dst)
    doc = yaml.safe_load((dst / "manifest.yaml").read_text())
    if rate is not None:
        doc["rate_hz"] = rate
    if keep is not None:
        for entry in doc["demos"][keep:]:
            (dst / entry["file"]).unlink()
        doc["demos"] = doc["demos"][:keep]
    (dst / "manifest.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return dst


def warning_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("itmcd: warning: ")]


# ---------------------------------------------------------------- the model records its rate


def test_old_model_without_rate_loads_and_is_not_checked(tmp_path):
    assert "rate_hz" not in MODEL.read_text()
    m = read_model(MODEL)
    assert m.rate_hz is None
    assert "rate_hz" not in model_to_dict(m)
    # with no rate recorded there is nothing to compare: a 20 Hz set is scored as before
    fast = demos_copy(tmp_path / "fast", rate=20.0)
    r = itmcd("score", "--model", MODEL, "--demos", fast, "--json")
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["demos"]) == 4


def test_rate_written_and_read_back(tmp_path):
    path = model_at(tmp_path / "m.yaml", 20.0)
    doc = yaml.safe_load(path.read_text())
    assert doc["rate_hz"] == 20.0
    assert list(doc).index("rate_hz") == list(doc).index("action_names") + 1
    assert read_model(path).rate_hz == 20.0


@pytest.mark.parametrize("rate", [0, -10.0, "fast"])
def test_schema_wants_a_positive_rate(rate):
    # the repository's schema file itself (an editable install may serve another checkout's copy)
    schema = json.loads((ROOT / "schemas" / "model.schema.json").read_text())
    doc = {**model_to_dict(read_model(MODEL)), "rate_hz": rate}
    errors = list(jsonschema.Draft202012Validator(schema).iter_errors(doc))
    assert [list(e.absolute_path) for e in errors] == [["rate_hz"]]
    doc["rate_hz"] = 12.5
    assert not list(jsonschema.Draft202012Validator(schema).iter_errors(doc))


def test_init_gmm_records_the_rate(tmp_path):
    r = itmcd("init", "--method", "gmm", "--demos", DEMOS, "--components", "3", "--name", "G",
              "--out", tmp_path / "G")
    assert r.returncode == 0, r.stderr
    assert read_model(tmp_path / "G" / "model.yaml").rate_hz == 10.0


def test_init_user_records_the_rate(tmp_path):
    demos, phases = example_demos(3, np.random.default_rng(4))
    demos = [Demo(d.id, d.t / 2, d.states, d.actions, np.r_[ph, ph[-1]].astype(np.int64))
             for d, ph in zip(demos, phases, strict=True)]
    names = ("right", "up", "left")
    demo_set = write_set(tmp_path / "set", DemoSet(("x", "y"), ("vx", "vy"), 20.0, tuple(demos), label_names=names))
    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump({"format": "itmcd.task/1", "steps": [{"name": n, "labels": [n]} for n in names],
                                    "edges": [["right", "up"], ["up", "left"]], "start": ["right"]}))
    r = itmcd("init", "--method", "user", "--demos", demo_set, "--task", task, "--name", "U", "--no-refine",
              "--out", tmp_path / "U")
    assert r.returncode == 0, r.stderr
    assert read_model(tmp_path / "U" / "model.yaml").rate_hz == 20.0


# ---------------------------------------------------------------- demo sets at another rate are refused


def test_score_refuses_another_rate(tmp_path):
    model = model_at(tmp_path / "m20.yaml", 20.0)
    before = listing(tmp_path)
    r = itmcd("score", "--model", model, "--demos", DEMOS)
    one_error_line(r, f"{DEMOS}/manifest.yaml: $.rate_hz: demos at 10 Hz, the model was trained at 20 Hz")
    assert r.stdout == ""
    assert listing(tmp_path) == before


@pytest.mark.parametrize("odd", ["prior", "corrective"])
def test_correct_refuses_another_rate(tmp_path, odd):
    model = model_at(tmp_path / "m20.yaml", 20.0)
    fast = demos_copy(tmp_path / "fast", rate=20.0)
    sets = {"prior": fast, "corrective": fast, odd: DEMOS}
    before = listing(tmp_path)
    r = itmcd("correct", "--model", model, "--prior", sets["prior"], "--corrective", sets["corrective"],
              "-K", "0", "--out", tmp_path / "cands", "-q")
    one_error_line(r, f"{DEMOS}/manifest.yaml: $.rate_hz: demos at 10 Hz, the model was trained at 20 Hz")
    assert r.stdout == ""
    assert listing(tmp_path) == before


def test_select_refuses_another_rate_for_a_model(tmp_path):
    model = model_at(tmp_path / "m20.yaml", 20.0)
    before = listing(tmp_path)
    r = itmcd("select", "--model", model, "--demos", DEMOS, "--out", tmp_path / "sel")
    one_error_line(r, f"{DEMOS}/manifest.yaml: $.rate_hz: demos at 10 Hz, the model was trained at 20 Hz")
    assert r.stdout == ""
    assert listing(tmp_path) == before


# ---------------------------------------------------------------- one correct run, shared


@pytest.fixture(scope="module")
def cands(tmp_path_factory):
    """``correct -K 0`` of the example model at 10 Hz, trained on (and given as prior) the example set,
    corrected with the example set itself."""
    root = tmp_path_factory.mktemp("cands")
    model = model_at(root / "m10.yaml", 10.0, [{"path": str(DEMOS), "sha256": sha256_tree(DEMOS)}])
    r = itmcd("correct", "--model", model, "--prior", DEMOS, "--corrective", DEMOS, "-K", "0",
              "--out", root / "cands", "-q")
    assert r.returncode == 0, r.stderr
    return root, r


def test_correct_keeps_the_rate_and_is_quiet_on_the_right_prior(cands):
    root, r = cands
    assert warning_lines(r.stderr) == [] and r.stderr == ""
    folders = sorted(p.parent.name for p in (root / "cands").glob("*/model.yaml"))
    assert folders == ["edge", "mod", "mod+edge", "no-update"]
    for name in folders:
        assert read_model(root / "cands" / name / "model.yaml").rate_hz == 10.0, name


def test_select_refuses_another_rate_for_candidates(cands, tmp_path):
    root, _ = cands
    fast = demos_copy(tmp_path / "fast", rate=20.0)
    before = listing(tmp_path)
    r = itmcd("select", "--candidates", root / "cands", "--demos", fast, "--out", tmp_path / "sel")
    one_error_line(r, f"{fast}/manifest.yaml: $.rate_hz: demos at 20 Hz, the model was trained at 10 Hz")
    assert listing(tmp_path) == before


def test_select_warns_when_demos_are_not_the_corrective_set(cands, tmp_path):
    root, _ = cands
    other = demos_copy(tmp_path / "other", keep=3)
    r = itmcd("select", "--candidates", root / "cands", "--demos", other, "--out", tmp_path / "sel")
    assert r.returncode == 0, r.stderr
    [line] = warning_lines(r.stderr)
    assert line == r.stderr.strip()
    assert f"--demos {other} is not the corrective set" in line and str(DEMOS) in line
    assert "the refit penalty then does not apply" in line
    # and, as warned, no candidate's k is raised by a refit on these demos
    assert "| k refit |" not in (tmp_path / "sel" / "scores.md").read_text()


def test_select_on_the_corrective_set_does_not_warn(cands, tmp_path):
    root, _ = cands
    r = itmcd("select", "--candidates", root / "cands", "--demos", DEMOS, "--out", tmp_path / "sel")
    assert r.returncode == 0, r.stderr
    assert warning_lines(r.stderr) == []
    assert "| k refit |" in (tmp_path / "sel" / "scores.md").read_text()


def test_correct_warns_when_prior_is_not_what_the_model_was_trained_on(tmp_path):
    model = model_at(tmp_path / "m10.yaml", 10.0, [{"path": "elsewhere", "sha256": "ab" * 32}])
    prior, corrective = demos_copy(tmp_path / "prior", keep=1), demos_copy(tmp_path / "corr", keep=1)
    r = itmcd("correct", "--model", model, "--prior", prior, "--corrective", corrective, "-K", "0",
              "--out", tmp_path / "cands", "-q")
    assert r.returncode == 0, r.stderr
    [line] = warning_lines(r.stderr)
    assert line == r.stderr.strip()
    assert f"--prior {prior} is not a demo set {model} was trained on" in line
    assert read_demoset(prior).sha256[:12] in line
    assert (tmp_path / "cands" / "manifest.yaml").exists()


# ---------------------------------------------------------------- output folders follow the umask


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o755), (0o077, 0o700), (0o002, 0o775)])
@pytest.mark.parametrize("force", [False, True])
def test_output_dir_follows_umask(tmp_path, umask, mode, force):
    target = tmp_path / "out"
    if force:
        target.mkdir(mode=0o700)
    old = os.umask(umask)
    try:
        with output_dir(target, force=force) as tmp:
            (tmp / "sub").mkdir()
        assert os.umask(umask) == umask  # reading the umask left it as it was
    finally:
        os.umask(old)
    assert stat.S_IMODE(target.stat().st_mode) == mode
    assert stat.S_IMODE((target / "sub").stat().st_mode) == mode


# ---------------------------------------------------------------- export without Graphviz


@pytest.mark.parametrize(("fmt", "missing", "written"), [
    ("yaml,dot,svg,png", "png and svg", ["model.dot", "model.yaml", "provenance.yaml"]),
    ("png", "png", ["model.dot", "provenance.yaml"]),
])
def test_export_without_dot_warns(tmp_path, monkeypatch, fmt, missing, written):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    out = tmp_path / "out"
    r = itmcd("export", "--model", MODEL, "--out", out, "--format", fmt)
    assert r.returncode == 0, r.stderr
    assert r.stderr == f"itmcd: warning: {missing} not written: Graphviz 'dot' not found (apt install graphviz)\n"
    assert sorted(p.name for p in out.iterdir()) == written
    assert (out / "model.dot").read_text().startswith('digraph "chain3" {')
