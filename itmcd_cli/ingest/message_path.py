"""Foxglove message paths: parse ``/topic.field.sub[index]``, evaluate them on decoded messages.

Decoded messages come in three shapes: ROS 2 (objects with ``__slots__``), protobuf (objects with a
``DESCRIPTOR``) and JSON (dicts). Steps after the topic:

- ``.name``: a field;
- ``[i]``: an element of an array (negative counts from the end);
- ``[key=="value"]`` on an array ``x``: the element of ``x`` at the index where the *sibling* array
  ``key`` holds ``value`` (JointState: ``.position[name=="j1"]``); if there is no sibling array
  ``key`` but the elements are messages with a field ``key``, the one element whose ``key`` equals
  ``value``;
- ``{key=="value"}`` (Foxglove's filter, optionally after ``[:]``): the one element of an array of
  messages whose field ``key`` equals ``value``.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from itmcd_cli.errors import nearest

Getter = Callable[[object], object]


class PathError(ValueError):
    """A path that does not parse, or does not lead to a value in a message."""


@dataclass(frozen=True)
class Step:
    """One step: kind ``field`` (name), ``index`` (index), ``match`` / ``filter`` (key, value)."""

    kind: str
    name: str = ""
    index: int = 0
    key: str = ""
    value: object = None

    def text(self) -> str:
        if self.kind == "field":
            return f".{self.name}"
        if self.kind == "index":
            return f"[{self.index}]"
        val = f'"{self.value}"' if isinstance(self.value, str) else repr(self.value)
        return f"[{self.key}=={val}]" if self.kind == "match" else f"{{{self.key}=={val}}}"


@dataclass(frozen=True)
class MessagePath:
    """A parsed path: the topic (``""`` for a CSV column) and the steps inside its message."""

    text: str
    topic: str
    steps: tuple[Step, ...]


_FIELD = re.compile(r"\.([A-Za-z][A-Za-z0-9_]*)")
_INDEX = re.compile(r"\[\s*(-?\d+)\s*\]")
_ALL = re.compile(r"\[\s*:\s*\]")
_COND = re.compile(
    r"""([\[{])\s*([A-Za-z][A-Za-z0-9_]*)\s*==\s*("[^"]*"|'[^']*'|-?[0-9.eE+-]+|true|false)\s*([\]}])"""
)


def split_topic(text: str, topics: Iterable[str]) -> tuple[str, str] | None:
    """``(topic, rest)`` for the longest known topic that ``text`` starts with, else None."""
    best = None
    for t in topics:
        if text == t or (text.startswith(t) and text[len(t)] in ".[{"):
            if best is None or len(t) > len(best):
                best = t
    if best is None:
        return None
    return best, text[len(best) :]


def parse_steps(rest: str) -> tuple[Step, ...]:
    """Steps of the part after the topic, e.g. ``.position[name=="j1"]``; raises PathError."""
    steps: list[Step] = []
    pos = 0
    while pos < len(rest):
        for pattern in (_FIELD, _INDEX, _ALL, _COND):
            m = pattern.match(rest, pos)
            if m:
                break
        else:
            raise PathError(f'cannot parse {rest[pos:]!r} (expected .field, [index] or [key=="value"])')
        if pattern is _FIELD:
            steps.append(Step("field", name=m.group(1)))
        elif pattern is _INDEX:
            steps.append(Step("index", index=int(m.group(1))))
        elif pattern is _COND:
            opening, key, raw, closing = m.groups()
            if (opening, closing) not in (("[", "]"), ("{", "}")):
                raise PathError(f"unbalanced brackets in {m.group(0)!r}")
            steps.append(Step("match" if opening == "[" else "filter", key=key, value=_literal(raw)))
        pos = m.end()  # `[:]` adds no step: a following {filter} picks one element
    return tuple(steps)


def _literal(raw: str) -> object:
    if raw[0] in "\"'":
        return raw[1:-1]
    if raw in ("true", "false"):
        return raw == "true"
    try:
        return int(raw)
    except ValueError:
        try:
            return float(raw)
        except ValueError:
            raise PathError(f"not a value: {raw!r}") from None


def parse(text: str, topics: Iterable[str]) -> MessagePath:
    """Parse ``text`` against the topics of a recording; raises PathError naming nearby topics."""
    topics = list(topics)
    split = split_topic(text, topics)
    if split is None:
        head = re.split(r"[.\[{]", text, maxsplit=1)[0]
        near = nearest(head, topics, 3, fallback=False, cutoff=0.3)
        hint = f"; nearest: {', '.join(near)}" if near else f"; topics: {', '.join(sorted(topics)[:8])}"
        raise PathError(f"no topic {head!r} in this recording{hint}")
    topic, rest = split
    return MessagePath(text, topic, parse_steps(rest))


# ---------------------------------------------------------------- evaluation


def get_field(obj: object, name: str) -> object:
    """Field ``name`` of a decoded message (dict or object); KeyError if it has none."""
    if isinstance(obj, dict):
        return obj[name]
    if name.startswith("_") or not _is_message(obj):
        raise KeyError(name)
    try:
        return getattr(obj, name)
    except AttributeError:
        raise KeyError(name) from None


def _is_message(obj: object) -> bool:
    if isinstance(obj, (str, bytes, bytearray, int, float, bool)):
        return False
    return isinstance(obj, dict) or hasattr(obj, "DESCRIPTOR") or not is_sequence(obj)


def is_sequence(obj: object) -> bool:
    """Arrays of decoded messages: lists, tuples, array.array, numpy, protobuf repeated fields."""
    if isinstance(obj, (str, bytes, bytearray, dict)):
        return False
    return hasattr(obj, "__len__") and hasattr(obj, "__getitem__") and not hasattr(obj, "DESCRIPTOR")


def evaluate(msg: object, steps: Sequence[Step]) -> object:
    """The value the steps lead to in ``msg``; raises PathError saying which step failed."""
    parent: object = None
    cur = msg
    done = ""
    for step in steps:
        if step.kind == "field":
            try:
                nxt = get_field(cur, step.name)
            except KeyError:
                raise PathError(f"no field {step.name!r} at {done or 'the message'}") from None
            parent, cur = cur, nxt
        elif step.kind == "index":
            if not is_sequence(cur):
                raise PathError(f"{done or 'the message'} is not an array, cannot take [{step.index}]")
            try:
                parent, cur = cur, cur[step.index]
            except IndexError:
                raise PathError(f"index {step.index} outside {done} (length {len(cur)})") from None
        else:
            if not is_sequence(cur):
                raise PathError(f"{done or 'the message'} is not an array, cannot select {step.text()}")
            parent, cur = cur, _select(parent, cur, step, done)
        done += step.text()
    return cur


def _select(parent: object, arr: object, step: Step, done: str) -> object:
    keys = None
    if step.kind == "match" and parent is not None:
        try:
            keys = get_field(parent, step.key)
        except KeyError:
            keys = None
    if keys is not None and is_sequence(keys):
        hits = [i for i, k in enumerate(keys) if k == step.value]
        if not hits:
            raise PathError(f"{step.value!r} not in {step.key} ({_short_list(keys)})")
        if len(hits) > 1:
            raise PathError(f"{step.value!r} appears {len(hits)} times in {step.key}")
        if hits[0] >= len(arr):
            raise PathError(f"{done} has {len(arr)} elements but {step.key} has {len(keys)}")
        return arr[hits[0]]
    found = []
    for el in arr:
        try:
            if get_field(el, step.key) == step.value:
                found.append(el)
        except KeyError:
            raise PathError(f"elements of {done} have no field {step.key!r}") from None
    if len(found) != 1:
        raise PathError(f"{len(found)} elements of {done} have {step.key}=={step.value!r} (expected 1)")
    return found[0]


def _short_list(xs: object) -> str:
    xs = list(xs)
    s = ", ".join(map(str, xs[:8]))
    return s + (", ..." if len(xs) > 8 else "")


def compile_getter(steps: Sequence[Step], style: str) -> Getter:
    """A fast function msg -> value for the steps; ``style`` 'attr' (ROS 2, protobuf) or 'item' (JSON).

    Plain field/index chains become C-level attrgetter/itemgetter calls; anything else (and any
    failure of the fast form) falls back to :func:`evaluate`, which raises a PathError.
    """
    steps = tuple(steps)
    if not steps:
        return lambda msg: msg
    if all(s.kind == "field" for s in steps) and style == "attr":
        fast = operator.attrgetter(".".join(s.name for s in steps))
    elif all(s.kind in ("field", "index") for s in steps):
        parts = []
        for s in steps:
            if s.kind == "field":
                parts.append(operator.attrgetter(s.name) if style == "attr" else operator.itemgetter(s.name))
            else:
                parts.append(operator.itemgetter(s.index))

        def fast(msg: object) -> object:
            for p in parts:
                msg = p(msg)
            return msg
    else:
        return lambda msg: evaluate(msg, steps)

    def getter(msg: object) -> object:
        try:
            return fast(msg)
        except (AttributeError, KeyError, IndexError, TypeError):
            return evaluate(msg, steps)

    return getter


# ---------------------------------------------------------------- listing


def leaf_kind(value: object) -> str | None:
    """``'bool' | 'int' | 'float' | 'string'`` for a scalar, else None."""
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    name = type(value).__module__
    if name == "numpy" and hasattr(value, "dtype") and getattr(value, "ndim", 0) == 0:  # a scalar, not an array
        return "float" if value.dtype.kind == "f" else "int" if value.dtype.kind in "iu" else None
    return None


def is_numeric(value: object) -> bool:
    return leaf_kind(value) in ("bool", "int", "float")


def fields_of(msg: object) -> list[str]:
    """Field names of a decoded message, in definition order."""
    if isinstance(msg, dict):
        return [str(k) for k in msg]
    desc = getattr(msg, "DESCRIPTOR", None)
    if desc is not None and hasattr(desc, "fields"):
        return [f.name for f in desc.fields]
    slots = getattr(type(msg), "__slots__", None)
    if slots:
        return [s for s in slots if not s.startswith("_")]
    return [k for k in getattr(msg, "__dict__", {}) if not k.startswith("_")]


def list_paths(msg: object, prefix: str = "", max_elements: int = 12) -> list[tuple[str, str]]:
    """``(path, kind)`` for every scalar leaf of ``msg`` (kind as :func:`leaf_kind`, or ``'array'``
    summarising a long/binary array as ``path[0..N-1]``). Parallel arrays with a sibling array of
    unique names are listed by name, ``position[name=="j1"]``."""
    out: list[tuple[str, str]] = []
    _walk(msg, prefix, out, max_elements)
    return out


def _walk(value: object, path: str, out: list, max_el: int) -> None:
    kind = leaf_kind(value)
    if kind is not None:
        out.append((path, kind))
        return
    if isinstance(value, (bytes, bytearray)):
        out.append((f"{path}[0..{len(value) - 1}]" if value else f"{path}[]", "bytes"))
        return
    if is_sequence(value):
        n = len(value)
        if n == 0:
            out.append((f"{path}[]", "empty array"))
            return
        first = value[0]
        if leaf_kind(first) is not None:
            ek = leaf_kind(first)
            if n > max_el:
                out.append((f"{path}[0..{n - 1}]", f"{ek} array"))
                return
            for i in range(n):
                out.append((f"{path}[{i}]", ek))
            return
        key = _element_key(value)
        if key is not None and n <= max_el:
            for el in value:
                _walk(el, f'{path}[{key}=="{get_field(el, key)}"]', out, max_el)
            return
        for i in range(min(n, 3)):
            _walk(value[i], f"{path}[{i}]", out, max_el)
        if n > 3:
            out.append((f"{path}[3..{n - 1}]", "more elements like the above"))
        return
    names = fields_of(value)
    keys = _name_arrays(value, names)
    for name in names:
        try:
            sub = get_field(value, name)
        except KeyError:
            continue
        if keys and name not in keys and is_sequence(sub) and len(sub) and is_numeric(sub[0]):
            key = next((k for k, arr in keys.items() if len(arr) == len(sub)), None)
            if key is not None:
                kind = leaf_kind(sub[0])
                out.extend((f'{path}.{name}[{key}=="{label}"]', kind) for label in keys[key])
                continue
        _walk(sub, f"{path}.{name}", out, max_el)


def _element_key(arr: object) -> str | None:
    """A ``*name*`` string field whose values tell the elements of an array of messages apart."""
    first = arr[0]
    if leaf_kind(first) is not None or is_sequence(first):
        return None
    for key in sorted((n for n in fields_of(first) if "name" in n.lower()), key=lambda n: n != "name"):
        try:
            vals = [get_field(el, key) for el in arr]
        except KeyError:
            continue
        if all(isinstance(v, str) and v for v in vals) and len(set(vals)) == len(vals):
            return key
    return None


def _name_arrays(msg: object, names: list[str]) -> dict[str, list[str]]:
    """Sibling arrays of unique strings called ``*name*`` (``name`` first) that key parallel arrays."""
    found = {}
    for name in sorted((n for n in names if "name" in n.lower()), key=lambda n: n != "name"):
        try:
            arr = get_field(msg, name)
        except KeyError:
            continue
        if (
            is_sequence(arr)
            and len(arr)
            and all(isinstance(x, str) for x in arr)
            and len(set(arr)) == len(arr)
        ):
            found[name] = list(arr)
    return found

