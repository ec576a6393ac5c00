"""``itmcd ingest`` and ``itmcd inspect``: recordings (MCAP, rosbag2 folders, ROS 1 bags, CSV, HDF5) -> a demo set.

An MCAP file, rosbag2 folder or CSV file is one demo (id = the file stem, or the folder name of a
bag); an HDF5 file holds one demo per ``data/demo_N`` group (ids ``<stem>_demo_N``;
``FILE.hdf5#demo_N`` picks one; :mod:`itmcd_cli.ingest.hdf5_source`). Every mapped signal is
resampled onto ``clock.rate_hz`` over the time range all mapped state/action signals share (see
:mod:`itmcd_cli.ingest.resample`: ``linear`` by default, ``hold`` never looks ahead). A gap in a
``linear`` signal longer than its entry's ``max_gap_s`` (default ``clock.max_gap_s``, 0.5 s) inside
that range is an error naming the topic and the time; a ``hold`` signal (a command topic that
publishes on change) is held across its pauses unless its entry sets ``max_gap_s``. When the clock
looks like the wrong unit (a signal's median sample step is 10 clock periods or more, as when a CSV
``t`` is in milliseconds) the errors the clock causes say so. Derived entries (``distance``,
``difference``) are computed from their resampled parts (:mod:`itmcd_cli.ingest.mapping`).
Demo times ``t`` are seconds from the start of that range; its absolute start is in the demo's
``source.range.start_ns``.

Labels: the label topic's strings are held until the next label message; ``labels`` index
``label_names``, -1 before the first label message. ``label_names`` lists every label string in
the order first seen (time order within a source, sources in command-line order).

``clock.time: header`` takes each message's ``header.stamp`` (or a top-level ``timestamp``, as in
Foxglove schemas); a mapped state/action topic without one is an error, a label topic without one
(std_msgs/String) uses log time. MCAP files and rosbag2 folders with mcap storage are read by
:mod:`itmcd_cli.ingest.mcap_source`, ROS 1 ``.bag`` files and rosbag2 folders with sqlite3 storage
(told apart by ``metadata.yaml``'s ``storage_identifier``) by :mod:`itmcd_cli.ingest.bag_source`
(``rosbags``). Only mapped topics are decoded; raw samples are kept as compact
arrays (8 bytes per value and stamp) until resampling, so memory grows with the mapped samples,
not with the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.bag_source import read_bag, rosbags_kind
from itmcd_cli.ingest.csv_source import is_csv, read_csv_source
from itmcd_cli.ingest.hdf5_source import demo_ids, is_hdf5, read_hdf5, split_selector
from itmcd_cli.ingest.mapping import Entry, Mapping, load_mapping
from itmcd_cli.ingest.mcap_source import read_mcap
from itmcd_cli.ingest.resample import Signal, SourceData, find_gap, grid, hold, linear, shared_range
from itmcd_cli.io.demoset import write_demoset
from itmcd_cli.io.files import check_output, output_dir, provenance
from itmcd_cli.model.demos import Demo, DemoSet


def _fmt_time(ns: int, origin_ns: int) -> str:
    return f"t={(ns - origin_ns) / 1e9:.3f} s after the first sample (stamp {ns} ns)"


def _step_hint(mapping: Mapping, sig: Signal, kind: str) -> str:
    """``; median step 50 s for a 20 Hz clock: is t in milliseconds?`` when the signal's median sample
    spacing is 10 clock periods or more (a clock in the wrong unit), else ``""``."""
    if sig.t_ns.size < 2:
        return ""
    step = float(np.median(np.diff(sig.t_ns))) / 1e9
    if step * mapping.rate_hz < 10:
        return ""
    question = "is t in milliseconds?" if kind == "csv" else "is clock.rate_hz right?"
    return f"; median step {step:.3g} s for a {mapping.rate_hz:g} Hz clock: {question}"


def _any_step_hint(data: SourceData, mapping: Mapping) -> str:
    """The step hint of the first interpolated signal that has one (then of any signal)."""
    comps = sorted(mapping.components, key=lambda c: c.interpolate == "hold")
    for c in comps:
        hint = _step_hint(mapping, data.signals[c.name][1], data.info.get("kind", ""))
        if hint:
            return hint
    return ""


def _derive(e: Entry, parts: list[np.ndarray]) -> np.ndarray:
    """A state/action column from its resampled parts (see :mod:`itmcd_cli.ingest.mapping`)."""
    if e.kind == "path":
        return parts[0]
    if e.kind == "difference":
        return parts[0] - parts[1]
    if e.kind == "distance":
        return np.linalg.norm(np.column_stack(parts[:3]) - np.column_stack(parts[3:6]), axis=1)
    raise AssertionError(e.kind)


def build_demo(demo_id: str, data: SourceData, mapping: Mapping, label_names: list[str]) -> Demo:
    """Resample a source's signals onto the mapping's clock; extends ``label_names`` in first-seen order."""
    where = data.info["path"]
    kind = data.info.get("kind", "")
    ranges: dict[str, tuple[int, int]] = {}
    for topic, sig in data.signals.values():
        if sig.t_ns.size == 0:
            raise ItmcdError("no samples", where=where, field=topic)
        ranges[topic] = (int(sig.t_ns[0]), int(sig.t_ns[-1]))
    try:
        lo, hi = shared_range(ranges)
    except ValueError as exc:
        raise ItmcdError(str(exc) + _any_step_hint(data, mapping), where=where) from None
    origin = min(r[0] for r in ranges.values())
    for c in mapping.components:
        limit = mapping.gap_limit(c)
        if limit is None:  # hold: a topic that publishes on change is held across its pauses
            continue
        topic, sig = data.signals[c.name]
        gap = find_gap(sig.t_ns, lo, hi, limit[0])
        if gap is not None:
            raise ItmcdError(
                f"gap of {gap.length_s:.3f} s at {_fmt_time(gap.start_ns, origin)} is longer than "
                f"{limit[1]} = {limit[0]:g} s" + _step_hint(mapping, sig, kind),
                where=where,
                field=topic,
            )
    at = grid(lo, hi, mapping.rate_hz)
    if at.size < 2:
        raise ItmcdError(
            f"the mapped signals share only {(hi - lo) / 1e9:.3f} s: fewer than 2 samples at "
            f"{mapping.rate_hz:g} Hz" + _any_step_hint(data, mapping),
            where=where,
        )

    def column(e: Entry) -> np.ndarray:
        parts = []
        for c in e.components:
            _topic, sig = data.signals[c.name]
            parts.append((hold(sig, at) if c.interpolate == "hold" else linear(sig, at))[:, 0])
        return _derive(e, parts)

    states = np.column_stack([column(e) for e in mapping.state])
    actions = (
        np.column_stack([column(e) for e in mapping.action]) if mapping.action else np.zeros((at.size, 0))
    )
    labels = None
    if mapping.labels is not None:
        lt, strings = data.label if data.label is not None else (np.zeros(0, np.int64), [])
        for s in strings:
            if s not in label_names:
                label_names.append(s)
        codes = np.asarray([label_names.index(s) for s in strings], dtype=np.int64)
        idx = np.searchsorted(lt, at, side="right") - 1
        labels = np.where(idx >= 0, codes[np.clip(idx, 0, None)] if codes.size else -1, -1).astype(np.int64)
    t = (at - lo) / 1e9
    source = dict(data.info)
    source["range"] = {"start_ns": int(lo), "end_ns": int(hi), "samples": int(at.size)}
    return Demo(demo_id, t, states, actions, labels, source)


# ---------------------------------------------------------------- entry points


@dataclass
class IngestResult:
    demoset: DemoSet
    warnings: list[str]


def _demo_id(src: Path) -> str:
    src = Path(src)
    return src.name if src.is_dir() else src.stem


def _exists(src: Path) -> bool:
    return split_selector(src)[0].exists() if is_hdf5(src) else Path(src).exists()


def source_ids(src: Path) -> list[str]:
    """The ids of the demos a source holds, in order (one for MCAP, rosbag2 and CSV sources)."""
    if is_hdf5(src):
        return demo_ids(src)
    return [_demo_id(src)]


def read_source(
    src: Path, mapping: Mapping, *, strict: bool = False, quiet: bool = True
) -> list[tuple[str, SourceData]]:
    """Read one source's mapped signals (no resampling): ``(demo id, SourceData)`` per demo it holds."""
    if not _exists(src):
        raise ItmcdError("source not found", where=str(src))
    if is_hdf5(src):
        return read_hdf5(src, mapping)
    src = Path(src)
    if is_csv(src):
        return [(_demo_id(src), read_csv_source(src, mapping))]
    if rosbags_kind(src):
        return [(_demo_id(src), read_bag(src, mapping, quiet=quiet))]
    return [(_demo_id(src), read_mcap(src, mapping, strict=strict, quiet=quiet))]


