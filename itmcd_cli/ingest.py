"""``itmcd ingest`` and ``itmcd inspect``: recordings (MCAP, rosbag2 folders, CSV) -> a demo set.

One source is one demo (id = the file stem, or the folder name of a bag). Every mapped signal is
resampled onto ``clock.rate_hz`` over the time range all mapped state/action signals share (see
:mod:`itmcd_cli.resample`: ``linear`` by default, ``hold`` never looks ahead, a gap longer than
``clock.max_gap_s`` (default 0.5 s) inside that range is an error naming the topic and the time).
Demo times ``t`` are seconds from the start of that range; its absolute start is in the demo's
``source.range.start_ns``.

Labels: the label topic's strings are held until the next label message; ``labels`` index
``label_names``, -1 before the first label message. ``label_names`` lists every label string in
the order first seen (time order within a source, sources in command-line order).

``clock.time: header`` takes each message's ``header.stamp`` (or a top-level ``timestamp``, as in
Foxglove schemas); a mapped state/action topic without one is an error, a label topic without one
(std_msgs/String) uses log time. Only mapped topics are decoded; raw samples are kept as compact
arrays (8 bytes per value and stamp) until resampling, so memory grows with the mapped samples,
not with the file.
"""

from __future__ import annotations

import array
import datetime
import operator
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.formats import (
    Demo,
    DemoSet,
    output_dir,
    provenance,
    read_validated,
    sha256_file,
    sha256_tree,
    write_demoset,
)
from itmcd_cli.mcap_source import Decoder, FileScan, Undecodable, decoder_for, iter_messages, source_files
from itmcd_cli.message_path import (
    PathError,
    compile_getter,
    evaluate,
    is_numeric,
    leaf_kind,
    list_paths,
    nearest,
    parse_steps,
    split_topic,
)
from itmcd_cli.resample import (
    DEFAULT_MAX_GAP_S,
    Signal,
    find_gap,
    grid,
    hold,
    linear,
    shared_range,
    sort_dedupe,
)

# ---------------------------------------------------------------- mapping


@dataclass(frozen=True)
class Entry:
    """One mapping entry: column ``name`` (or the label source), its ``path``, where it sits in the file."""

    name: str
    path: str
    interpolate: str
    role: str  # state | action | labels
    field: str  # JSON path of the entry in the mapping file, e.g. $.state[2]


@dataclass(frozen=True)
class Mapping:
    path: str
    sha256: str
    rate_hz: float
    time: str
    max_gap_s: float
    state: tuple[Entry, ...]
    action: tuple[Entry, ...]
    labels: Entry | None

    @property
    def signals(self) -> tuple[Entry, ...]:
        return self.state + self.action

    def error(self, entry: Entry, message: str) -> ItmcdError:
        return ItmcdError(message, where=self.path, field=f"{entry.field}.path")


def load_mapping(path: Path) -> Mapping:
    """Read and check a mapping file (schema, then names unique across state and action)."""
    path = Path(path)
    doc = read_validated(path, "mapping")
    clock = doc["clock"]
    entries: dict[str, list[Entry]] = {"state": [], "action": []}
    seen: dict[str, str] = {}
    for role in ("state", "action"):
        for i, e in enumerate(doc.get(role) or []):
            where = f"$.{role}[{i}]"
            if e["name"] in seen:
                raise ItmcdError(
                    f"name {e['name']!r} already used at {seen[e['name']]}",
                    where=str(path),
                    field=f"{where}.name",
                )
            seen[e["name"]] = where
            entries[role].append(Entry(e["name"], e["path"], e.get("interpolate", "linear"), role, where))
    labels = None
    if doc.get("labels"):
        labels = Entry("labels", doc["labels"]["path"], "hold", "labels", "$.labels")
    return Mapping(
        str(path),
        sha256_file(path),
        float(clock["rate_hz"]),
        clock.get("time", "log"),
        float(clock.get("max_gap_s", DEFAULT_MAX_GAP_S)),
        tuple(entries["state"]),
        tuple(entries["action"]),
        labels,
    )


# ---------------------------------------------------------------- progress


