"""Every example a user reads runs: the ``Example:`` lines of every command's ``--help`` (in pipeline order,
each using what the ones before it wrote) and the README's shell blocks.

README convention: a fenced block marked ``sh`` is a walkthrough that runs as written (from the repository's
root, with ``itmcd`` on the PATH); blocks marked ``shell`` are set-up commands (make, pip), checked only for
the make targets they name.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import typer

from itmcd_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def help_examples() -> list[str]:
    """``Example:`` commands of every (sub)command's help, in the order ``itmcd --help`` lists them."""
    out = []

    def walk(cmd):
        text = cmd.help or ""
        for para in re.split(r"\n\s*\n", text):
            para = " ".join(line.strip() for line in para.strip().splitlines())
            if para.startswith("Example: "):
                out.append(para[len("Example: "):])
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    walk(typer.main.get_command(app))
    return out


def sandbox(tmp_path: Path) -> Path:
    """A folder that looks like the repository's root (data/ and schemas/ linked), with nothing else."""
    for name in ("data", "schemas"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def shell(cmd: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run(["bash", "-euo", "pipefail", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=900)


def test_every_command_has_an_example():
    cmds = typer.main.get_command(app).commands
    names = [n for n, c in cmds.items() if not getattr(c, "commands", None)]
    names += [f"sim {n}" for n in cmds["sim"].commands]
    examples = help_examples()
    for n in names:
        assert any(e.startswith(f"itmcd {n} ") for e in examples), n


def test_help_examples_run_in_order(tmp_path):
    root = sandbox(tmp_path)
    for ex in help_examples():
        assert ex.startswith("itmcd "), ex
        r = shell(ex, root)
        assert r.returncode == 0, f"{ex}\n{r.stderr}"


def readme_blocks(lang: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.M | re.S)


def test_readme_setup_blocks_name_real_make_targets():
    targets = set(re.findall(r"^([A-Za-z][\w-]*):", (ROOT / "Makefile").read_text(), flags=re.M))
    named = {m for block in readme_blocks("shell") for m in re.findall(r"^make ([\w-]+)", block, flags=re.M)}
    assert {"demo", "test"} <= named and named <= targets, named - targets


def test_readme_walkthrough_runs(tmp_path):
    root = sandbox(tmp_path)
    blocks = readme_blocks("sh")
    assert blocks, "the README has a walkthrough"
    for block in blocks:
        script = "\n".join(line for line in block.splitlines() if not line.lstrip().startswith("#"))
        r = shell(script, root)
        assert r.returncode == 0, f"{block}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    for block in blocks:  # every path a command reads exists now
        for token in shlex.split(block, comments=True):
            if token.startswith("data/"):
                assert (root / token).exists(), token


def test_flags_show_no_value_placeholder():
    """A flag takes no value (``--json``, not ``--json <bool>``): the help must not suggest one (typer's own
    ``--help`` line aside)."""
    cmds = typer.main.get_command(app)
    names = [[n] for n, c in cmds.commands.items() if not getattr(c, "commands", None)]
    names += [["sim", n] for n in cmds.commands["sim"].commands]
    for words in [[]] + names:
        r = subprocess.run([sys.executable, "-m", "itmcd_cli", *words, "--help"], capture_output=True, text=True,
                           env={**os.environ, "COLUMNS": "200"})
        ours = [line for line in r.stdout.splitlines() if "--help" not in line]  # typer's own -h aside
        assert r.returncode == 0 and not any("<bool>" in line for line in ours), words
