"""Recording of simulated episodes: the Episode container and writers for MCAP, CSV and mappings.

Pure I/O shared by both simulated domains (:mod:`itmcd_cli.sim.blocksort`,
:mod:`itmcd_cli.sim.pour`). Nothing here draws the episodes themselves; the only randomness is the
small log-time jitter of MCAP messages, seeded from the episode id so files are reproducible.

MCAP layout (ROS 2 profile, CDR encoding), for a domain ``D`` (``blocksort`` or ``pour``):

``/D/state``   ``itmcd_sim/msg/<D>State``  -- ``std_msgs/Header header`` + one ``float64`` per state name
``/D/action``  ``itmcd_sim/msg/<D>Action`` -- ``std_msgs/Header header`` + one ``float64`` per action name
``/task/step`` ``std_msgs/msg/String``     -- the step label, published at the first sample and at each
               sample where the label changes

Header stamps are the exact sample times (``start_time_s + t``). State and action messages are
logged 0.1-2 ms after their stamp (transport delay); a ``/task/step`` message is logged 1 ms *before*
the first sample of its step (the annotation is published as the step begins), so holding the most
recent label at each sample time reproduces ``Episode.labels`` exactly on either clock.
"""

from __future__ import annotations

import csv
import json
import os
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "BASE_EPOCH_S",
    "DEMO_SPACING_S",
    "Episode",
    "mapping",
    "msgdef",
    "write_csv",
    "write_dataset",
    "write_mapping",
    "write_mcap",
]

BASE_EPOCH_S = 1_700_000_000.0
"""Start time (UNIX seconds) of the first demo of a recording session."""
DEMO_SPACING_S = 120.0
"""Offset between the start times of consecutive demos (demo ``i`` starts at BASE + i * spacing)."""

_SEPARATOR = "=" * 80
_TIME_DEF = "int32 sec\nuint32 nanosec\n"
_HEADER_DEF = "builtin_interfaces/Time stamp\nstring frame_id\n"
_STRING_DEF = "string data\n"
_FRAME_ID = "table"


@dataclass(frozen=True, eq=False)
class Episode:
    """One simulated demonstration.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times in seconds, starting at 0.
    states : ndarray, shape (T, n)
    actions : ndarray, shape (T, m)
        ``actions[t]`` is applied between sample ``t`` and ``t + 1``; the last row is not used by the
        dynamics (it repeats the final gripper command with zero motion).
    labels : list of str, length T
        The step being executed at each sample.
    state_names, action_names : tuple of str
    meta : dict
        JSON-able facts about the episode (``id``, ``domain``, ``scenario``, ``seed``, ``index``,
        ``rate_hz``, step list and domain-specific extras).
    """

    t: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    labels: list[str]
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        states = np.asarray(self.states, dtype=float)
        actions = np.asarray(self.actions, dtype=float)
        T = t.shape[0]
        if t.ndim != 1 or states.shape != (T, len(self.state_names)):
            raise ValueError(f"states must have shape ({T}, {len(self.state_names)}), got {states.shape}")
        if actions.shape != (T, len(self.action_names)):
            raise ValueError(f"actions must have shape ({T}, {len(self.action_names)}), got {actions.shape}")
        if len(self.labels) != T:
            raise ValueError(f"labels must have length {T}, got {len(self.labels)}")
        for arr in (t, states, actions):
            arr.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "labels", list(self.labels))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "action_names", tuple(self.action_names))

    @property
    def id(self) -> str:
        return str(self.meta.get("id", "episode"))

    @property
    def rate_hz(self) -> float:
        return float(self.meta.get("rate_hz", 1.0 / float(np.median(np.diff(self.t)))))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def state(self, name: str) -> np.ndarray:
        """The column of state ``name``, shape (T,)."""
        return self.states[:, self.state_names.index(name)]

    def action(self, name: str) -> np.ndarray:
        """The column of action ``name``, shape (T,)."""
        return self.actions[:, self.action_names.index(name)]

    def step_names(self) -> list[str]:
        """Step labels in order of appearance (consecutive repeats collapsed)."""
        out: list[str] = []
        for lab in self.labels:
            if not out or out[-1] != lab:
                out.append(lab)
        return out

    def segment(self, start: int, stop: int | None = None, **meta: Any) -> Episode:
        """Samples ``start:stop`` as a new episode, time re-based to 0; ``meta`` entries are updated."""
        sl = slice(start, stop)
        t = self.t[sl]
        new_meta = dict(self.meta)
        new_meta.update(meta)
        return Episode(
            t=t - t[0],
            states=self.states[sl].copy(),
            actions=self.actions[sl].copy(),
            labels=self.labels[sl],
            state_names=self.state_names,
            action_names=self.action_names,
            meta=new_meta,
        )


# ---------------------------------------------------------------------------------------------------
# MCAP