class Progress:
    """A plain-text progress line on stderr (``\\r``-updated), only when enabled."""

    def __init__(self, label: str, total: int, enabled: bool):
        self.label, self.total, self.enabled = label, max(total, 1), enabled
        self.base = 0
        self.next_at = 0
        self.step = max(self.total // 200, 1 << 16)
        self.last_t = 0.0
        self.shown = False

    def update(self, done: int) -> None:
        pos = self.base + done
        if not self.enabled or pos < self.next_at:
            return
        self.next_at = pos + self.step
        now = time.monotonic()
        if now - self.last_t < 0.2:
            return
        self.last_t = now
        pct = 100.0 * pos / self.total
        sys.stderr.write(
            f"\ritmcd: reading {self.label} {pct:5.1f}% ({pos / 1e6:.1f} / {self.total / 1e6:.1f} MB)"
        )
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()
            self.shown = False


def _progress_enabled(quiet: bool) -> bool:
    return not quiet and sys.stderr.isatty()


# ---------------------------------------------------------------- reading one MCAP source


@dataclass
class SourceData:
    """What one source gives the resampler: ``signals[name]`` = (topic label, Signal of one column),
    ``label`` = (t_ns, strings) or None, provenance ``info``, ``warnings``."""

    signals: dict[str, tuple[str, Signal]]
    label: tuple[np.ndarray, list[str]] | None
    info: dict
    warnings: list[str] = field(default_factory=list)


def _stamp_getter(msg: object, style: str) -> Callable[[object], int] | None:
    """A function msg -> header stamp in ns, or None if the message has no stamp."""
    for base in (("header", "stamp"), ("timestamp",)):
        for sec, nsec in (("sec", "nanosec"), ("sec", "nsec"), ("seconds", "nanos")):
            try:
                v = evaluate(msg, parse_steps("".join(f".{b}" for b in base)))
                s, n = evaluate(v, parse_steps(f".{sec}")), evaluate(v, parse_steps(f".{nsec}"))
            except PathError:
                continue
            if not (is_numeric(s) and is_numeric(n)):
                continue
            if style == "attr":
                g = operator.attrgetter(".".join((*base, sec)), ".".join((*base, nsec)))
                return lambda m, g=g: (lambda sn: int(sn[0]) * 1_000_000_000 + int(sn[1]))(g(m))

            def item(m, base=base, sec=sec, nsec=nsec):
                for b in base:
                    m = m[b]
                return int(m[sec]) * 1_000_000_000 + int(m[nsec])

            return item
    return None


class _Topic:
    """Collects one topic's samples: times (int64 ns), numeric values interleaved, label strings."""

    def __init__(self, topic: str, entries: list[Entry], label: Entry | None):
        self.topic, self.entries, self.label = topic, entries, label
        self.times = array.array("q")
        self.values = array.array("d")
        self.strings: list[str] = []
        self.messages = 0
        self.time_source = "log"

    def handler(
        self, decoder: Decoder, first: object, mapping: Mapping, src: str
    ) -> Callable[[int, bytes], None]:
        """Check the paths on the first decoded message; return the per-message function."""
        paths = list_paths(first, self.topic)
        numeric_paths = [p for p, k in paths if k in ("bool", "int", "float")]
        getters = []
        for e in self.entries + ([self.label] if self.label else []):
            try:
                steps = parse_steps(e.path[len(self.topic) :])
                v = evaluate(first, steps)
            except PathError as exc:
                near = nearest(e.path, numeric_paths if e.role != "labels" else [p for p, _ in paths])
                hint = f"; nearest: {', '.join(near)}" if near else ""
                raise mapping.error(e, f"{e.path}: {exc} in {src}{hint}") from None
            kind = leaf_kind(v)
            if e.role == "labels":
                if kind != "string":
                    raise mapping.error(e, f"{e.path} is {_kind_text(v)}, labels need a string field")
            elif kind not in ("bool", "int", "float"):
                near = nearest(e.path, numeric_paths)
                raise mapping.error(
                    e,
                    f"{e.path} is {_kind_text(v)}, not a number"
                    + (f"; numeric paths nearby: {', '.join(near)}" if near else ""),
                )
            getters.append(compile_getter(steps, decoder.style))
        stamp = None
        if mapping.time == "header":
            stamp = _stamp_getter(first, decoder.style)
            if stamp is None and self.entries:
                raise mapping.error(
                    self.entries[0],
                    f"clock.time is header but {self.topic} has no header.stamp in {src} (use time: log)",
                )
            self.time_source = "header" if stamp is not None else "log (no header)"
        return self._make(decoder.decode, getters, stamp)

    def _make(self, decode, getters, stamp) -> Callable[[int, bytes], None]:
        t_app, v_ext, s_app = self.times.append, self.values.extend, self.strings.append
        n_num = len(self.entries)
        num_getters, label_getter = getters[:n_num], (getters[n_num] if self.label else None)
        topic = self.topic

        def fail(log_t: int, exc: Exception) -> None:
            raise ItmcdError(
                f"message at log time {log_t} ns: {exc.__class__.__name__}: {exc}", field=topic
            ) from None

        if n_num == 1:
            g0 = num_getters[0]
            v_app = self.values.append

            def values(msg):
                v_app(g0(msg))
        else:

            def values(msg):
                v_ext([g(msg) for g in num_getters])

        def handle(log_t: int, data: bytes) -> None:
            try:
                msg = decode(data)
                t = stamp(msg) if stamp is not None else log_t
                if n_num:
                    values(msg)
                if label_getter is not None:
                    s = label_getter(msg)
                    if not isinstance(s, str):
                        raise TypeError(f"label is {type(s).__name__}, not a string")
                    s_app(s)
                t_app(t)
            except Exception as exc:  # decoders raise many types; one line naming topic and time
                fail(log_t, exc)

        return handle


def _kind_text(v: object) -> str:
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (bytes, bytearray)):
        return "binary data"
    if hasattr(v, "__len__") and not isinstance(v, dict) and not hasattr(v, "DESCRIPTOR"):
        return f'an array of {len(v)} (pick an element: [0], or [name=="..."])'
    return "a message (pick a field with .name)"


