"""The layout's rules, read from the import statements of the package (every import, including those
inside functions): the math imports no file format, the command line and the experiments reach the
pipeline through the public API only."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "itmcd_cli"


def imports_of(path: Path) -> set[str]:
    """Absolute module names imported by ``path`` (``from itmcd_cli.io import files`` -> itmcd_cli.io.files)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the file's package
                parts = list(path.relative_to(PKG.parent).with_suffix("").parts)[: -node.level]
                base = ".".join([*parts, *([base] if base else [])])
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names}
    return out


def project_imports(folder: str) -> dict[str, set[str]]:
    files = [PKG / folder] if folder.endswith(".py") else sorted((PKG / folder).rglob("*.py"))
    return {str(f.relative_to(PKG)): {m for m in imports_of(f) if m.startswith("itmcd_cli")} for f in files}


def offending(folder: str, allowed) -> dict[str, list[str]]:
    bad = {}
    for f, mods in project_imports(folder).items():
        wrong = sorted(m for m in mods if not allowed(m))
        if wrong:
            bad[f] = wrong
    return bad


def test_imports_are_read():
    """The reader sees the imports it must judge (so the rules below can fail)."""
    assert "itmcd_cli.io.files" in project_imports("io/model_file.py")["io/model_file.py"]
    assert "itmcd_cli.model.fsa" in project_imports("model/task.py")["model/task.py"]
    assert "itmcd_cli.sim.recording" in project_imports("sim/blocksort.py")["sim/blocksort.py"]


def test_model_imports_no_file_format_and_nothing_above_it():
    higher = ("itmcd_cli.io", "itmcd_cli.ingest", "itmcd_cli.learn", "itmcd_cli.select", "itmcd_cli.experiments",
              "itmcd_cli.cli", "itmcd_cli.api", "itmcd_cli.sim", "itmcd_cli.progress")
    assert offending("model", lambda m: not m.startswith(higher)) == {}
    third_party = {m for f in (PKG / "model").rglob("*.py") for m in imports_of(f)}
    assert not third_party & {"yaml", "jsonschema", "mcap", "h5py", "typer", "matplotlib"}


def test_io_imports_only_the_model():
    higher = ("itmcd_cli.ingest", "itmcd_cli.learn", "itmcd_cli.select", "itmcd_cli.experiments", "itmcd_cli.cli",
              "itmcd_cli.api")
    assert offending("io", lambda m: not m.startswith(higher)) == {}


def test_stages_do_not_reach_up():
    up = ("itmcd_cli.experiments", "itmcd_cli.cli", "itmcd_cli.api")
    for folder in ("ingest", "learn", "select", "sim"):
        assert offending(folder, lambda m: not m.startswith(up)) == {}, folder


def test_cli_and_experiments_call_the_public_api_only():
    def api_only(m: str) -> bool:
        return m in ("itmcd_cli", "itmcd_cli.__version__") or m.startswith(
            ("itmcd_cli.api", "itmcd_cli.errors", "itmcd_cli.experiments", "itmcd_cli.sim"))

    assert offending("cli.py", api_only) == {}
    assert offending("experiments", api_only) == {}


def test_no_command_line_is_read_below_the_cli():
    """Provenance is passed in: only the command line module may look at ``sys.argv``."""
    readers = sorted(str(f.relative_to(PKG)) for f in PKG.rglob("*.py")
                     if "sys.argv" in f.read_text() and f.name not in ("cli.py",))
    assert readers == []
