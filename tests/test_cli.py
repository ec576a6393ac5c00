"""The commands as a user runs them: `python -m itmcd_cli score|export`, in a subprocess."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "data" / "example" / "model.yaml"
DEMOS = ROOT / "data" / "example" / "demos"


def run(*args, cwd=None, env=None) -> subprocess.CompletedProcess:
    full_env = {**os.environ, **(env or {})}
    full_env.pop("ITMCD_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "itmcd_cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, env=full_env, timeout=300)


def manifest_steps() -> dict[str, int]:
    doc = yaml.safe_load((DEMOS / "manifest.yaml").read_text())
    return {d["id"]: d["steps"] for d in doc["demos"]}


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- score


def test_score_json_on_shipped_data():
    proc = run("score", "--model", MODEL, "--demos", DEMOS, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"k", "demos"}
    # k of the shipped 3-node chain by hand: n = m = 2, d = 3; eta = 2, 2, 1;
    # 5 * (3 + 3) + 3 * (4 + 4 + 3) = 63
    assert out["k"] == 63 and isinstance(out["k"], int)
    steps = manifest_steps()
    assert [d["id"] for d in out["demos"]] == list(steps)
    for d in out["demos"]:
        assert {"id", "loglik", "viterbi_loglik", "path"} <= set(d)  # DESIGN §2's fields (more may be added)
        assert len(d["path"]) == steps[d["id"]] - 1
        # the segments (added) are the path's runs, with the node names
        assert sum(s["transitions"] for s in d["segments"]) == len(d["path"])
        assert [s["node"] for s in d["segments"]] == [int(x) for i, x in enumerate(d["path"])
                                                        if i == 0 or d["path"][i - 1] != x]
        assert {s["name"] for s in d["segments"]} <= {"right", "up", "left"}
        assert set(d["path"]) <= {0, 1, 2}
        # the chain is only walked forwards, starting at its start node
        assert d["path"][0] == 0 and all(step in (0, 1) for step in np.diff(d["path"]))
        assert np.isfinite(d["loglik"]) and np.isfinite(d["viterbi_loglik"])
        # the marginal sums over paths, so it is at least the best path's joint probability
        assert d["loglik"] >= d["viterbi_loglik"] - 1e-9 * abs(d["viterbi_loglik"])


def test_score_imports_only_what_it_uses():
    """A whole `itmcd score` process imports neither the graph library (k counts eta from the edge list) nor
    jsonschema (valid files pass the fast check), nor any other stage's libraries."""
    code = ("import sys, runpy\n"
            f"sys.argv = ['itmcd', 'score', '--model', {str(MODEL)!r}, '--demos', {str(DEMOS)!r}, '--json']\n"
            "try:\n    runpy.run_module('itmcd_cli', run_name='__main__')\nexcept SystemExit as e:\n"
            "    assert not e.code, e.code\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})), file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["k"] == 63
    loaded = set(proc.stderr.split())
    assert {"itmcd_cli", "numba", "yaml"} <= loaded  # the check sees the modules
    assert not loaded & {"networkx", "jsonschema", "sklearn", "matplotlib", "mcap", "rosbags", "h5py", "mujoco",
                         "joblib", "dask", "distributed", "google"}


def test_score_text_on_shipped_data():
    proc = run("score", "--model", MODEL, "--demos", DEMOS)
    assert proc.returncode == 0, proc.stderr
    js = json.loads(run("score", "--model", MODEL, "--demos", DEMOS, "--json").stdout)
    lines = proc.stdout.splitlines()
    assert "k = 63" in lines[0]
    for d in js["demos"]:
        row = next(line for line in lines if line.split()[0] == d["id"])
        cols = row.split()
        assert int(cols[1]) == len(d["path"])
        assert float(cols[3]) == pytest.approx(d["viterbi_loglik"], abs=0.006)
        # AIC = 2k - 2 ln L of this demo's Viterbi log-likelihood
        assert float(cols[4]) == pytest.approx(2 * 63 - 2 * d["viterbi_loglik"], abs=0.006)
    total = next(line for line in lines if line.startswith("total")).split()
    summed = sum(d["viterbi_loglik"] for d in js["demos"])
    assert float(total[-1]) == pytest.approx(2 * 63 - 2 * summed, abs=0.006)


# ---------------------------------------------------------------- export


def test_export_writes_yaml_dot_deterministically(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        proc = run("export", "--model", MODEL, "--out", out, "--format", "yaml,dot")
        assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in a.iterdir()) == ["model.dot", "model.yaml", "provenance.yaml"]
    dot = (a / "model.dot").read_text()
    assert dot == (b / "model.dot").read_text()
    assert (a / "model.yaml").read_bytes() == (b / "model.yaml").read_bytes()
    # START drawn, with an edge to the start node; names quoted; node labels are the primitive names
    assert '"START" [shape=point' in dot
    assert '"START" -> "n0";' in dot
    assert '"n0" -> "n1";' in dot and '"n1" -> "n2";' in dot
    for name in ("right", "up", "left"):
        assert f'label="{name}"' in dot
    assert dot.startswith('digraph "chain3" {')
    view = yaml.safe_load((a / "model.yaml").read_text())
    assert view["start"] == ["right"]
    assert view["edges"] == [["right", "up"], ["up", "left"]]
    assert view["k"] == 63
    assert [nd["eta"] for nd in view["nodes"]] == [2, 2, 1]
    assert view["nodes"][0]["parents"] == ["START"]


def test_export_dot_quotes_awkward_names(tmp_path):
    doc = yaml.safe_load(MODEL.read_text())
    doc["name"] = 'my "model"'
    doc["nodes"][0]["name"] = 'grasp "red" \\ block'
    doc["nodes"][1]["name"] = "move -> bin"
    model = tmp_path / "m.yaml"
    model.write_text(yaml.safe_dump(doc))
    proc = run("export", "--model", model, "--out", tmp_path / "out", "--format", "dot")
    assert proc.returncode == 0, proc.stderr
    dot = (tmp_path / "out" / "model.dot").read_text()
    assert 'digraph "my \\"model\\"" {' in dot
    assert 'label="grasp \\"red\\" \\\\ block"' in dot
    assert 'label="move -> bin"' in dot
    if shutil.which("dot"):
        check = subprocess.run(["dot", "-Tcanon", str(tmp_path / "out" / "model.dot")], capture_output=True)
        assert check.returncode == 0, check.stderr


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot not installed")
def test_export_svg_with_graphviz(tmp_path):
    out = tmp_path / "out"
    proc = run("export", "--model", MODEL, "--out", out, "--format", "yaml,dot,svg")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["model.dot", "model.svg", "model.yaml", "provenance.yaml"]
    svg = (out / "model.svg").read_text()
    assert "<svg" in svg
    for name in ("right", "up", "left"):
        assert f">{name}<" in svg


def test_export_svg_without_graphviz_still_writes_dot(tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    out = tmp_path / "out"
    proc = run("export", "--model", MODEL, "--out", out, "--format", "dot,svg", env={"PATH": str(empty)})
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["model.dot", "provenance.yaml"]
    assert "dot" in proc.stderr and "not found" in proc.stderr


def test_export_existing_out_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    before = tree(out)
    proc = run("export", "--model", MODEL, "--out", out)
    assert proc.returncode == 2
    assert_one_line(proc, str(out))
    assert "--force" in proc.stderr
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    # with --force it is replaced
    proc = run("export", "--model", MODEL, "--out", out, "--force", "--format", "dot")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["model.dot", "provenance.yaml"]


def test_export_unknown_view_format(tmp_path):
    proc = run("export", "--model", MODEL, "--out", tmp_path / "out", "--format", "yaml,pdf")
    assert proc.returncode == 2
    assert_one_line(proc, "--format")
    assert "pdf" in proc.stderr
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- bad input


def assert_one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    err = proc.stderr
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def bad_model(tmp_path: Path, edit) -> Path:
    doc = yaml.safe_load(MODEL.read_text())
    edit(doc)
    p = tmp_path / "bad_model.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def copy_demos(tmp_path: Path) -> Path:
    dst = tmp_path / "demos"
    shutil.copytree(DEMOS, dst)
    return dst


def check_model_error(tmp_path: Path, model: Path, field: str) -> None:
    """Both commands refuse the model with exit 2 and one line naming FILE: FIELD; export writes nothing."""
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out"
    for args in (("export", "--model", model, "--out", out), ("score", "--model", model, "--demos", DEMOS)):
        proc = run(*args)
        assert proc.returncode == 2, (proc.stdout, proc.stderr)
        assert_one_line(proc, f"{model}: {field}: ")
        assert proc.stdout == ""
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_bad_weight_vector_length(tmp_path):
    def edit(doc):
        doc["nodes"][1]["term"] = doc["nodes"][1]["term"][:2]

    check_model_error(tmp_path, bad_model(tmp_path, edit), "$.nodes[1].term")


def test_bad_matrix_shape(tmp_path):
    def edit(doc):
        doc["nodes"][0]["dynamics"]["B"] = [[1.0, 0.0]]

    check_model_error(tmp_path, bad_model(tmp_path, edit), "$.nodes[0].dynamics.B")


def test_non_pd_covariance(tmp_path):
    def edit(doc):
        doc["nodes"][2]["dynamics"]["Sigma"] = [[1e-4, 0.0], [0.0, -1e-4]]

    check_model_error(tmp_path, bad_model(tmp_path, edit), "$.nodes[2].dynamics.Sigma")


def test_nan_in_model(tmp_path):
    model = tmp_path / "bad_model.yaml"
    text = MODEL.read_text()
    new = text.replace("init: [3.0, 0.0, 0.0]", "init: [3.0, .nan, 0.0]", 1)
    assert new != text
    model.write_text(new)
    check_model_error(tmp_path, model, "$.nodes[0].init[1]")


def test_unknown_format_tag(tmp_path):
    def edit(doc):
        doc["format"] = "itmcd.model/2"

    check_model_error(tmp_path, bad_model(tmp_path, edit), "$.format")


def test_missing_model_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    out = tmp_path / "out"
    for args in (("export", "--model", missing, "--out", out), ("score", "--model", missing, "--demos", DEMOS)):
        proc = run(*args)
        assert proc.returncode == 2
        assert_one_line(proc, str(missing), "not found")
    assert not out.exists()


def test_demo_state_names_differ(tmp_path):
    demos = copy_demos(tmp_path)
    doc = yaml.safe_load((demos / "manifest.yaml").read_text())
    doc["state_names"] = ["x", "z"]
    (demos / "manifest.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    before = tree(tmp_path)
    proc = run("score", "--model", MODEL, "--demos", demos, "--json")
    assert proc.returncode == 2
    assert_one_line(proc, f"{demos}/manifest.yaml: $.state_names: ")
    assert proc.stdout == ""
    assert tree(tmp_path) == before


def test_demo_action_names_differ(tmp_path):
    demos = copy_demos(tmp_path)
    doc = yaml.safe_load((demos / "manifest.yaml").read_text())
    doc["action_names"] = ["vy", "vx"]
    (demos / "manifest.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    proc = run("score", "--model", MODEL, "--demos", demos)
    assert proc.returncode == 2
    assert_one_line(proc, f"{demos}/manifest.yaml: $.action_names: ")


def test_nan_in_demo(tmp_path):
    demos = copy_demos(tmp_path)
    f = demos / "chain_001.npz"
    z = dict(np.load(f))
    z["states"][10, 0] = np.nan
    np.savez(f, **z)
    before = tree(tmp_path)
    proc = run("score", "--model", MODEL, "--demos", demos)
    assert proc.returncode == 2
    assert_one_line(proc, f"{f}: states: ", "row 10")
    assert proc.stdout == ""
    assert tree(tmp_path) == before


def test_missing_demo_file(tmp_path):
    demos = copy_demos(tmp_path)
    (demos / "chain_002.npz").unlink()
    proc = run("score", "--model", MODEL, "--demos", demos)
    assert proc.returncode == 2
    assert_one_line(proc, str(demos / "chain_002.npz"), "not found")
    proc = run("score", "--model", MODEL, "--demos", tmp_path / "no_such_set")
    assert proc.returncode == 2
    assert_one_line(proc, str(tmp_path / "no_such_set"))


def test_unknown_demoset_format_tag(tmp_path):
    demos = copy_demos(tmp_path)
    text = (demos / "manifest.yaml").read_text()
    (demos / "manifest.yaml").write_text(text.replace("itmcd.demoset/1", "itmcd.demos/1"))
    proc = run("score", "--model", MODEL, "--demos", demos)
    assert proc.returncode == 2
    assert_one_line(proc, f"{demos / 'manifest.yaml'}: $.format: ")


def test_invalid_yaml_model(tmp_path):
    model = tmp_path / "broken.yaml"
    model.write_text("format: itmcd.model/1\nnodes: [\n")
    proc = run("score", "--model", model, "--demos", DEMOS)
    assert proc.returncode == 2
    assert_one_line(proc, f"{model}: not valid YAML")


def test_an_interrupt_inside_compiled_code_counts_as_an_interrupt():
    """Ctrl-C during a numba call surfaces as SystemError caused by KeyboardInterrupt: exit 130, not 'internal'."""
    from itmcd_cli.cli import _interrupted

    def compiled_call():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("CPUDispatcher(...) returned a result with an exception set") from ki

    with pytest.raises(SystemError) as e:
        compiled_call()
    assert _interrupted(e.value)
    assert not _interrupted(ValueError("a real bug"))
