"""MCAP files and rosbag2 folders as sources: decode only the mapped topics, collect their samples.

Paths are message paths (:mod:`itmcd_cli.ingest.message_path`); ``clock.time: header`` takes each
message's ``header.stamp`` (or a top-level ``timestamp``). Raw samples are kept as compact arrays
(8 bytes per value and stamp) until resampling, so memory grows with the mapped samples, not the file.
"""

from __future__ import annotations

import array
import operator
from collections.abc import Callable
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError, nearest
from itmcd_cli.ingest.mapping import Entry, Mapping
from itmcd_cli.ingest.mcap_file import Decoder, FileScan, Undecodable, decoder_for, iter_messages, source_files
from itmcd_cli.ingest.message_path import (
    PathError,
    compile_getter,
    evaluate,
    is_numeric,
    leaf_kind,
    list_paths,
    parse_steps,
    split_topic,
)
from itmcd_cli.ingest.resample import Signal, SourceData, sort_dedupe
from itmcd_cli.io.files import sha256_file, sha256_tree
from itmcd_cli.progress import Progress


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


def read_mcap(src: Path, mapping: Mapping, *, strict: bool = False, quiet: bool = True) -> SourceData:
    """The mapped topics' samples of one MCAP file or rosbag2 folder (damaged files salvaged unless strict)."""
    kind, files = source_files(src)
    progress = Progress(quiet=quiet)
    try:
        return _read_mcap(src, kind, files, mapping, strict, progress)
    finally:
        progress.close()


def _read_mcap(src: Path, kind: str, files: list[Path], mapping: Mapping, strict: bool,
               progress: Progress) -> SourceData:
    entries = [*mapping.components, *([mapping.labels] if mapping.labels else [])]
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
    reader = progress.bytes_reader(src.name, sum(f.stat().st_size for f in files))
    done_bytes = 0
    handlers: dict[tuple[int, int], Callable[[int, bytes], None]] = {}
    for fi, path in enumerate(files):
        scan = FileScan(path)
        scans.append(scan)
        reader.base = done_bytes
        for ch, schema, log_t, _pub, data in iter_messages(path, scan, wanted, reader):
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


def inspect_mcap(src: Path) -> dict:
    """Profile, library, time range, channels (topic, schema, encoding, count, rate) and the numeric
    field paths of each channel's first message."""
    kind, files = source_files(src)
    scans: list[FileScan] = []
    firsts: dict[str, tuple] = {}
    progress = Progress()
    reader = progress.bytes_reader(src.name, sum(f.stat().st_size for f in files))
    done = 0
    try:
        for path in files:
            scan = FileScan(path)
            scans.append(scan)
            reader.base = done
            for ch, schema, _log, _pub, data in iter_messages(path, scan, lambda ch: True, reader):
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
