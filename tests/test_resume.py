"""`correct --resume`: a run interrupted after some candidates finishes the others only, and gives what
one uninterrupted run gives."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "data" / "example" / "model.yaml"
DEMOS = ROOT / "data" / "example" / "demos"


def _args(out: Path, *extra) -> list[str]:
    return [sys.executable, "-m", "itmcd_cli", "correct", "--model", str(MODEL), "--prior", str(DEMOS),
            "--corrective", str(DEMOS), "--max-new", "2", "--seed", "3", "--hyper", "tol=0", "--out", str(out),
            "--quiet", *extra]  # tol 0: every EM runs to max_iter, slow enough to be interrupted mid-way


def _comparable(folder: Path) -> dict:
    """Everything of a candidates folder but run times and the command line."""
    doc = yaml.safe_load((folder / "manifest.yaml").read_text())
    for e in doc["candidates"]:
        e.pop("runtime_s", None)
    models = {}
    for e in doc["candidates"]:
        m = yaml.safe_load((folder / e["name"] / "model.yaml").read_text())
        m.pop("provenance")
        models[e["name"]] = m
    return {"candidates": doc["candidates"], "models": models}


def test_resume_after_an_interrupt_equals_an_uninterrupted_run(tmp_path):
    full = tmp_path / "full"
    assert subprocess.run(_args(full), capture_output=True).returncode == 0
    out = tmp_path / "cut"
    partial = tmp_path / ".cut.partial"
    proc = subprocess.Popen(_args(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while len(list(partial.glob("*.entry.json"))) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:  # it finished before the signal (a very fast machine): nothing to resume
        assert _comparable(out) == _comparable(full)
        return
    assert proc.returncode == 130 and "Traceback" not in err, err
    kept = {p.name.split(".")[0] for p in partial.glob("*.entry.json")}
    assert 2 <= len(kept) < 11 and not out.exists()
    import json

    runtimes = {json.loads(p.read_text())["name"]: json.loads(p.read_text())["runtime_s"]
                for p in partial.glob("*.entry.json")}
    r = subprocess.run(_args(out, "--resume"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert _comparable(out) == _comparable(full)
    assert not partial.exists()  # removed once the output is in place
    # the kept candidates were not fitted again: their entries (with the first run's run times) were reused
    manifest = yaml.safe_load((out / "manifest.yaml").read_text())
    got = {e["name"]: e.get("runtime_s") for e in manifest["candidates"] if e["name"] in runtimes}
    assert got == runtimes


def test_resume_refuses_a_partial_run_of_other_inputs(tmp_path):
    out = tmp_path / "c"
    partial = tmp_path / ".c.partial"
    partial.mkdir()
    (partial / "key.json").write_text('{"seed": 99}\n')
    r = subprocess.run(_args(out, "--resume"), capture_output=True, text=True)
    assert r.returncode == 2 and "other inputs or settings" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_ctrl_c_with_parallel_workers_is_one_line(tmp_path):
    """Ctrl-C reaches the whole process group (parent and workers): one line, exit 130, no worker traceback."""
    import os

    out = tmp_path / "j2"
    partial = tmp_path / ".j2.partial"
    proc = subprocess.Popen(_args(out, "--jobs", "2"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 120
    while not list(partial.glob("*.entry.json")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        return  # finished first: nothing to check here
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == ["itmcd: error: interrupted"], err
