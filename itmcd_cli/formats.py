"""File formats at the edge: YAML/JSON-Schema validation, demo sets, atomic outputs, hashes.

Every file carries ``format: NAME/VERSION`` and is validated against ``schemas/NAME.schema.json``
on read; errors name the file and the field (``FILE: $.nodes[2].init: expected 12 numbers``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import jsonschema
import numpy as np
import yaml

from itmcd_cli import __version__
from itmcd_cli.errors import ItmcdError

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"


# ---------------------------------------------------------------- YAML


class _Dumper(yaml.SafeDumper):
    """Block style for mappings, flow style for lists of scalars (vectors and matrix rows)."""


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flow = all(not isinstance(x, dict | list) for x in data) or all(
        isinstance(x, list) and all(not isinstance(y, dict | list) for y in x) for x in data
    )
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow and len(data) > 0)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(tuple, _represent_list)


def dump_yaml(obj: dict) -> str:
    """YAML text of plain data (dicts keep their order), deterministic."""
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100000)


def load_yaml(path: Path) -> object:
    """Parse a YAML file; a missing/unreadable file or a syntax error is an ItmcdError naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ItmcdError("file not found", where=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ItmcdError(f"cannot read ({exc.__class__.__name__}: {exc})", where=str(path)) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ItmcdError(f"not valid YAML{at}: {problem}", where=str(path)) from None


# ---------------------------------------------------------------- schemas


@cache
def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text())
    return jsonschema.Draft202012Validator(schema)


def json_path(parts) -> str:
    """``['nodes', 2, 'init']`` -> ``$.nodes[2].init``."""
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def validate(doc: object, schema: str, where: str) -> dict:
    """Validate ``doc`` against ``schemas/<schema>.schema.json``; return it, or raise naming the field."""
    if not isinstance(doc, dict):
        raise ItmcdError(f"expected a mapping with format: itmcd.{schema}/1", where=where, field="$")
    fmt = doc.get("format")
    expected = _validator(schema).schema["properties"]["format"]["const"]
    if fmt != expected:
        raise ItmcdError(f"unknown format tag {fmt!r}, expected {expected!r}", where=where, field="$.format")
    errors = sorted(_validator(schema).iter_errors(doc), key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        err = errors[0]
        raise ItmcdError(_schema_message(err), where=where, field=json_path(err.absolute_path))
    _check_finite(doc, [], where)
    return doc


def _schema_message(err: jsonschema.ValidationError) -> str:
    if err.validator == "required":
        return err.message.replace("is a required property", "is required")
    if err.validator == "type":
        return f"expected {err.validator_value}, got {_short(err.instance)}"
    if err.validator == "enum":
        return f"expected one of {err.validator_value}, got {_short(err.instance)}"
    return err.message if len(err.message) < 200 else err.message[:200] + "..."


def _short(x: object) -> str:
    s = repr(x)
    return s if len(s) < 60 else s[:57] + "..."


def _check_finite(x: object, path: list, where: str) -> None:
    if isinstance(x, float) and not math.isfinite(x):
        raise ItmcdError(f"expected a finite number, got {x}", where=where, field=json_path(path))
    if isinstance(x, dict):
        for k, v in x.items():
            _check_finite(v, [*path, k], where)
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _check_finite(v, [*path, i], where)


def read_validated(path: Path, schema: str) -> dict:
    return validate(load_yaml(path), schema, str(path))


# ---------------------------------------------------------------- hashes and provenance


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sha256_tree(path: Path) -> str:
    """Hash of a file, or of a folder's files (names and contents, sorted)."""
    path = Path(path)
    if path.is_file():
        return sha256_file(path)
    h = hashlib.sha256()
    for p in sorted(q for q in path.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(path)).encode() + b"\0" + sha256_file(p).encode())
    return h.hexdigest()


def provenance(inputs: list[Path] | None = None, **params) -> dict:
    """Tool version, the command line, the inputs' sha256, and any parameters (seed, ...)."""
    out = {"tool": "itmcd", "version": __version__, "command": " ".join(["itmcd", *sys.argv[1:]])}
    if inputs:
        out["inputs"] = [{"path": str(p), "sha256": sha256_tree(p)} for p in inputs]
    out.update({k: v for k, v in params.items() if v is not None})
    return out


# ---------------------------------------------------------------- atomic outputs