def msgdef(field_names: Sequence[str]) -> str:
    """ROS 2 message definition (concatenated with its dependencies) of a stamped float64 record."""
    own = "std_msgs/Header header\n" + "".join(f"float64 {name}\n" for name in field_names)
    return (
        own
        + f"{_SEPARATOR}\nMSG: std_msgs/Header\n{_HEADER_DEF}"
        + f"{_SEPARATOR}\nMSG: builtin_interfaces/Time\n{_TIME_DEF}"
    )


def _type_name(domain: str, kind: str) -> str:
    camel = "".join(part.capitalize() for part in domain.replace("-", "_").split("_"))
    return f"itmcd_sim/msg/{camel}{kind}"


def _check_domain(domain: str) -> None:
    if not domain or not domain.replace("_", "").isalnum() or not domain[0].isalpha():
        raise ValueError(f"domain must be a lower-case identifier, got {domain!r}")


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _jitter_rng(episode: Episode) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(episode.id.encode()), int(episode.meta.get("seed", 0) or 0)])


def write_mcap(
    path: str | os.PathLike[str],
    episode: Episode,
    *,
    domain: str,
    start_time_s: float | None = None,
) -> Path:
    """Write ``episode`` as one ROS 2 MCAP recording (see the module docstring for the layout).

    Parameters
    ----------
    path : the ``.mcap`` file to create (overwritten if it exists; :func:`write_dataset` guards).
    episode : the demo.
    domain : topic / type prefix, e.g. ``"blocksort"``.
    start_time_s : UNIX time of the first sample; default ``BASE_EPOCH_S + DEMO_SPACING_S * index``
        with ``index = episode.meta["index"]`` (0 if absent).
    """
    from mcap_ros2.writer import Writer

    _check_domain(domain)
    path = Path(path)
    if start_time_s is None:
        start_time_s = BASE_EPOCH_S + DEMO_SPACING_S * int(episode.meta.get("index", 0) or 0)
    base_ns = int(round(start_time_s * 1e9))
    stamps = base_ns + np.round(episode.t * 1e9).astype(np.int64)
    rng = _jitter_rng(episode)
    T = len(episode)
    state_jitter = rng.integers(100_000, 2_000_001, size=T)
    action_jitter = rng.integers(100_000, 2_000_001, size=T)

    state_topic, action_topic = f"/{domain}/state", f"/{domain}/action"
    records: list[tuple[int, int, str, dict[str, Any]]] = []  # (log_time, publish_time, topic, message)
    prev_label: str | None = None
    for i in range(T):
        ns = int(stamps[i])
        header = {"stamp": _stamp(ns), "frame_id": _FRAME_ID}
        label = episode.labels[i]
        if label != prev_label:
            records.append((ns - 1_000_000, ns - 1_000_000, "/task/step", {"data": label}))
            prev_label = label
        smsg: dict[str, Any] = {"header": header}
        smsg.update({n: float(v) for n, v in zip(episode.state_names, episode.states[i], strict=True)})
        amsg: dict[str, Any] = {"header": header}
        amsg.update({n: float(v) for n, v in zip(episode.action_names, episode.actions[i], strict=True)})
        records.append((ns + int(state_jitter[i]), ns, state_topic, smsg))
        records.append((ns + int(action_jitter[i]), ns, action_topic, amsg))
    records.sort(key=lambda r: r[0])

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        writer = Writer(fh)
        schemas = {
            state_topic: writer.register_msgdef(_type_name(domain, "State"), msgdef(episode.state_names)),
            action_topic: writer.register_msgdef(_type_name(domain, "Action"), msgdef(episode.action_names)),
            "/task/step": writer.register_msgdef("std_msgs/msg/String", _STRING_DEF),
        }
        sequence = dict.fromkeys(schemas, 0)
        for log_time, publish_time, topic, msg in records:
            writer.write_message(
                topic,
                schemas[topic],
                msg,
                log_time=log_time,
                publish_time=publish_time,
                sequence=sequence[topic],
            )
            sequence[topic] += 1
        writer.add_metadata(
            "itmcd_sim.episode",
            {"id": episode.id, "domain": domain, "meta": json.dumps(episode.meta, sort_keys=True)},
        )
        writer.finish()
    return path


# ---------------------------------------------------------------------------------------------------
# CSV


