"""Mappings (``itmcd.mapping/1``): which message path or column becomes which named state/action column.

A state/action entry has exactly one of (the schema checks it):

- ``path``: one message path (MCAP / rosbag2) or column name (CSV);
- ``distance: [A, B]``: the Euclidean distance between two 3-vectors. An operand is either a path to
  a message with fields ``x``, ``y``, ``z`` (``/gripper/pose.pose.position`` reads
  ``/gripper/pose.pose.position.x`` ``.y`` ``.z``; in a CSV, columns named ``A.x``, ``A.y``, ``A.z``)
  or a list of three paths / column names (``[ee_x, ee_y, ee_z]``); in an HDF5 source ``.x .y .z`` of a
  3-column dataset or of ``/mujoco/site/NAME/pos`` are its columns 0, 1, 2;
- ``difference: [a, b]``: ``a - b`` of two scalar paths / columns.

Each component of a derived entry is read and resampled like a ``path`` entry (with the entry's
``interpolate`` and ``max_gap_s``); the feature is computed from the resampled components.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.resample import DEFAULT_MAX_GAP_S
from itmcd_cli.io.files import read_validated, sha256_file

DERIVED = ("distance", "difference")


@dataclass(frozen=True)
class Entry:
    """One mapping entry: column ``name`` (or the label source), its ``path``, where it sits in the file.

    ``kind`` is ``path``, ``distance`` or ``difference``; a derived entry has ``path == ""`` and the
    plain entries it reads in ``parts`` (distance: A.x A.y A.z B.x B.y B.z; difference: a b).
    ``max_gap_s`` is the entry's own gap limit (None: the clock's for ``linear``, none for ``hold``).
    ``path_field`` is the JSON path of the path text in the mapping file (errors about it point there).
    """

    name: str
    path: str
    interpolate: str
    role: str  # state | action | labels
    field: str  # JSON path of the entry in the mapping file, e.g. $.state[2]
    max_gap_s: float | None = None
    kind: str = "path"
    parts: tuple[Entry, ...] = ()
    path_field: str = ""

    @property
    def components(self) -> tuple[Entry, ...]:
        """The plain (``path``) entries a source has to read for this entry."""
        return self.parts if self.kind != "path" else (self,)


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
        """The state and action entries, as written (derived ones included)."""
        return self.state + self.action

    @property
    def components(self) -> tuple[Entry, ...]:
        """The plain entries the sources read: ``path`` entries and the parts of derived ones."""
        return tuple(c for e in self.signals for c in e.components)

    def gap_limit(self, entry: Entry) -> tuple[float, str] | None:
        """``(limit_s, setting)`` that bounds the gaps of ``entry``, or None (a ``hold`` entry without its own)."""
        if entry.max_gap_s is not None:
            return entry.max_gap_s, f"{entry.field}.max_gap_s"
        if entry.interpolate == "hold":
            return None
        return self.max_gap_s, "clock.max_gap_s"

    def error(self, entry: Entry, message: str) -> ItmcdError:
        return ItmcdError(message, where=self.path, field=entry.path_field or f"{entry.field}.path")


def _parts(e: dict, role: str, where: str, kind: str, common: dict) -> tuple[Entry, ...]:
    """The plain entries a derived entry reads (named ``NAME[j]``)."""
    paths: list[tuple[str, str]] = []  # (path, JSON path of its text)
    for i, op in enumerate(e[kind]):
        at = f"{where}.{kind}[{i}]"
        if kind == "distance" and isinstance(op, str):
            paths += [(f"{op}.{axis}", at) for axis in "xyz"]
        elif isinstance(op, list):
            paths += [(p, f"{at}[{k}]") for k, p in enumerate(op)]
        else:
            paths.append((op, at))
    return tuple(
        Entry(f"{e['name']}[{j}]", p, role=role, field=where, path_field=at, **common)
        for j, (p, at) in enumerate(paths)
    )


def _entry(e: dict, role: str, where: str) -> Entry:
    common = {"interpolate": e.get("interpolate", "linear"), "max_gap_s": e.get("max_gap_s")}
    if common["max_gap_s"] is not None:
        common["max_gap_s"] = float(common["max_gap_s"])
    kind = next((k for k in DERIVED if k in e), "path")
    if kind == "path":
        return Entry(e["name"], e["path"], role=role, field=where, path_field=f"{where}.path", **common)
    return Entry(
        e["name"], "", role=role, field=where, kind=kind, parts=_parts(e, role, where, kind, common), **common
    )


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
            entries[role].append(_entry(e, role, where))
    for e in (*entries["state"], *entries["action"]):
        for c in e.parts:  # internal names of derived parts must not shadow a column
            if c.name in seen:
                raise ItmcdError(
                    f"name {c.name!r} is reserved for a part of {e.name!r} at {e.field}; rename it",
                    where=str(path),
                    field=f"{seen[c.name]}.name",
                )
    labels = None
    if doc.get("labels"):
        labels = Entry("labels", doc["labels"]["path"], "hold", "labels", "$.labels", path_field="$.labels.path")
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
