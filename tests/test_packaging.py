"""The wheel a user installs: built from the checkout, installed into a fresh virtual environment, run from a
folder outside the repository (the CLI through a worked example, and the same through ``itmcd_cli.api``)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(cmd, cwd, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=900, **kw)
    assert r.returncode == 0, f"{cmd}: {r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory):
    """(venv python, venv itmcd, work folder): the wheel installed alone (``--no-deps``) into a new venv that
    sees this environment's third-party packages through a plain path entry (no editable finder runs)."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"  # a clean copy: an in-tree build/ folder could carry stale modules into the wheel
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".*", "build", "results", "out", "my", "*.egg-info",
                                                             "__pycache__", "benchmarks", "docs"))
    dist = root / "dist"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", dist, src], cwd=root)
    wheels = list(dist.glob("itmcd-*.whl"))
    assert len(wheels) == 1
    venv = root / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=root)
    py = venv / "bin" / "python"
    site = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=root).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheels[0]],
        cwd=root)
    work = root / "work"
    work.mkdir()
    return py, venv / "bin" / "itmcd", work, wheels[0]


def test_wheel_carries_every_subpackage_and_the_schemas(wheel_env):
    *_, whl = wheel_env
    names = set(zipfile.ZipFile(whl).namelist())
    for pkg in ("model", "io", "ingest", "learn", "select", "sim", "experiments", "schemas"):
        assert f"itmcd_cli/{pkg}/__init__.py" in names, pkg
    schemas = {p.name for p in (ROOT / "schemas").glob("*.json")}
    assert schemas and {f"itmcd_cli/schemas/{s}" for s in schemas} <= names


def test_installed_cli_runs_the_pipeline_outside_the_repository(wheel_env):
    py, itmcd, work, _ = wheel_env
    where = run([py, "-c", "import itmcd_cli; print(itmcd_cli.__file__)"], cwd=work).stdout
    assert str(ROOT) not in where and "venv" in where
    assert run([itmcd, "--version"], cwd=work).stdout.strip().startswith("itmcd ")
    assert run([itmcd, "-V"], cwd=work).stdout.strip().startswith("itmcd ")
    run([itmcd, "sim", "blocksort", "--scenario", "red", "--n", "2", "--seed", "1", "--out", "rec"], cwd=work)
    mcaps = sorted(str(p) for p in (work / "rec").glob("*.mcap"))
    run([itmcd, "inspect", mcaps[0]], cwd=work)
    run([itmcd, "ingest", *mcaps, "--mapping", "rec/mapping.yaml", "--out", "demos", "--quiet"], cwd=work)
    task = work / "R.yaml"
    task.write_text((ROOT / "data" / "blocksort" / "tasks" / "R.yaml").read_text())
    run([itmcd, "init", "--method", "user", "--demos", "demos", "--task", task, "--name", "R", "--out", "R",
         "--no-refine"], cwd=work)
    run([itmcd, "select", "--model", "R", "--demos", "demos", "--out", "sel"], cwd=work)
    assert json.loads((work / "sel" / "report.json").read_text())["selected"] == "R"
    run([itmcd, "export", "--model", "R/model.yaml", "--out", "view", "--format", "yaml,dot"], cwd=work)
    assert (work / "view" / "model.dot").exists()
    prov = json.loads((work / "sel" / "provenance.json").read_text())
    assert prov["command"].startswith("itmcd select --model R")


def test_installed_api_runs_the_pipeline(wheel_env):
    py, _, work, _ = wheel_env
    script = textwrap.dedent(f"""
        from pathlib import Path
        from itmcd_cli import api
        rec = api.simulate("blocksort", "red", n=2, seed=2, out="api_rec")
        demos = api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out="api_demos")
        res = api.init(demos.out, out="api_R", name="R", task={str(ROOT / 'data/blocksort/tasks/R.yaml')!r},
                       refine=False)
        sel = api.select(demos.out, out="api_sel", models=[res.path])
        exp = api.export(sel.model_path, out="api_view", formats="yaml,dot")
        print(sel.selected, res.model.kappa, sorted(p.name for p in exp.files))
    """)
    out = run([py, "-c", script], cwd=work).stdout.split()
    assert out[0] == "R" and out[1] == "3" and "model.dot" in out[2]
