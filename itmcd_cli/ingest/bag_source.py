"""ROS 1 bags (``.bag``) and rosbag2 folders with sqlite3 storage (``.db3``), read with ``rosbags``.

The same mapping as for MCAP: message paths, ``clock.time: log|header``, labels from a string topic;
which entry reads which topic, the path checks and the sample collection are
:mod:`itmcd_cli.ingest.topics` (shared with the MCAP source). ``rosbags`` deserialises messages into
objects with attributes (``numpy`` arrays for numeric arrays), which message paths read with style
``attr``. Message types come from the definitions stored in the bag (a ROS 1 bag always has them; a
rosbag2 folder without them falls back to the newest ROS 2 LTS types ``rosbags`` ships). A bag that
``rosbags`` cannot open or read is refused with one line; there is no salvage of damaged bags.
"""

from __future__ import annotations

from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.mapping import Mapping
from itmcd_cli.ingest.mcap_file import Decoder, Undecodable, rosbag2_metadata
from itmcd_cli.ingest.resample import SourceData
from itmcd_cli.ingest.topics import Handler, TopicCollector, describe_first, rate_hz
from itmcd_cli.io.files import sha256_file, sha256_tree
from itmcd_cli.progress import Progress

KIND_TEXT = {"rosbag1": "ROS 1 bag", "rosbag2": "rosbag2 folder (sqlite3)"}


def rosbags_kind(src: Path) -> str | None:
    """``'rosbag1'`` for a ``.bag`` file, ``'rosbag2'`` for a rosbag2 folder whose ``metadata.yaml`` says
    sqlite3 storage, None for anything else (MCAP files and folders, CSV)."""
    src = Path(src)
    if src.is_file():
        return "rosbag1" if src.suffix == ".bag" else None
    if src.is_dir():
        info = rosbag2_metadata(src)
        if info is not None and info.get("storage_identifier") == "sqlite3":
            return "rosbag2"
    return None


def _open(src: Path, kind: str):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    default = get_typestore(Stores.ROS1_NOETIC if kind == "rosbag1" else Stores.LATEST)
    try:
        reader = AnyReader([src], default_typestore=default)
        reader.open()
    except Exception as exc:  # rosbags raises its own errors, sqlite3's and OSError
        raise ItmcdError(f"cannot read this {KIND_TEXT[kind]}: {_text(exc)}", where=str(src)) from None
    return reader


def _text(exc: Exception) -> str:
    text = " ".join(str(exc).split()) or exc.__class__.__name__
    return text.rstrip(".")


def _decoder(reader, con, kind: str) -> Decoder:
    """A decoder for one connection's messages, or raise Undecodable with the reason."""
    if kind == "rosbag2":
        fmt = getattr(con.ext, "serialization_format", "cdr")
        if fmt != "cdr":
            raise Undecodable(f"serialization format {fmt!r} (only cdr is supported)")
    ts, typ = reader.typestore, con.msgtype
    if typ not in ts.fielddefs:
        raise Undecodable(f"the bag has no definition of {typ}")
    if kind == "rosbag1":
        return Decoder("ros1", "attr", lambda data: ts.deserialize_ros1(data, typ))
    return Decoder("ros2", "attr", lambda data: ts.deserialize_cdr(data, typ))


def _reason(reader, kind: str, topic: str) -> str | None:
    for con in reader.connections:
        if con.topic == topic:
            try:
                _decoder(reader, con, kind)
            except Undecodable as exc:
                return str(exc)
    return None


def _messages(reader, src: Path, connections, progress: Progress):
    """``(connection, log_ns, data)`` of the given connections in time order; a read failure is one line."""
    if not connections:  # rosbags reads every connection when given none
        return
    total = sum(c.msgcount for c in connections)
    it = reader.messages(connections=connections)
    n = 0
    while True:
        try:
            con, log_t, data = next(it)
        except StopIteration:
            return
        except Exception as exc:  # rosbags, sqlite3, struct and decompression errors
            raise ItmcdError(
                f"corrupt bag: reading message {n + 1} failed ({exc.__class__.__name__}: {_text(exc)})",
                where=str(src),
            ) from None
        n += 1
        if n % 4096 == 0:
            progress.show(f"itmcd: reading {src.name} {100.0 * n / max(total, 1):5.1f}% ({n} / {total} messages)")
        yield con, log_t, data


def _topic_rows(reader) -> dict[str, dict]:
    """Per topic: schema (message types), encodings, message count (from the bag's index)."""
    rows: dict[str, dict] = {}
    for con in reader.connections:
        row = rows.setdefault(con.topic, {"topic": con.topic, "types": [], "messages": 0, "formats": []})
        if con.msgtype not in row["types"]:
            row["types"].append(con.msgtype)
        fmt = getattr(con.ext, "serialization_format", "ros1")
        if fmt not in row["formats"]:
            row["formats"].append(fmt)
        row["messages"] += con.msgcount
    return rows


def _files(src: Path, kind: str) -> list[Path]:
    if kind == "rosbag1":
        return [src]
    info = rosbag2_metadata(src) or {}
    return [src / str(rel) for rel in info.get("relative_file_paths") or []]


