"""Helpers shared by the tests that run the command line as a user would (no tests here)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from itmcd_cli.io.demoset import write_demoset
from itmcd_cli.io.files import output_dir
from itmcd_cli.model.demos import DemoSet


def itmcd(*args, cwd=None) -> subprocess.CompletedProcess:
    """``python -m itmcd_cli ARGS`` in a subprocess; text output captured."""
    return subprocess.run([sys.executable, "-m", "itmcd_cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def write_set(folder: Path, ds: DemoSet) -> Path:
    """Write a demo set to ``folder`` as ``itmcd`` would."""
    with output_dir(folder) as tmp:
        write_demoset(tmp, ds)
    return folder


def one_error_line(r: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit code 2 and exactly one ``itmcd: error:`` line on stderr containing every needle; no traceback."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and lines[0].startswith("itmcd: error: ")
    for n in needles:
        assert n in lines[0], (n, lines[0])


def listing(root: Path) -> set:
    """Every path under ``root``, relative to it (to check that a failed command wrote nothing)."""
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def refuses_existing_out(root: Path, out: Path, run) -> None:
    """``run(out)`` on an existing ``out`` without --force: one error line naming ``out`` and --force,
    nothing under ``root`` written, removed or changed."""
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    before = listing(root)
    one_error_line(run(out), str(out), "--force")
    assert listing(root) == before and (out / "keep.txt").read_text() == "mine"