def ingest(
    sources: list[Path],
    mapping: Path,
    out: Path,
    *,
    strict: bool = False,
    quiet: bool = False,
    force: bool = False,
    command: str | None = None,
) -> IngestResult:
    """Read every source, resample each into a demo, write the demo set to ``out`` atomically."""
    if not sources:
        raise ItmcdError("no sources given", where="SRC")
    load_mapping(mapping)  # a bad mapping is reported before an existing output
    check_output(out, force=force)
    ds, warnings = read_demos(sources, mapping, strict=strict, quiet=quiet, command=command)
    with output_dir(Path(out), force=force) as tmp:
        write_demoset(tmp, ds)
    return IngestResult(ds, warnings)


def read_demos(sources: list[Path], mapping: Path, *, strict: bool = False, quiet: bool = True,
               command: str | None = None) -> tuple[DemoSet, list[str]]:
    """Read and resample every source into an in-memory demo set (what :func:`ingest` writes)."""
    if not sources:
        raise ItmcdError("no sources given", where="SRC")
    m = load_mapping(mapping)
    ids: dict[str, Path] = {}
    for src in sources:
        if not _exists(src):
            raise ItmcdError("source not found", where=str(src))
        for did in source_ids(src):
            if did in ids:
                raise ItmcdError(
                    f"demo id {did!r} (from the file name) is also the id of {ids[did]}; rename one",
                    where=str(src),
                )
            ids[did] = Path(src)
    demos, warnings, label_names, read = [], [], [], []
    for src in dict.fromkeys(ids.values()):
        sha = None
        for did, data in read_source(src, m, strict=strict, quiet=quiet):
            warnings.extend(data.warnings)
            demos.append(build_demo(did, data, m, label_names))
            sha = data.info["sha256"]
        read.append({"path": str(src), "sha256": sha})
    prov = provenance(
        None,
        command=command,
        mapping={"path": m.path, "sha256": m.sha256},
        clock={"rate_hz": m.rate_hz, "time": m.time, "max_gap_s": m.max_gap_s},
        sources=read,
    )
    ds = DemoSet(
        tuple(e.name for e in m.state),
        tuple(e.name for e in m.action),
        m.rate_hz,
        tuple(demos),
        tuple(label_names) if m.labels is not None else None,
        prov,
    )
    return ds, warnings
