"""Files at the edge: YAML, JSON-Schema validation, hashes and provenance, atomic output folders.

Every file carries ``format: NAME/VERSION`` and is validated against ``schemas/NAME.schema.json``
on read; errors name the file and the field (``FILE: $.nodes[2].init: expected 12 numbers``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import operator
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from itmcd_cli import __version__
from itmcd_cli.errors import ItmcdError, nearest

if TYPE_CHECKING:
    import jsonschema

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


_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's C loader where available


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
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ItmcdError(f"not valid YAML{at}: {problem}", where=str(path)) from None


# ---------------------------------------------------------------- schemas


@cache
def schema_of(name: str) -> dict:
    """``schemas/<name>.schema.json`` as a dict."""
    return json.loads((resources.files("itmcd_cli.schemas") / f"{name}.schema.json").read_text())


@cache
def _validator(name: str) -> jsonschema.protocols.Validator:
    import jsonschema  # only for a document the fast check does not pass (its import costs ~50 ms)

    return jsonschema.Draft202012Validator(schema_of(name))


# the keywords the fast check knows; a schema using any other is left to jsonschema
_KNOWN = {"$schema", "$id", "title", "description", "type", "const", "enum", "properties", "required",
          "additionalProperties", "items", "minItems", "maxItems", "uniqueItems", "minLength", "pattern", "minimum",
          "maximum", "exclusiveMinimum"}


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


_TYPES = {"object": lambda x: isinstance(x, dict), "array": lambda x: isinstance(x, list),
          "string": lambda x: isinstance(x, str), "boolean": lambda x: isinstance(x, bool),
          "null": lambda x: x is None, "number": _is_number,
          "integer": lambda x: _is_number(x) and (isinstance(x, int) or x.is_integer())}
Check = Callable[[object], bool]


def conforms(doc: object, schema: str) -> bool:
    """True only if ``doc`` satisfies ``schemas/<schema>.schema.json`` (JSON Schema 2020-12): a fast check
    without jsonschema for schemas using only the keywords of ``_KNOWN``. False means "not shown here": the
    document is invalid, or it holds something this check does not decide (non-string keys, constants or
    unique items); :func:`validate` then asks jsonschema, which also words the error.
    A test checks that it never passes a document jsonschema rejects."""
    check = _compiled(schema)
    return check is not None and check(doc)


@cache
def _compiled(schema: str) -> Check | None:
    return _compile(schema_of(schema))


def _compile(s: object) -> Check | None:
    """A predicate for the subschema ``s`` (True only where it holds), None when ``s`` uses something else."""
    if isinstance(s, bool):
        return lambda x: s
    if not isinstance(s, dict) or not s.keys() <= _KNOWN:
        return None
    checks: list[Check] = []
    if "type" in s:
        names = s["type"] if isinstance(s["type"], list) else [s["type"]]
        if not all(isinstance(u, str) and u in _TYPES for u in names):
            return None
        types = [_TYPES[u] for u in names]
        checks.append(types[0] if len(types) == 1 else lambda x: any(f(x) for f in types))
    if "const" in s or "enum" in s:
        allowed = s["enum"] if "enum" in s else [s["const"]]
        if not (isinstance(allowed, list) and all(isinstance(a, str) for a in allowed)):
            return None
        checks.append(lambda x: isinstance(x, str) and x in allowed)
    props = {k: _compile(v) for k, v in s.get("properties", {}).items()}
    extra = _compile(s.get("additionalProperties", True))
    required = s.get("required", [])
    if None in props.values() or extra is None or not isinstance(required, list):
        return None
    if props or required or "additionalProperties" in s:
        checks.append(lambda x: not isinstance(x, dict) or (
            all(isinstance(k, str) for k in x) and all(k in x for k in required)
            and all(props.get(k, extra)(v) for k, v in x.items())))
    items = _compile(s.get("items", True))
    if items is None:
        return None
    lo, hi, unique = s.get("minItems", 0), s.get("maxItems", float("inf")), s.get("uniqueItems", False)
    if "items" in s or lo or "maxItems" in s or unique:
        checks.append(lambda x: not isinstance(x, list) or (
            lo <= len(x) <= hi and all(items(v) for v in x)
            and (not unique or (all(isinstance(v, str) for v in x) and len(set(x)) == len(x)))))
    min_len, pattern = s.get("minLength", 0), re.compile(s["pattern"]) if "pattern" in s else None
    if min_len or pattern is not None:
        checks.append(lambda x: not isinstance(x, str) or (
            len(x) >= min_len and (pattern is None or pattern.search(x) is not None)))
    bounds = [(op, s[k]) for k, op in (("minimum", operator.ge), ("maximum", operator.le),
                                        ("exclusiveMinimum", operator.gt)) if k in s]
    if not all(_is_number(b) for _, b in bounds):
        return None
    if bounds:
        checks.append(lambda x: not _is_number(x) or all(op(x, b) for op, b in bounds))
    return (lambda x: True) if not checks else checks[0] if len(checks) == 1 else lambda x: all(c(x) for c in checks)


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
    expected = schema_of(schema)["properties"]["format"]["const"]
    if fmt != expected:
        raise ItmcdError(f"unknown format tag {fmt!r}, expected {expected!r}", where=where, field="$.format")
    # an unknown key first (a typo explains the "required" error beside it), then by position
    errors = [] if conforms(doc, schema) else sorted(
        _validator(schema).iter_errors(doc),
        key=lambda e: (e.validator != "additionalProperties", [str(p) for p in e.absolute_path]),
    )
    if errors:
        err = errors[0]
        if err.validator == "additionalProperties":
            key, message = _unknown_key(err)
            raise ItmcdError(message, where=where, field=json_path([*err.absolute_path, key]))
        raise ItmcdError(_schema_message(err), where=where, field=json_path(err.absolute_path))
    _check_finite(doc, [], where)
    return doc


def _unknown_key(err: jsonschema.ValidationError) -> tuple[str, str]:
    """The first key an object's schema does not know, and ``unknown key 'rate' (did you mean 'rate_hz'?)``."""
    known = list(err.schema.get("properties", {}))
    patterns = list(err.schema.get("patternProperties", {}))
    extra = [k for k in err.instance if k not in known and not any(re.search(p, str(k)) for p in patterns)]
    key = str(extra[0]) if extra else "?"
    near = nearest(key, known, 1, fallback=False)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return key, f"unknown key {key!r}{hint}; known keys: {', '.join(known)}"