def _read_mcap(src: Path, mapping: Mapping, strict: bool, progress: Progress) -> SourceData:
    kind, files = source_files(src)
    entries = [*mapping.signals, *([mapping.labels] if mapping.labels else [])]
    assigned: dict[str, str] = {}  # entry path -> topic
    topics: dict[str, _Topic] = {}
    wanted_cache: dict[str, bool] = {}

    def wanted(ch) -> bool:
        hit = wanted_cache.get(ch.topic)
        if hit is None:
            for e in entries:
                if e.path not in assigned and e.path.startswith("/") and split_topic(e.path, [ch.topic]):
                    assigned[e.path] = ch.topic
            hit = wanted_cache[ch.topic] = ch.topic in assigned.values()
        return hit

    scans: list[FileScan] = []
    warnings: list[str] = []
    progress.total = sum(f.stat().st_size for f in files)
    done_bytes = 0
    handlers: dict[tuple[int, int], Callable[[int, bytes], None]] = {}
    for fi, path in enumerate(files):
        scan = FileScan(path)
        scans.append(scan)
        progress.base = done_bytes
        for ch, schema, log_t, _pub, data in iter_messages(path, scan, wanted, progress.update):
            h = handlers.get((fi, ch.id))
            if h is None:
                h = handlers[(fi, ch.id)] = _handler_for(
                    ch, schema, data, topics, entries, assigned, mapping, src
                )
            try:
                h(log_t, data)
            except ItmcdError as exc:
                exc.where = str(path)
                raise
        done_bytes += scan.size
    progress.close()

    all_topics = sorted({ch.topic for s in scans for ch in s.channels.values()})
    for e in entries:
        if e.path not in assigned:
            head = e.path.split(".")[0].split("[")[0]
            near = nearest(head, all_topics)
            raise mapping.error(
                e,
                f"no topic for {e.path} in {src}"
                + (f"; nearest topics: {', '.join(near)}" if near else "; the recording has no topics")
                + "".join(f" (damaged: {s.damage.detail})" for s in scans if s.damage is not None),
            )
        if assigned[e.path] not in topics:
            topic = assigned[e.path]
            reason = _undecodable_reason(scans, topic)
            if reason:
                raise mapping.error(e, f"topic {topic} in {src} cannot be decoded: {reason}")
            raise mapping.error(e, f"topic {topic} has no messages in {src}")

    info = _mcap_info(src, kind, files, scans, topics, mapping)
    for s in info.get("skipped", []):
        warnings.append(f"{src}: skipped channel {s['topic']} ({s['reason']})")
    damages = [s.damage for s in scans if s.damage is not None]
    for d in damages:
        if strict:
            raise ItmcdError(f"damaged recording: {d.detail} (--strict refuses to salvage)", where=d.file)
        warnings.append(
            f"{d.file}: damaged recording: {d.detail}; ingested the {d.messages_before} messages "
            "before the damage"
        )
    if damages:
        info["salvaged"] = [d.note() for d in damages]

    signals: dict[str, tuple[str, Signal]] = {}
    label = None
    dups: dict[str, int] = {}
    for topic, col in topics.items():
        t = np.frombuffer(col.times, dtype=np.int64) if len(col.times) else np.zeros(0, np.int64)
        k = len(col.entries)
        if k:
            vals = np.frombuffer(col.values, dtype=np.float64).reshape(-1, k)
            sig = sort_dedupe(t, vals)
            if sig.duplicates:
                dups[topic] = sig.duplicates
            for j, e in enumerate(col.entries):
                signals[e.name] = (topic, Signal(sig.t_ns, sig.values[:, j], sig.duplicates, sig.reordered))
        if col.label is not None:
            lab = sort_dedupe(t, np.asarray(col.strings, dtype=object))
            label = (lab.t_ns, list(lab.values))
        info["topics"][topic]["time_source"] = col.time_source
    if dups:
        info["duplicate_stamps_dropped"] = dups
    return SourceData(signals, label, info, warnings)