@contextlib.contextmanager
def output_dir(path: Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success rename it into place.

    An existing ``path`` is an error unless ``force``; on any failure nothing is left behind.
    """
    path = Path(path)
    if path.exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(path))
    parent = path.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ItmcdError(f"cannot create folder: {exc.strerror}", where=str(parent)) from None
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.replace(path, old / "x")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------- demo sets


@dataclass(frozen=True)
class Demo:
    """One demonstration: ``t (T,)`` seconds, ``states (T, n)``, ``actions (T, m)``, ``labels (T,)`` int."""

    id: str
    t: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    labels: np.ndarray | None = None
    source: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.states.shape[0])


@dataclass(frozen=True)
class DemoSet:
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    rate_hz: float
    demos: tuple[Demo, ...]
    label_names: tuple[str, ...] | None = None
    provenance: dict = field(default_factory=dict)
    path: str | None = None
    sha256: str | None = None

    def ref(self) -> dict:
        """``{path, sha256}`` of the folder this set was read from."""
        return {"path": self.path, "sha256": self.sha256}


def read_demoset(path: Path) -> DemoSet:
    """Read ``SET/manifest.yaml`` and its npz files, checking shapes and finiteness."""
    path = Path(path)
    if not path.is_dir():
        raise ItmcdError("demo set folder not found" if not path.exists() else "expected a demo set folder",
                         where=str(path))
    mpath = path / "manifest.yaml"
    doc = read_validated(mpath, "demoset")
    n, m = len(doc["state_names"]), len(doc["action_names"])
    labels_n = len(doc.get("label_names") or [])
    demos = []
    seen = set()
    for i, entry in enumerate(doc["demos"]):
        where, fld = str(mpath), f"$.demos[{i}]"
        if entry["id"] in seen:
            raise ItmcdError(f"duplicate demo id {entry['id']!r}", where=where, field=fld + ".id")
        seen.add(entry["id"])
        fpath = path / entry["file"]
        try:
            with np.load(fpath, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise ItmcdError("demo file not found", where=str(fpath)) from None
        except Exception as exc:  # numpy raises many types for a damaged npz
            raise ItmcdError(f"not a readable .npz ({exc.__class__.__name__})", where=str(fpath)) from None
        for key in ("t", "states", "actions"):
            if key not in arrays:
                raise ItmcdError(f"missing array {key!r}", where=str(fpath))
        t = np.asarray(arrays["t"], dtype=float)
        s = np.asarray(arrays["states"], dtype=float)
        a = np.asarray(arrays["actions"], dtype=float)
        T = entry["steps"]
        for key, arr, shape in (("t", t, (T,)), ("states", s, (T, n)), ("actions", a, (T, m))):
            if arr.shape != shape:
                raise ItmcdError(f"expected shape {shape}, got {arr.shape}", where=str(fpath), field=key)
            bad = ~np.isfinite(arr)
            if bad.any():
                idx = np.argwhere(bad)[0]
                col = ""
                if arr.ndim == 2:
                    names = doc["state_names"] if key == "states" else doc["action_names"]
                    col = f" ({names[idx[1]]})"
                raise ItmcdError(f"non-finite value at row {idx[0]}{col}", where=str(fpath), field=key)
        if np.any(np.diff(t) <= 0):
            raise ItmcdError("times must increase strictly", where=str(fpath), field="t")
        labels = None
        if "labels" in arrays:
            labels = np.asarray(arrays["labels"])
            if labels.shape != (T,) or not np.issubdtype(labels.dtype, np.integer):
                raise ItmcdError(f"expected ({T},) integers", where=str(fpath), field="labels")
            if labels.size and (labels.min() < -1 or labels.max() >= labels_n):
                raise ItmcdError(f"label index outside label_names (0..{labels_n - 1}, -1 = none)",
                                 where=str(fpath), field="labels")
        demos.append(Demo(entry["id"], t, s, a, labels, dict(entry.get("source") or {})))
    return DemoSet(
        state_names=tuple(doc["state_names"]),
        action_names=tuple(doc["action_names"]),
        rate_hz=float(doc["rate_hz"]),
        demos=tuple(demos),
        label_names=tuple(doc["label_names"]) if doc.get("label_names") is not None else None,
        provenance=dict(doc.get("provenance") or {}),
        path=str(path),
        sha256=sha256_tree(path),
    )


def write_demoset(folder: Path, ds: DemoSet) -> None:
    """Write ``ds`` into an existing empty ``folder`` (use inside :func:`output_dir`)."""
    folder = Path(folder)
    entries = []
    for d in ds.demos:
        fname = f"{d.id}.npz"
        arrays = {"t": d.t, "states": d.states, "actions": d.actions}
        if d.labels is not None:
            arrays["labels"] = np.asarray(d.labels, dtype=np.int64)
        np.savez(folder / fname, **arrays)
        entry = {"id": d.id, "file": fname, "steps": d.steps}
        if d.source:
            entry["source"] = d.source
        entries.append(entry)
    doc = {
        "format": "itmcd.demoset/1",
        "state_names": list(ds.state_names),
        "action_names": list(ds.action_names),
        "rate_hz": float(ds.rate_hz),
    }
    if ds.label_names is not None:
        doc["label_names"] = list(ds.label_names)
    doc["demos"] = entries
    if ds.provenance:
        doc["provenance"] = ds.provenance
    (folder / "manifest.yaml").write_text(dump_yaml(doc))
