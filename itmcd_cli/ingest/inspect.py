"""``itmcd inspect``: what a recording holds and what a mapping can name."""

from __future__ import annotations

import datetime
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.bag_source import KIND_TEXT, inspect_bag, rosbags_kind
from itmcd_cli.ingest.csv_source import inspect_csv, is_csv
from itmcd_cli.ingest.hdf5_source import format_hdf5, inspect_hdf5, is_hdf5, split_selector
from itmcd_cli.ingest.mcap_source import inspect_mcap


def inspect_source(src: Path) -> dict:
    """What :func:`format_inspect` shows: for an MCAP file or rosbag2 folder its channels and field
    paths (:func:`~itmcd_cli.ingest.mcap_source.inspect_mcap`), the same for a ROS 1 bag or a sqlite3
    rosbag2 folder (:func:`~itmcd_cli.ingest.bag_source.inspect_bag`), for a CSV its columns, rows and
    time range, for an HDF5 file its demos, datasets, attributes and MuJoCo names
    (:func:`~itmcd_cli.ingest.hdf5_source.inspect_hdf5`)."""
    if is_hdf5(src):
        if not split_selector(src)[0].exists():
            raise ItmcdError("source not found", where=str(src))
        return inspect_hdf5(src)
    src = Path(src)
    if not src.exists():
        raise ItmcdError("source not found", where=str(src))
    if is_csv(src):
        return inspect_csv(src)
    if rosbags_kind(src):
        return inspect_bag(src)
    return inspect_mcap(src)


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
    if info["kind"] == "hdf5":
        return format_hdf5(info, _table)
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
    if info["kind"] in KIND_TEXT and "reader" in info:
        what, second = KIND_TEXT[info["kind"]], f"reader    {info['reader']}"
    else:
        what = "rosbag2 folder" if info["kind"] == "rosbag2" else "MCAP"
        second = f"profile   {info['profile'] or '-'}    library: {info['library'] or '-'}"
    lines = [
        f"source    {info['source']} ({what}, {len(info['files'])} file{'s' * (len(info['files']) > 1)})",
        second,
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