def _handler_for(ch, schema, data, topics, entries, assigned, mapping, src):
    try:
        decoder = decoder_for(ch, schema)
    except Undecodable as exc:
        e = next(e for e in entries if assigned.get(e.path) == ch.topic)
        raise mapping.error(e, f"topic {ch.topic} in {src} cannot be decoded: {exc}") from None
    col = topics.get(ch.topic)
    if col is None:
        mine = [e for e in entries if assigned.get(e.path) == ch.topic]
        col = topics[ch.topic] = _Topic(
            ch.topic,
            [e for e in mine if e.role != "labels"],
            next((e for e in mine if e.role == "labels"), None),
        )
    try:
        first = decoder.decode(data)
    except Exception as exc:
        raise ItmcdError(
            f"cannot decode the first message: {exc.__class__.__name__}: {exc}",
            where=str(src),
            field=ch.topic,
        ) from None
    return col.handler(decoder, first, mapping, str(src))


def _undecodable_reason(scans: list[FileScan], topic: str) -> str | None:
    for s in scans:
        for ch in s.channels.values():
            if ch.topic == topic:
                try:
                    decoder_for(ch, s.schemas.get(ch.schema_id))
                except Undecodable as exc:
                    return str(exc)
    return None


def _channel_rows(scans: list[FileScan]) -> list[dict]:
    """Channels of all files merged by topic: schema, encodings, message count, first/last log time."""
    rows: dict[str, dict] = {}
    for s in scans:
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
            st = s.stats.get(cid, [0, None, None])
            row = rows.get(ch.topic)
            if row is None:
                reason = None
                try:
                    decoder_for(ch, schema)
                except Undecodable as exc:
                    reason = str(exc)
                row = rows[ch.topic] = {
                    "topic": ch.topic,
                    "schema": schema.name if schema else "",
                    "schema_encoding": schema.encoding if schema else "",
                    "message_encoding": ch.message_encoding,
                    "messages": 0,
                    "start_ns": None,
                    "end_ns": None,
                    "decodable": reason is None,
                }
                if reason:
                    row["reason"] = reason
            row["messages"] += st[0]
            if st[0]:
                row["start_ns"] = st[1] if row["start_ns"] is None else min(row["start_ns"], st[1])
                row["end_ns"] = st[2] if row["end_ns"] is None else max(row["end_ns"], st[2])
    return list(rows.values())