def _schema_message(err: jsonschema.ValidationError) -> str:
    if err.validator == "oneOf" and all(set(s) == {"required"} for s in err.validator_value):
        options = [k for s in err.validator_value for k in s["required"]]
        given = [k for k in options if isinstance(err.instance, dict) and k in err.instance]
        got = f"got {' and '.join(given)}" if given else "got none"
        return f"expected exactly one of {', '.join(options)}, {got}"
    if err.validator in ("oneOf", "anyOf") and "description" in err.schema:
        return f"expected {err.schema['description']}, got {_short(err.instance)}"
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


NUMERIC_LIBRARIES = ("numpy", "scipy", "scikit-learn", "numba")  # their versions can move the last digits


@cache
def library_versions() -> dict[str, str]:
    """The installed versions of the numeric libraries the results depend on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in NUMERIC_LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def provenance(inputs: list[Path] | None = None, *, command: str | None = None, **params) -> dict:
    """Tool version, the command that made the output (given by the caller: the command line, or the
    API call), the inputs' sha256, the numeric libraries' versions, and any parameters (seed, ...)."""
    out = {"tool": "itmcd", "version": __version__, "command": command or "itmcd (Python API)",
           "libraries": library_versions()}
    if inputs:
        out["inputs"] = [{"path": str(p), "sha256": sha256_tree(p)} for p in inputs]
    out.update({k: v for k, v in params.items() if v is not None})
    return out


# ---------------------------------------------------------------- atomic outputs


def check_output(path: Path, *, force: bool = False) -> None:
    """Refuse an existing output unless ``force`` (call it before long work; :func:`output_dir` calls it too)."""
    if Path(path).exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(path))


def _umask() -> int:
    """The process's umask (reading it means setting it; it is put back at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def output_dir(path: Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success rename it into place.

    An existing ``path`` is an error unless ``force``; on any failure nothing is left behind. The folder
    gets the permissions ``mkdir`` would give it (0o777 less the umask), not mkdtemp's private 0o700.
    """
    path = Path(path)
    check_output(path, force=force)
    parent = path.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ItmcdError(f"cannot create folder: {exc.strerror}", where=str(parent)) from None
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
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
