"""Demo-set folders (``itmcd.demoset/1``): ``manifest.yaml`` plus one ``.npz`` per demo."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.files import dump_yaml, read_validated, sha256_tree
from itmcd_cli.model.demos import Demo, DemoSet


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


def cut_demoset(ds: DemoSet, ends: dict[str, int]) -> DemoSet:
    """``ds`` with demo ``d`` keeping its first ``ends[d.id]`` steps (a demo not named is kept whole).

    Every end must be at least 2 (a demo needs a transition) and at most the demo's length."""
    where = f"{ds.path or 'demos'}/manifest.yaml"
    unknown = sorted(set(ends) - {d.id for d in ds.demos})
    if unknown:
        raise ItmcdError(f"no demo {unknown[0]!r} in the set", where=where, field="$.demos")
    demos = []
    for d in ds.demos:
        end = ends.get(d.id, d.steps)
        if isinstance(end, bool) or not isinstance(end, (int, np.integer)) or not 2 <= int(end) <= d.steps:
            raise ItmcdError(f"demo {d.id!r}: end must be an integer step in 2..{d.steps}, got {end!r}",
                             where=where, field="$.demos")
        end = int(end)
        src = {**d.source, "cut": {"end_step": end, "of_steps": d.steps}} if end < d.steps else dict(d.source)
        demos.append(Demo(d.id, d.t[:end], d.states[:end], d.actions[:end],
                          None if d.labels is None else d.labels[:end], src))
    return DemoSet(ds.state_names, ds.action_names, ds.rate_hz, tuple(demos), ds.label_names, dict(ds.provenance))