def _mcap_info(src, kind, files, scans, topics, mapping) -> dict:
    info: dict = {"path": str(src), "sha256": sha256_tree(src), "kind": kind}
    if kind == "rosbag2":
        info["files"] = [{"path": f.name, "sha256": sha256_file(f)} for f in files]
    info["profile"] = scans[0].profile
    info["library"] = scans[0].library
    info["time"] = mapping.time
    rows = _channel_rows(scans)
    info["topics"] = {
        r["topic"]: {
            "messages": r["messages"],
            "start_ns": r["start_ns"],
            "end_ns": r["end_ns"],
            "schema": r["schema"],
            "used": r["topic"] in topics,
        }
        for r in rows
    }
    skipped = [{"topic": r["topic"], "reason": r["reason"]} for r in rows if not r["decodable"]]
    if skipped:
        info["skipped"] = skipped
    return info


# ---------------------------------------------------------------- reading one CSV source


def _read_csv(src: Path, mapping: Mapping) -> SourceData:
    from itmcd_cli import csv_source

    table = csv_source.read_csv(src)
    signals = {}
    info: dict = {
        "path": str(src),
        "sha256": sha256_file(src),
        "kind": "csv",
        "rows": table.rows,
        "topics": {},
    }
    warnings = []
    dup = int(np.sum(np.diff(table.t_ns) == 0))
    if dup:
        warnings.append(f"{src}: {dup} rows repeat the previous time; kept the last of each")
        info["duplicate_times_dropped"] = dup
    for e in mapping.signals:
        csv_source.check_column(table, e.path, f"{e.field}.path", mapping.path)
        t, v = csv_source.numeric_column(table, e.path)
        sig = sort_dedupe(t, v)
        signals[e.name] = (e.path, sig)
        info["topics"][e.path] = {"samples": int(t.size), "start_ns": int(t[0]), "end_ns": int(t[-1])}
    label = None
    if mapping.labels:
        csv_source.check_column(table, mapping.labels.path, "$.labels.path", mapping.path)
        t, s = csv_source.label_column(table, mapping.labels.path)
        if len(s):
            lab = sort_dedupe(t, np.asarray(s, dtype=object))
            label = (lab.t_ns, list(lab.values))
        else:
            label = (np.zeros(0, np.int64), [])
    return SourceData(signals, label, info, warnings)


# ---------------------------------------------------------------- resampling a source into a demo


def _fmt_time(ns: int, origin_ns: int) -> str:
    return f"t={(ns - origin_ns) / 1e9:.3f} s after the first sample (stamp {ns} ns)"


def build_demo(demo_id: str, data: SourceData, mapping: Mapping, label_names: list[str]) -> Demo:
    """Resample a source's signals onto the mapping's clock; extends ``label_names`` in first-seen order."""
    where = data.info["path"]
    ranges: dict[str, tuple[int, int]] = {}
    for topic, sig in data.signals.values():
        if sig.t_ns.size == 0:
            raise ItmcdError("no samples", where=where, field=topic)
        ranges[topic] = (int(sig.t_ns[0]), int(sig.t_ns[-1]))
    try:
        lo, hi = shared_range(ranges)
    except ValueError as exc:
        raise ItmcdError(str(exc), where=where) from None
    origin = min(r[0] for r in ranges.values())
    for topic, sig in data.signals.values():
        gap = find_gap(sig.t_ns, lo, hi, mapping.max_gap_s)
        if gap is not None:
            raise ItmcdError(
                f"gap of {gap.length_s:.3f} s at {_fmt_time(gap.start_ns, origin)} is longer than "
                f"clock.max_gap_s = {mapping.max_gap_s:g} s",
                where=where,
                field=topic,
            )
    at = grid(lo, hi, mapping.rate_hz)
    if at.size < 2:
        raise ItmcdError(
            f"the mapped signals share only {(hi - lo) / 1e9:.3f} s: fewer than 2 samples at "
            f"{mapping.rate_hz:g} Hz",
            where=where,
        )

    def column(e: Entry) -> np.ndarray:
        _topic, sig = data.signals[e.name]
        return (hold(sig, at) if e.interpolate == "hold" else linear(sig, at))[:, 0]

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


