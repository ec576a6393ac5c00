"""Export a model's FSA: a structure view in YAML and Graphviz dot written by our own code.

svg/png are rendered by Graphviz ``dot`` when it is installed; without it the .dot is still written.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.files import dump_yaml, output_dir, provenance
from itmcd_cli.model.fsa import START, children, etas, graph, parents
from itmcd_cli.model.task import Model

FORMATS = ("yaml", "dot", "svg", "png")


def structure(model: Model) -> dict:
    """The FSA as plain data: nodes with parents, children and eta; edges; start; k."""
    from itmcd_cli.model.task import n_params

    g = graph([nd.id for nd in model.nodes], model.edges, model.start)
    eta = etas([nd.id for nd in model.nodes], model.edges, model.start)
    name = {nd.id: nd.name for nd in model.nodes}
    nodes = [{"id": nd.id, "name": nd.name,
              "parents": [p if p == START else name[p] for p in parents(g, nd.id)],
              "children": [name[c] for c in children(g, nd.id)], "eta": eta[nd.id]}
             for nd in sorted(model.nodes, key=lambda x: x.id)]
    return {
        "format": "itmcd.fsa/1",
        "name": model.name,
        "nodes": nodes,
        "edges": [[name[a], name[b]] for a, b in sorted(model.edges)],
        "start": [name[s] for s in sorted(model.start)],
        "k": n_params(model),
    }


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_dot(model: Model) -> str:
    """Deterministic dot text: sorted nodes and edges, quoted identifiers, START drawn as a point."""
    name = {nd.id: nd.name for nd in model.nodes}
    lines = [f"digraph {_q(model.name)} {{", "  rankdir=LR;", '  node [shape=ellipse, fontname="Helvetica"];',
             f"  {_q(START)} [shape=point, width=0.15, label={_q('')}];"]
    for i in sorted(name):
        lines.append(f"  {_q(f'n{i}')} [label={_q(name[i])}];")
    for s in sorted(model.start):
        lines.append(f"  {_q(START)} -> {_q(f'n{s}')};")
    for a, b in sorted(model.edges):
        lines.append(f"  {_q(f'n{a}')} -> {_q(f'n{b}')};")
    lines.append("}")
    return "\n".join(lines) + "\n"


MISSING_DOT = "Graphviz 'dot' not found (apt install graphviz)"


def render(dot_path: Path, fmt: str) -> str | None:
    """Render ``dot_path`` to ``fmt`` beside it; returns a warning when Graphviz is missing or fails."""
    exe = shutil.which("dot")
    if exe is None:
        return f"{fmt} not written: {MISSING_DOT}"
    out = dot_path.with_suffix(f".{fmt}")
    proc = subprocess.run([exe, f"-T{fmt}", str(dot_path), "-o", str(out)], capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[0]
        return f"{fmt} not written: Graphviz 'dot' failed on {dot_path.name}: {first}"
    return None


def write_views(folder: Path, model: Model, formats, stem: str = "model") -> list[str]:
    """Write the chosen views of ``model`` into ``folder``; returns warnings, one line each: without
    Graphviz one line for all the images not written (``png and svg not written: ...``); the .dot is there."""
    folder = Path(folder)
    if "yaml" in formats:
        (folder / f"{stem}.yaml").write_text(dump_yaml(structure(model)))
    dot_path = folder / f"{stem}.dot"
    if {"dot", "svg", "png"} & set(formats):
        dot_path.write_text(to_dot(model))
    images = [fmt for fmt in ("png", "svg") if fmt in formats]
    if images and shutil.which("dot") is None:
        return [f"{' and '.join(images)} not written: {MISSING_DOT}"]
    return [w for w in (render(dot_path, fmt) for fmt in images) if w]


def export_model(model: Model, out: Path, formats, *, force: bool = False, command: str | None = None) -> list[str]:
    """Write the views of ``formats`` and ``provenance.yaml`` into ``out`` atomically; returns warnings."""
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ItmcdError(f"unknown format {bad[0] if bad else '(none)'}; expected some of {','.join(FORMATS)}",
                         where="--format")
    with output_dir(out, force=force) as tmp:
        warnings = write_views(tmp, model, formats)
        (tmp / "provenance.yaml").write_text(dump_yaml(provenance(command=command, model=model.name,
                                                                      model_provenance=model.provenance)))
    return warnings
