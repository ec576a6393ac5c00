"""Mappings (``itmcd.mapping/1``): which message path or column becomes which named state/action column."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.resample import DEFAULT_MAX_GAP_S
from itmcd_cli.io.files import read_validated, sha256_file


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