def _is_csv(src: Path) -> bool:
    return Path(src).suffix.lower() in (".csv", ".tsv")


def read_source(src: Path, mapping: Mapping, *, strict: bool = False, quiet: bool = True) -> SourceData:
    """Read one source's mapped signals (no resampling)."""
    src = Path(src)
    if not src.exists():
        raise ItmcdError("source not found", where=str(src))
    if _is_csv(src):
        return _read_csv(src, mapping)
    progress = Progress(src.name, 0, _progress_enabled(quiet))
    try:
        return _read_mcap(src, mapping, strict, progress)
    finally:
        progress.close()


def ingest(
    sources: list[Path],
    mapping: Path,
    out: Path,
    *,
    strict: bool = False,
    quiet: bool = False,
    force: bool = False,
) -> IngestResult:
    """Read every source, resample each into a demo, write the demo set to ``out`` atomically."""
    if not sources:
        raise ItmcdError("no sources given", where="SRC")
    m = load_mapping(mapping)
    if Path(out).exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(out))
    ids: dict[str, Path] = {}
    for src in sources:
        if not Path(src).exists():
            raise ItmcdError("source not found", where=str(src))
        did = _demo_id(src)
        if did in ids:
            raise ItmcdError(
                f"demo id {did!r} (from the file name) is also the id of {ids[did]}; rename one",
                where=str(src),
            )
        ids[did] = Path(src)
    demos, warnings, label_names = [], [], []
    for did, src in ids.items():
        data = read_source(src, m, strict=strict, quiet=quiet)
        warnings.extend(data.warnings)
        demos.append(build_demo(did, data, m, label_names))
    prov = provenance(
        None,
        mapping={"path": m.path, "sha256": m.sha256},
        clock={"rate_hz": m.rate_hz, "time": m.time, "max_gap_s": m.max_gap_s},
        sources=[
            {"path": str(s), "sha256": d.source["sha256"]} for s, d in zip(ids.values(), demos, strict=True)
        ],
    )
    ds = DemoSet(
        tuple(e.name for e in m.state),
        tuple(e.name for e in m.action),
        m.rate_hz,
        tuple(demos),
        tuple(label_names) if m.labels is not None else None,
        prov,
    )
    with output_dir(Path(out), force=force) as tmp:
        write_demoset(tmp, ds)
    return IngestResult(ds, warnings)


# ---------------------------------------------------------------- inspect


def inspect_source(src: Path) -> dict:
    """Profile, library, time range, channels (topic, schema, encoding, count, rate) and the numeric
    field paths of each channel's first message; for a CSV its columns, rows and time range."""
    src = Path(src)
    if not src.exists():
        raise ItmcdError("source not found", where=str(src))
    if _is_csv(src):
        from itmcd_cli.csv_source import inspect_csv

        return inspect_csv(src)
    kind, files = source_files(src)
    scans: list[FileScan] = []
    firsts: dict[str, tuple] = {}
    progress = Progress(src.name, sum(f.stat().st_size for f in files), _progress_enabled(False))
    done = 0
    try:
        for path in files:
            scan = FileScan(path)
            scans.append(scan)
            progress.base = done
            for ch, schema, _log, _pub, data in iter_messages(path, scan, lambda ch: True, progress.update):
                if ch.topic not in firsts:
                    firsts[ch.topic] = (ch, schema, data)
            done += scan.size
    finally:
        progress.close()
    rows = _channel_rows(scans)
    for row in rows:
        row["rate_hz"] = None
        if row["messages"] > 1 and row["end_ns"] > row["start_ns"]:
            row["rate_hz"] = (row["messages"] - 1) / ((row["end_ns"] - row["start_ns"]) / 1e9)
        row["fields"] = []
        if row["topic"] in firsts and row["decodable"]:
            ch, schema, data = firsts[row["topic"]]
            try:
                msg = decoder_for(ch, schema).decode(data)
                row["has_header_stamp"] = (
                    _stamp_getter(msg, "item" if isinstance(msg, dict) else "attr") is not None
                )
                row["fields"] = [{"path": p, "type": k} for p, k in list_paths(msg, row["topic"])]
            except Exception as exc:  # a decoder failing on real data: show it, keep going
                row["decodable"] = False
                row["reason"] = f"first message does not decode ({exc.__class__.__name__}: {exc})"
    starts = [r["start_ns"] for r in rows if r["start_ns"] is not None]
    ends = [r["end_ns"] for r in rows if r["end_ns"] is not None]
    return {
        "source": str(src),
        "kind": kind,
        "files": [
            {
                "path": str(s.path),
                "bytes": s.size,
                "profile": s.profile,
                "library": s.library,
                "messages": s.messages,
                "complete": s.complete,
                **({"damage": s.damage.note()} if s.damage else {}),
            }
            for s in scans
        ],
        "profile": scans[0].profile,
        "library": scans[0].library,
        "messages": sum(s.messages for s in scans),
        "time": {
            "start_ns": min(starts) if starts else None,
            "end_ns": max(ends) if ends else None,
            "duration_s": (max(ends) - min(starts)) / 1e9 if starts else None,
        },
        "channels": rows,
    }


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    dt = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return dt.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _table(header: list[str], rows: list[list[str]], right: set[int]) -> list[str]:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    out = []
    for r in [header, *rows]:
        cells = [
            str(c).rjust(w) if i in right else str(c).ljust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        ]
        out.append("  ".join(cells).rstrip())
    return out