def read_bag(src: Path, mapping: Mapping, *, quiet: bool = True) -> SourceData:
    """The mapped topics' samples of one ROS 1 bag or sqlite3 rosbag2 folder."""
    src = Path(src)
    kind = rosbags_kind(src)
    if kind is None:
        raise ItmcdError("not a ROS 1 bag (.bag) or a rosbag2 folder with sqlite3 storage", where=str(src))
    progress = Progress(quiet=quiet)
    reader = _open(src, kind)
    try:
        return _read(src, kind, reader, mapping, progress)
    finally:
        reader.close()
        progress.close()


def _read(src: Path, kind: str, reader, mapping: Mapping, progress: Progress) -> SourceData:
    topics = TopicCollector(mapping, src)
    wanted = [c for c in reader.connections if topics.wants(c.topic)]
    handlers: dict[int, Handler] = {}
    span: dict[str, list[int]] = {}
    for con, log_t, data in _messages(reader, src, wanted, progress):
        h = handlers.get(id(con))
        if h is None:
            try:
                decoder = _decoder(reader, con, kind)
            except Undecodable as exc:
                raise topics.undecodable(con.topic, str(exc)) from None
            h = handlers[id(con)] = topics.handler(con.topic, decoder, data)
        try:
            h(log_t, data)
        except ItmcdError as exc:
            exc.where = str(src)
            raise
        s = span.get(con.topic)
        if s is None:
            span[con.topic] = [log_t, log_t]
        else:
            s[0], s[1] = min(s[0], log_t), max(s[1], log_t)
    rows = _topic_rows(reader)
    topics.check(sorted(rows), lambda topic: _reason(reader, kind, topic))
    info: dict = {"path": str(src), "sha256": sha256_tree(src), "kind": kind, "storage": _storage(kind)}
    if kind == "rosbag2":
        info["files"] = [{"path": f.name, "sha256": sha256_file(f)} for f in _files(src, kind)]
    info["reader"] = _reader_version()
    info["time"] = mapping.time
    info["topics"] = {
        t: {
            "messages": r["messages"],
            "start_ns": span.get(t, [None, None])[0],  # log times of the topics read (others are not read)
            "end_ns": span.get(t, [None, None])[1],
            "schema": ", ".join(r["types"]),
            "used": t in topics.topics,
        }
        for t, r in rows.items()
    }
    return topics.source_data(info, [])


def _storage(kind: str) -> str:
    return "rosbag1" if kind == "rosbag1" else "sqlite3"


def _reader_version() -> str:
    from importlib.metadata import version

    return f"rosbags {version('rosbags')}"


def inspect_bag(src: Path) -> dict:
    """What :func:`~itmcd_cli.ingest.inspect.format_inspect` shows for a bag: topics, message types,
    counts, rates (log time) and the scalar field paths of each topic's first message."""
    src = Path(src)
    kind = rosbags_kind(src)
    if kind is None:
        raise ItmcdError("not a ROS 1 bag (.bag) or a rosbag2 folder with sqlite3 storage", where=str(src))
    progress = Progress()
    reader = _open(src, kind)
    try:
        rows = _topic_rows(reader)
        firsts: dict[str, tuple] = {}
        span: dict[str, list[int]] = {}
        seen: dict[str, int] = {}
        for con, log_t, data in _messages(reader, src, list(reader.connections), progress):
            seen[con.topic] = seen.get(con.topic, 0) + 1
            firsts.setdefault(con.topic, (con, data))
            s = span.get(con.topic)
            if s is None:
                span[con.topic] = [log_t, log_t]
            else:
                s[0], s[1] = min(s[0], log_t), max(s[1], log_t)
        channels = []
        for topic in sorted(rows):
            r = rows[topic]
            start, end = span.get(topic, [None, None])
            row = {
                "topic": topic,
                "schema": ", ".join(r["types"]),
                "schema_encoding": "ros1msg" if kind == "rosbag1" else "ros2msg",
                "message_encoding": ", ".join(r["formats"]),
                "messages": seen.get(topic, 0),
                "start_ns": start,
                "end_ns": end,
                "decodable": True,
                "rate_hz": rate_hz(seen.get(topic, 0), start, end),
                "fields": [],
            }
            why = _reason(reader, kind, topic)
            if why:
                row["decodable"], row["reason"] = False, why
            elif topic in firsts:
                con, data = firsts[topic]
                try:
                    describe_first(row, _decoder(reader, con, kind).decode(data))
                except Exception as exc:  # a message that does not deserialise: show it, keep going
                    row["decodable"] = False
                    row["reason"] = f"first message does not decode ({exc.__class__.__name__}: {exc})"
            channels.append(row)
    finally:
        reader.close()
        progress.close()
    starts = [r["start_ns"] for r in channels if r["start_ns"] is not None]
    ends = [r["end_ns"] for r in channels if r["end_ns"] is not None]
    files = _files(src, kind)
    return {
        "source": str(src),
        "kind": kind,
        "storage": _storage(kind),
        "files": [{"path": str(f), "bytes": f.stat().st_size} for f in files],
        "reader": _reader_version(),
        "messages": sum(r["messages"] for r in channels),
        "time": {
            "start_ns": min(starts) if starts else None,
            "end_ns": max(ends) if ends else None,
            "duration_s": (max(ends) - min(starts)) / 1e9 if starts else None,
        },
        "channels": channels,
    }
