"""MCAP files and rosbag2 folders as sources: decode only the mapped topics, collect their samples.

Paths are message paths (:mod:`itmcd_cli.ingest.message_path`); ``clock.time: header`` takes each
message's ``header.stamp`` (or a top-level ``timestamp``). Which entry reads which topic, the path
checks and the sample collection are :mod:`itmcd_cli.ingest.topics` (shared with the rosbags
source); raw samples are kept as compact arrays (8 bytes per value and stamp) until resampling, so
memory grows with the mapped samples, not the file.
"""

from __future__ import annotations

from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.mapping import Mapping
from itmcd_cli.ingest.mcap_file import FileScan, Undecodable, decoder_for, iter_messages, source_files
from itmcd_cli.ingest.resample import SourceData
from itmcd_cli.ingest.topics import Handler, TopicCollector, describe_first, rate_hz
from itmcd_cli.io.files import sha256_file, sha256_tree
from itmcd_cli.progress import Progress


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
    topics = TopicCollector(mapping, src)
    scans: list[FileScan] = []
    warnings: list[str] = []
    reader = progress.bytes_reader(src.name, sum(f.stat().st_size for f in files))
    done_bytes = 0
    handlers: dict[tuple[int, int], Handler] = {}
    for fi, path in enumerate(files):
        scan = FileScan(path)
        scans.append(scan)
        reader.base = done_bytes
        for ch, schema, log_t, _pub, data in iter_messages(path, scan, lambda ch: topics.wants(ch.topic), reader):
            h = handlers.get((fi, ch.id))
            if h is None:
                try:
                    decoder = decoder_for(ch, schema)
                except Undecodable as exc:
                    raise topics.undecodable(ch.topic, str(exc)) from None
                h = handlers[(fi, ch.id)] = topics.handler(ch.topic, decoder, data)
            try:
                h(log_t, data)
            except ItmcdError as exc:
                exc.where = str(path)
                raise
        done_bytes += scan.size

    topics.check(
        sorted({ch.topic for s in scans for ch in s.channels.values()}),
        lambda topic: _undecodable_reason(scans, topic),
        "".join(f" (damaged: {s.damage.detail})" for s in scans if s.damage is not None),
    )
    info = _mcap_info(src, kind, files, scans, topics.topics, mapping)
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
    return topics.source_data(info, warnings)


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
        row["rate_hz"] = rate_hz(row["messages"], row["start_ns"], row["end_ns"])
        row["fields"] = []
        if row["topic"] in firsts and row["decodable"]:
            ch, schema, data = firsts[row["topic"]]
            try:
                describe_first(row, decoder_for(ch, schema).decode(data))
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