def format_inspect(info: dict) -> str:
    """The readable form of :func:`inspect_source`'s result."""
    if info["kind"] == "csv":
        lines = [
            f"source    {info['source']} (CSV)",
            f"rows      {info['rows']}",
            f"time      {info['time']['start_s']:g} s .. {info['time']['end_s']:g} s "
            f"({info['time']['duration_s']:g} s; column t)",
        ]
        if info.get("duplicate_times"):
            lines.append(
                f"note      {info['duplicate_times']} rows repeat the previous time (the last is kept)"
            )
        lines.append("")
        rows = [[c["name"], c["number"], c["empty"], c["text"]] for c in info["columns"]]
        lines += _table(["column (mapping path)", "numbers", "empty", "text"], rows, {1, 2, 3})
        return "\n".join(lines)
    t = info["time"]
    what = "rosbag2 folder" if info["kind"] == "rosbag2" else "MCAP"
    lines = [
        f"source    {info['source']} ({what}, {len(info['files'])} file{'s' * (len(info['files']) > 1)})",
        f"profile   {info['profile'] or '-'}    library: {info['library'] or '-'}",
        f"time      {_utc(t['start_ns'])} .. {_utc(t['end_ns'])}"
        + (f"  ({t['duration_s']:.3f} s)" if t["duration_s"] is not None else ""),
        f"messages  {info['messages']}",
    ]
    for f in info["files"]:
        if "damage" in f:
            lines.append(
                f"damaged   {f['path']}: {f['damage']['detail']} "
                f"({f['damage']['messages_salvaged']} messages before the damage can be salvaged)"
            )
    lines.append("")
    rows = []
    for c in info["channels"]:
        rate = f"{c['rate_hz']:.2f}" if c.get("rate_hz") else "-"
        rows.append(
            [
                c["topic"],
                c["schema"] or "-",
                c["message_encoding"],
                c["messages"],
                rate,
                "" if c["decodable"] else "cannot decode",
            ]
        )
    lines += _table(["topic", "schema", "encoding", "messages", "rate Hz", ""], rows, {3, 4})
    lines += ["", "field paths (for a mapping; from each channel's first message):"]
    for c in info["channels"]:
        head = f"  {c['topic']}  ({c['schema'] or c['message_encoding']})"
        if not c["decodable"]:
            lines.append(f"{head}: cannot decode: {c.get('reason', '')}")
            continue
        if not c["fields"]:
            lines.append(f"{head}: {'no messages' if not c['messages'] else 'no scalar fields'}")
            continue
        lines.append(head + ("  [has header.stamp: time: header works]" if c.get("has_header_stamp") else ""))
        w = max(len(f["path"]) for f in c["fields"])
        for f in c["fields"]:
            lines.append(f"    {f['path'].ljust(w)}  {f['type']}")
    return "\n".join(lines)
