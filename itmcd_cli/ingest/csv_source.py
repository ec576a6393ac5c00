"""CSV sources: a header row, a clock column ``t`` (seconds), one row per instant.

Rules (a mapping path is a column name):
- ``t`` must be a finite number in every row and must not decrease (a CSV whose time goes back is
  not one recording: error naming the line); rows with equal ``t`` keep the last;
- a numeric cell that is empty or ``nan`` means "no sample of this column in this row" (exports
  of several topics leave such holes); each column is resampled from its own samples, so long
  holes are caught by the gap check of ``linear`` columns (a ``hold`` column is held across them);
  a text cell or an infinite value is an error naming the line;
- a label column: empty cells are "no new label"; other cells are step names.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError, nearest
from itmcd_cli.ingest.mapping import Mapping
from itmcd_cli.ingest.resample import SourceData, sort_dedupe
from itmcd_cli.io.files import sha256_file

TIME_COLUMN = "t"


@dataclass(frozen=True)
class CsvTable:
    """A parsed CSV: ``columns``, ``cells[col]`` (raw strings, one per row), ``t_ns (rows,)`` int64,
    ``lines[i]`` the file line of row i."""

    path: Path
    columns: tuple[str, ...]
    cells: dict[str, list[str]]
    t_ns: np.ndarray
    lines: tuple[int, ...]

    @property
    def rows(self) -> int:
        return int(self.t_ns.size)


def read_csv(path: Path) -> CsvTable:
    """Read and check a CSV file (header, ``t`` column, row lengths, time order)."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ItmcdError("source not found", where=where) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ItmcdError(f"cannot read as UTF-8 text ({exc.__class__.__name__})", where=where) from None
    if not text.strip():
        raise ItmcdError("empty CSV file (expected a header row with a column 't')", where=where)
    try:
        dialect = csv.Sniffer().sniff(text[:4096], delimiters=",;\t")
        delimiter = dialect.delimiter
    except csv.Error:
        delimiter = ","
    reader = csv.reader(text.splitlines(), delimiter=delimiter)
    header = [h.strip() for h in next(reader)]
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise ItmcdError(f"duplicate column {dup!r}", where=where, field="line 1")
    if TIME_COLUMN not in header:
        near = nearest(TIME_COLUMN, header, 3)
        raise ItmcdError(
            f"no clock column 't' (seconds); columns: {', '.join(header[:10])}"
            + (f"; nearest: {', '.join(near)}" if near else ""),
            where=where,
            field="line 1",
        )
    cells: dict[str, list[str]] = {h: [] for h in header}
    lines = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ItmcdError(
                f"{len(row)} cells, the header has {len(header)}", where=where, field=f"line {lineno}"
            )
        for h, c in zip(header, row, strict=True):
            cells[h].append(c.strip())
        lines.append(lineno)
    if not lines:
        raise ItmcdError("no data rows after the header", where=where)
    t = np.empty(len(lines))
    for i, c in enumerate(cells[TIME_COLUMN]):
        v = _number(c)
        if v is None or not math.isfinite(v):
            raise ItmcdError(
                f"column t: expected a finite time in seconds, got {c!r}",
                where=where,
                field=f"line {lines[i]}",
            )
        t[i] = v
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise ItmcdError(
            f"column t goes backwards ({t[i]:g} s after {t[i - 1]:g} s); a CSV source must be one "
            "recording in time order",
            where=where,
            field=f"line {lines[i]}",
        )
    t_ns = np.round(t * 1e9).astype(np.int64)
    return CsvTable(path, tuple(header), cells, t_ns, tuple(lines))


def _number(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def check_column(table: CsvTable, name: str, field: str, where: str) -> None:
    """Raise naming the mapping entry if ``name`` is not a column of the table."""
    if name not in table.columns:
        near = nearest(name, [c for c in table.columns if c != TIME_COLUMN], 3)
        raise ItmcdError(
            f"no column {name!r} in {table.path}" + (f"; nearest: {', '.join(near)}" if near else ""),
            where=where,
            field=field,
        )


def numeric_column(table: CsvTable, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t_ns, values)`` of the rows where column ``name`` holds a number (empty / nan skipped)."""
    keep_t, vals = [], []
    for i, c in enumerate(table.cells[name]):
        if c == "":
            continue
        v = _number(c)
        if v is None:
            raise ItmcdError(
                f"column {name!r}: expected a number, got {c!r}",
                where=str(table.path),
                field=f"line {table.lines[i]}",
            )
        if math.isnan(v):
            continue
        if math.isinf(v):
            raise ItmcdError(
                f"column {name!r}: infinite value", where=str(table.path), field=f"line {table.lines[i]}"
            )
        keep_t.append(table.t_ns[i])
        vals.append(v)
    if not vals:
        raise ItmcdError(f"column {name!r} has no numbers", where=str(table.path))
    return np.asarray(keep_t, dtype=np.int64), np.asarray(vals, dtype=float)


def label_column(table: CsvTable, name: str) -> tuple[np.ndarray, list[str]]:
    """``(t_ns, labels)`` of the rows where the label column is not empty."""
    idx = [i for i, c in enumerate(table.cells[name]) if c != ""]
    return table.t_ns[idx], [table.cells[name][i] for i in idx]


def inspect_csv(path: Path) -> dict:
    """Columns (with how many numeric / empty / text cells), rows and time range of a CSV."""
    table = read_csv(path)
    cols = []
    for name in table.columns:
        kinds = {"number": 0, "empty": 0, "text": 0}
        for c in table.cells[name]:
            kinds[
                "empty" if c == "" or c.lower() == "nan" else "number" if _number(c) is not None else "text"
            ] += 1
        cols.append({"name": name, **kinds})
    t = table.t_ns / 1e9
    return {
        "source": str(path),
        "kind": "csv",
        "rows": table.rows,
        "time": {"start_s": float(t[0]), "end_s": float(t[-1]), "duration_s": float(t[-1] - t[0])},
        "duplicate_times": int(np.sum(np.diff(table.t_ns) == 0)),
        "columns": cols,
    }


def is_csv(src: Path) -> bool:
    return Path(src).suffix.lower() in (".csv", ".tsv")


def read_csv_source(src: Path, mapping: Mapping) -> SourceData:
    """The mapped columns of one CSV file as signals (a mapping path is a column name; a derived
    entry's parts are columns too)."""
    table = read_csv(src)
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
    for e in mapping.components:
        check_column(table, e.path, e.path_field, mapping.path)
        t, v = numeric_column(table, e.path)
        sig = sort_dedupe(t, v)
        signals[e.name] = (e.path, sig)
        info["topics"][e.path] = {"samples": int(t.size), "start_ns": int(t[0]), "end_ns": int(t[-1])}
    label = None
    if mapping.labels:
        check_column(table, mapping.labels.path, "$.labels.path", mapping.path)
        t, s = label_column(table, mapping.labels.path)
        if len(s):
            lab = sort_dedupe(t, np.asarray(s, dtype=object))
            label = (lab.t_ns, list(lab.values))
        else:
            label = (np.zeros(0, np.int64), [])
    return SourceData(signals, label, info, warnings)