def write_csv(path: str | os.PathLike[str], episode: Episode) -> Path:
    """Write ``episode`` as CSV: columns ``t``, the state names, the action names, ``label``.

    Floats are written with Python's shortest round-trip representation, so reading them back
    with ``float()`` gives the exact values.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t", *episode.state_names, *episode.action_names, "label"])
        for i in range(len(episode)):
            row = [repr(float(episode.t[i]))]
            row += [repr(float(v)) for v in episode.states[i]]
            row += [repr(float(v)) for v in episode.actions[i]]
            row.append(episode.labels[i])
            w.writerow(row)
    return path


# ---------------------------------------------------------------------------------------------------
# mapping


def mapping(
    domain: str,
    state_names: Sequence[str],
    action_names: Sequence[str],
    *,
    fmt: str,
    rate_hz: float,
    hold: Iterable[str] = ("k",),
) -> dict[str, Any]:
    """The ingest mapping (``itmcd.mapping/1``, DESIGN §2) for recordings written by this module.

    ``fmt="mcap"`` gives message paths (``/blocksort/state.e_x``), ``fmt="csv"`` column names. The
    actions named in ``hold`` (binary / stepwise commands such as the gripper-closed flag ``k``)
    get ``interpolate: hold``; everything else uses the default linear interpolation.
    """
    _check_domain(domain)
    if fmt not in ("mcap", "csv"):
        raise ValueError(f"fmt must be 'mcap' or 'csv', got {fmt!r}")
    hold = set(hold)

    def path_of(kind: str, name: str) -> str:
        return f"/{domain}/{kind}.{name}" if fmt == "mcap" else name

    actions = []
    for name in action_names:
        entry: dict[str, Any] = {"name": name, "path": path_of("action", name)}
        if name in hold:
            entry["interpolate"] = "hold"
        actions.append(entry)
    return {
        "format": "itmcd.mapping/1",
        "clock": {"rate_hz": float(rate_hz), "time": "header", "max_gap_s": 0.5},
        "state": [{"name": name, "path": path_of("state", name)} for name in state_names],
        "action": actions,
        "labels": {"path": "/task/step.data" if fmt == "mcap" else "label"},
    }


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110, allow_unicode=True)


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_mapping(path: str | os.PathLike[str], mapping_dict: dict[str, Any]) -> Path:
    """Write a mapping dict as YAML (keys in insertion order, leaf lists/dicts in flow style)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_text_atomic(path, _dump_yaml(mapping_dict))
    return path


# ---------------------------------------------------------------------------------------------------
# dataset


def write_dataset(
    out_dir: str | os.PathLike[str],
    episodes: Sequence[Episode],
    *,
    domain: str,
    fmt: str,
) -> list[Path]:
    """Write a folder of recordings: ``<id>.mcap`` (or ``<id>.csv``) per episode, ``mapping.yaml``
    and ``episodes.yaml`` (``format: itmcd.simdata/1``; per episode id, file, scenario, seed,
    index, steps = number of samples, step_names, and the episode's meta).

    Raises ``FileExistsError`` (before writing anything) if any target file already exists, and
    ``ValueError`` if the episodes disagree on names or rate or repeat an id. Demo ``i`` of the
    list starts at ``BASE_EPOCH_S + DEMO_SPACING_S * i`` in MCAP files. Returns the written paths.
    """
    if fmt not in ("mcap", "csv"):
        raise ValueError(f"fmt must be 'mcap' or 'csv', got {fmt!r}")
    _check_domain(domain)
    if not episodes:
        raise ValueError("no episodes to write")
    first = episodes[0]
    ids = [ep.id for ep in episodes]
    if len(set(ids)) != len(ids):
        raise ValueError(f"episode ids are not unique: {ids}")
    for ep in episodes:
        if ep.state_names != first.state_names or ep.action_names != first.action_names:
            raise ValueError(f"episode {ep.id}: state/action names differ from episode {first.id}")
        if abs(ep.rate_hz - first.rate_hz) > 1e-9:
            raise ValueError(f"episode {ep.id}: rate {ep.rate_hz} Hz differs from {first.rate_hz} Hz")

    out = Path(out_dir)
    files = [out / f"{ep.id}.{fmt}" for ep in episodes]
    mapping_path, index_path = out / "mapping.yaml", out / "episodes.yaml"
    existing = [p for p in [*files, mapping_path, index_path] if p.exists()]
    if existing:
        raise FileExistsError(f"refusing to overwrite existing file(s): {', '.join(map(str, existing))}")
    out.mkdir(parents=True, exist_ok=True)

    entries = []
    for i, (ep, file) in enumerate(zip(episodes, files, strict=True)):
        tmp = file.with_name(f".{file.name}.tmp")
        if fmt == "mcap":
            write_mcap(tmp, ep, domain=domain, start_time_s=BASE_EPOCH_S + DEMO_SPACING_S * i)
        else:
            write_csv(tmp, ep)
        os.replace(tmp, file)
        entries.append(
            {
                "id": ep.id,
                "file": file.name,
                "scenario": ep.meta.get("scenario"),
                "seed": ep.meta.get("seed"),
                "index": ep.meta.get("index"),
                "steps": len(ep),
                "step_names": ep.step_names(),
                "meta": json.loads(json.dumps(ep.meta)),
            }
        )
    write_mapping(
        mapping_path,
        mapping(domain, first.state_names, first.action_names, fmt=fmt, rate_hz=first.rate_hz),
    )
    index = {
        "format": "itmcd.simdata/1",
        "domain": domain,
        "source_format": fmt,
        "rate_hz": first.rate_hz,
        "state_names": list(first.state_names),
        "action_names": list(first.action_names),
        "episodes": entries,
    }
    _write_text_atomic(index_path, _dump_yaml(index))
    return [*files, mapping_path, index_path]
