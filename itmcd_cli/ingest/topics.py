"""The per-topic machinery every message-based source shares (MCAP files, rosbag2 folders, ROS 1 bags).

A :class:`TopicCollector` decides which mapped entry reads which topic, checks each entry's message
path on the topic's first decoded message (nearest paths on a mistake), collects the samples as
compact arrays (8 bytes per value and stamp), reports the mapped topics that are missing or empty,
and turns what it collected into a :class:`~itmcd_cli.ingest.resample.SourceData`. A source only
has to find the topics, give each a decoder (``decode(bytes) -> message`` and the message
``style``: ``attr`` for objects with attributes, ``item`` for dicts) and feed it the messages.
"""

from __future__ import annotations

import array
import operator
from collections.abc import Callable
from typing import Protocol

import numpy as np

from itmcd_cli.errors import ItmcdError, nearest
from itmcd_cli.ingest.mapping import Entry, Mapping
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

Handler = Callable[[int, bytes], None]  # (log time ns, serialized message) -> None


class MessageDecoder(Protocol):
    style: str

    def decode(self, data: bytes) -> object: ...


def stamp_getter(msg: object, style: str) -> Callable[[object], int] | None:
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


def describe_first(row: dict, msg: object) -> None:
    """Fill an inspect row's ``has_header_stamp`` and ``fields`` (every scalar path) from a decoded message."""
    row["has_header_stamp"] = stamp_getter(msg, "item" if isinstance(msg, dict) else "attr") is not None
    row["fields"] = [{"path": p, "type": k} for p, k in list_paths(msg, row["topic"])]


def rate_hz(messages: int, start_ns: int | None, end_ns: int | None) -> float | None:
    """Mean message rate over a topic's first-to-last span (None for fewer than 2 messages)."""
    if messages > 1 and start_ns is not None and end_ns is not None and end_ns > start_ns:
        return (messages - 1) / ((end_ns - start_ns) / 1e9)
    return None


def kind_text(v: object) -> str:
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (bytes, bytearray)):
        return "binary data"
    if hasattr(v, "__len__") and not isinstance(v, dict) and not hasattr(v, "DESCRIPTOR"):
        return f'an array of {len(v)} (pick an element: [0], or [name=="..."])'
    return "a message (pick a field with .name)"


class TopicSamples:
    """Collects one topic's samples: times (int64 ns), numeric values interleaved, label strings."""

    def __init__(self, topic: str, entries: list[Entry], label: Entry | None):
        self.topic, self.entries, self.label = topic, entries, label
        self.times = array.array("q")
        self.values = array.array("d")
        self.strings: list[str] = []
        self.messages = 0
        self.time_source = "log"

    def handler(self, decoder: MessageDecoder, first: object, mapping: Mapping, src: str) -> Handler:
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
                    raise mapping.error(e, f"{e.path} is {kind_text(v)}, labels need a string field")
            elif kind not in ("bool", "int", "float"):
                near = nearest(e.path, numeric_paths)
                raise mapping.error(
                    e,
                    f"{e.path} is {kind_text(v)}, not a number"
                    + (f"; numeric paths nearby: {', '.join(near)}" if near else ""),
                )
            getters.append(compile_getter(steps, decoder.style))
        stamp = None
        if mapping.time == "header":
            stamp = stamp_getter(first, decoder.style)
            if stamp is None and self.entries:
                raise mapping.error(
                    self.entries[0],
                    f"clock.time is header but {self.topic} has no header.stamp in {src} (use time: log)",
                )
            self.time_source = "header" if stamp is not None else "log (no header)"
        return self._make(decoder.decode, getters, stamp)

    def _make(self, decode, getters, stamp) -> Handler:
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


class TopicCollector:
    """The mapped topics of one source: which entry reads which topic, their samples, the checks."""

    def __init__(self, mapping: Mapping, src: object):
        self.mapping, self.src = mapping, str(src)
        self.entries = [*mapping.components, *([mapping.labels] if mapping.labels else [])]
        self.assigned: dict[str, str] = {}  # entry path -> topic
        self.topics: dict[str, TopicSamples] = {}
        self._wanted: dict[str, bool] = {}

    def wants(self, topic: str) -> bool:
        """Whether a mapped entry reads ``topic`` (the longest topic a path starts with wins, first come)."""
        hit = self._wanted.get(topic)
        if hit is None:
            for e in self.entries:
                if e.path not in self.assigned and e.path.startswith("/") and split_topic(e.path, [topic]):
                    self.assigned[e.path] = topic
            hit = self._wanted[topic] = topic in self.assigned.values()
        return hit

    def undecodable(self, topic: str, reason: str) -> ItmcdError:
        """The error for a wanted topic no decoder can read, naming its first entry."""
        e = next(e for e in self.entries if self.assigned.get(e.path) == topic)
        return self.mapping.error(e, f"topic {topic} in {self.src} cannot be decoded: {reason}")

    def handler(self, topic: str, decoder: MessageDecoder, data: bytes) -> Handler:
        """The per-message function of a wanted topic, its paths checked on ``data`` (its first message)."""
        col = self.topics.get(topic)
        if col is None:
            mine = [e for e in self.entries if self.assigned.get(e.path) == topic]
            col = self.topics[topic] = TopicSamples(
                topic,
                [e for e in mine if e.role != "labels"],
                next((e for e in mine if e.role == "labels"), None),
            )
        try:
            first = decoder.decode(data)
        except Exception as exc:  # decoders raise many types
            raise ItmcdError(
                f"cannot decode the first message: {exc.__class__.__name__}: {exc}", where=self.src, field=topic
            ) from None
        return col.handler(decoder, first, self.mapping, self.src)

    def check(self, all_topics: list[str], reason: Callable[[str], str | None] = lambda topic: None,
              note: str = "") -> None:
        """Every entry found its topic and the topic had messages; else the error naming the entry (with the
        nearest topics, ``reason(topic)`` for one that cannot be decoded, ``note`` about damage)."""
        for e in self.entries:
            if e.path not in self.assigned:
                head = e.path.split(".")[0].split("[")[0]
                near = nearest(head, all_topics)
                raise self.mapping.error(
                    e,
                    f"no topic for {e.path} in {self.src}"
                    + (f"; nearest topics: {', '.join(near)}" if near else "; the recording has no topics")
                    + note,
                )
            topic = self.assigned[e.path]
            if topic not in self.topics:
                why = reason(topic)
                if why:
                    raise self.mapping.error(e, f"topic {topic} in {self.src} cannot be decoded: {why}")
                raise self.mapping.error(e, f"topic {topic} has no messages in {self.src}")

    def source_data(self, info: dict, warnings: list[str]) -> SourceData:
        """The collected samples, sorted by time (equal stamps: the last message kept), as a SourceData;
        records each topic's ``time_source`` in ``info['topics']`` and dropped duplicates."""
        signals: dict[str, tuple[str, Signal]] = {}
        label = None
        dups: dict[str, int] = {}
        for topic, col in self.topics.items():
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
            info["topics"].setdefault(topic, {})["time_source"] = col.time_source
        if dups:
            info["duplicate_stamps_dropped"] = dups
        return SourceData(signals, label, info, warnings)
