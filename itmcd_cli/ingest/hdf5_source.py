"""HDF5 sources: robosuite / robomimic ``demo.hdf5`` files, one demo per ``data/demo_N`` group.

Demos are the groups ``data/demo_N`` in the order of N (files start at demo_1 or demo_0); their ids
are ``<file stem>_demo_N``; ``FILE.hdf5#demo_3`` reads only that one. Mapping paths:

- ``/DATASET[i]``: column ``i`` of a dataset of the demo group (``/actions[0]``,
  ``/obs/robot0_eef_pos[2]``); a 1-D dataset takes no index; ``.x`` ``.y`` ``.z`` are ``[0]`` ``[1]``
  ``[2]``, so ``distance: [/obs/robot0_eef_pos, /obs/object]`` works. Its rows are the demo's steps;
- ``/mujoco/site/NAME/pos[i]``, ``/mujoco/body/NAME/pos[i]``: world position from MuJoCo's
  ``mj_kinematics`` at the stored ``states`` (``.../pos`` is a 3-vector for ``distance``);
- ``/mujoco/joint/NAME/qpos``, ``.../qvel`` (``[i]`` for free and ball joints): read from ``states``.

``states`` rows are ``[time, qpos (nq), qvel (nv)]``; a width other than ``1 + nq + nv`` is an
error. The model is the demo's ``model_file`` attribute: the MJCF text, or a file name resolved as
``models/<name>`` beside the HDF5 file (see :mod:`itmcd_cli.ingest.mujoco_model`).

The clock: ``states[:, 0]`` (seconds) when the demo has ``states``; otherwise step ``k`` is at
``k / control_freq``, read from the ``data`` group's attribute ``env_args`` (JSON,
``env_kwargs.control_freq``, as robomimic writes it) or ``env_info`` (JSON, ``control_freq``).
HDF5 files have no step labels.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError, nearest
from itmcd_cli.ingest.mapping import Entry, Mapping
from itmcd_cli.ingest.mujoco_model import (
    INSTALL_HINT,
    Kinematics,
    ModelError,
    joint_type,
    load_kinematics,
)
from itmcd_cli.ingest.resample import Signal, SourceData
from itmcd_cli.io.files import sha256_file

SUFFIXES = (".hdf5", ".h5", ".he5")
_DEMO = re.compile(r"^demo_(\d+)$")
_PATH = re.compile(r"^(?P<base>/[^\[\]]*?)(?:\[\s*(?P<index>-?\d+)\s*\]|\.(?P<axis>[xyz]))?$")
_MUJOCO = re.compile(r"^/mujoco/(?P<kind>site|body|joint)/(?P<name>[^/]+)/(?P<attr>[A-Za-z_]+)$")
_ATTRS = {"site": ("pos",), "body": ("pos",), "joint": ("qpos", "qvel")}


def split_selector(src: Path | str) -> tuple[Path, str | None]:
    """``(file, demo key or None)`` of ``FILE.hdf5#demo_3`` / ``FILE.hdf5``."""
    text = str(src)
    head, sep, sel = text.rpartition("#")
    if sep and Path(head).suffix.lower() in SUFFIXES:
        return Path(head), sel
    return Path(text), None


def is_hdf5(src: Path | str) -> bool:
    return split_selector(src)[0].suffix.lower() in SUFFIXES


def _h5py(where: str):
    try:
        import h5py
    except ImportError:
        raise ItmcdError(f"HDF5 sources need h5py and mujoco: {INSTALL_HINT}", where=where) from None
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise ItmcdError(f"HDF5 sources need h5py and mujoco: {INSTALL_HINT}", where=where) from None
    return h5py


def _open(path: Path):
    h5py = _h5py(str(path))
    if not path.exists():
        raise ItmcdError("source not found", where=str(path))
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ItmcdError(f"cannot read as HDF5 ({' '.join(str(exc).split())[:200]})", where=str(path)) from None


def _demo_keys(f, path: Path) -> list[str]:
    if "data" not in f or not hasattr(f["data"], "keys"):
        raise ItmcdError(
            "no group 'data' (a robosuite / robomimic demo.hdf5 holds data/demo_N groups)", where=str(path)
        )
    keys = [k for k in f["data"].keys() if _DEMO.match(k) and hasattr(f["data"][k], "keys")]
    if not keys:
        raise ItmcdError("no data/demo_N groups in group 'data'", where=str(path))
    return sorted(keys, key=lambda k: int(_DEMO.match(k).group(1)))


def _selected(f, path: Path, sel: str | None) -> list[str]:
    keys = _demo_keys(f, path)
    if sel is None:
        return keys
    if sel not in keys:
        near = nearest(sel, keys)
        raise ItmcdError(
            f"no demo {sel!r} in {path} ({len(keys)} demos: {keys[0]} .. {keys[-1]}); nearest: {', '.join(near)}",
            where=f"{path}#{sel}",
        )
    return [sel]


def demo_ids(src: Path | str) -> list[str]:
    """The ids of the demos a source names (``<stem>_demo_N``), in order."""
    path, sel = split_selector(src)
    with _open(path) as f:
        return [f"{path.stem}_{k}" for k in _selected(f, path, sel)]


# ---------------------------------------------------------------- paths


@dataclass(frozen=True)
class H5Path:
    """A parsed HDF5 mapping path: ``kind`` dataset | site | body | joint, the dataset path or object
    name, ``attr`` (pos, qpos, qvel; "" for a dataset) and the column index (None: none given)."""

    kind: str
    name: str
    attr: str
    index: int | None


def parse_path(text: str) -> H5Path:
    """Parse a mapping path of an HDF5 source; ValueError saying what was expected."""
    m = _PATH.match(text.strip())
    if not m or m.group("base") in ("", "/"):
        raise ValueError(
            f"cannot parse {text!r} as an HDF5 path (expected /DATASET[i], /mujoco/site/NAME/pos[i], "
            "/mujoco/body/NAME/pos[i] or /mujoco/joint/NAME/qpos)"
        )
    base = m.group("base").rstrip("/")
    index = int(m.group("index")) if m.group("index") is not None else None
    if m.group("axis"):
        index = "xyz".index(m.group("axis"))
    if base == "/mujoco" or base.startswith("/mujoco/"):
        mm = _MUJOCO.match(base)
        if not mm or mm.group("attr") not in _ATTRS[mm.group("kind")]:
            raise ValueError(
                f"cannot parse {text!r}: expected /mujoco/site/NAME/pos[i], /mujoco/body/NAME/pos[i], "
                "/mujoco/joint/NAME/qpos or /mujoco/joint/NAME/qvel"
            )
        return H5Path(mm.group("kind"), mm.group("name"), mm.group("attr"), index)
    return H5Path("dataset", base, "", index)


# ---------------------------------------------------------------- one demo


def _datasets(group, prefix: str = "") -> dict[str, object]:
    """Every dataset under ``group`` by its mapping path (``/obs/robot0_eef_pos``)."""
    out = {}
    for k, v in group.items():
        p = f"{prefix}/{k}"
        if hasattr(v, "shape"):
            out[p] = v
        else:
            out.update(_datasets(v, p))
    return out


def _json_attr(attrs, name: str) -> dict:
    raw = attrs.get(name)
    if raw is None:
        return {}
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        doc = json.loads(str(raw))
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}


def control_freq(data_attrs) -> float | None:
    """The control rate in Hz from ``env_args`` (``env_kwargs.control_freq``) or ``env_info`` (``control_freq``)."""
    kwargs = _json_attr(data_attrs, "env_args").get("env_kwargs")
    for doc in (kwargs if isinstance(kwargs, dict) else {}, _json_attr(data_attrs, "env_info")):
        v = doc.get("control_freq")
        if isinstance(v, (int, float)) and v > 0:
            return float(v)
    return None


class _Demo:
    """One ``data/demo_N`` group: its steps, clock, datasets and (on demand) its MuJoCo model."""

    def __init__(self, f, path: Path, key: str, models: dict[str, Kinematics]):
        self.path, self.key, self.where = path, key, f"{path}#{key}"
        self.group = f["data"][key]
        self.datasets = _datasets(self.group)
        self._models = models
        self._kin: Kinematics | None = None
        self.model_from = ""
        self.states = None
        st = self.datasets.get("/states")
        if st is not None:
            if st.ndim != 2 or st.shape[1] < 1:
                raise ItmcdError(f"states has shape {st.shape}; expected (steps, 1 + nq + nv)", where=self.where,
                                 field=f"data/{key}/states")
            self.states = np.asarray(st[()], dtype=float)
            self.steps = self.states.shape[0]
            t = self.states[:, 0]
            self.clock = "states[:, 0]"
        else:
            rate = control_freq(f["data"].attrs)
            if rate is None:
                raise ItmcdError(
                    "no states dataset (its column 0 is the clock) and no control rate in the data group's "
                    "attributes (env_args: env_kwargs.control_freq, or env_info: control_freq)",
                    where=self.where,
                )
            first = self.datasets.get("/actions")
            if first is None:
                first = next((v for v in self.datasets.values() if v.ndim), None)
            self.steps = int(first.shape[0]) if first is not None else 0
            t = np.arange(self.steps) / rate
            self.clock = f"step / control_freq ({rate:g} Hz)"
        if not np.all(np.isfinite(t)):
            raise ItmcdError("states[:, 0] (the clock) is not finite in every row", where=self.where,
                             field=f"data/{key}/states")
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise ItmcdError(
                f"states[:, 0] (the clock) does not increase at row {i} ({t[i]:g} s after {t[i - 1]:g} s)",
                where=self.where,
                field=f"data/{key}/states",
            )
        self.t_ns = np.round(t * 1e9).astype(np.int64)

    # -- the model

    def model_text(self) -> tuple[str, str]:
        """``(MJCF text, where it came from)`` of the demo's ``model_file`` attribute."""
        field = f"data/{self.key}.attrs.model_file"
        raw = self.group.attrs.get("model_file")
        if raw is None:
            raise ItmcdError("no model_file attribute (the MuJoCo model /mujoco/... paths need)",
                             where=self.where, field=field)
        if isinstance(raw, bytes):
            raw = raw.decode("utf-8", "replace")
        raw = str(raw)
        if raw.lstrip().startswith("<"):
            self.model_from = "its model_file attribute (MJCF text)"
            return raw, f"{self.where}: {field}"
        model_path = self.path.parent / "models" / raw
        if not model_path.is_file():
            raise ItmcdError(f"model file {model_path} not found (model_file {raw!r} is resolved as models/<name> "
                             "beside the HDF5 file)", where=self.where, field=field)
        self.model_from = f"models/{raw}"
        try:
            return model_path.read_text(encoding="utf-8"), str(model_path)
        except (OSError, UnicodeDecodeError) as exc:
            raise ItmcdError(f"cannot read ({exc.__class__.__name__})", where=str(model_path)) from None

    def kinematics(self) -> Kinematics:
        if self._kin is None:
            text, origin = self.model_text()
            kin = self._models.get(text)
            if kin is None:
                try:
                    kin = self._models[text] = load_kinematics(text)
                except ModelError as exc:
                    raise ItmcdError(str(exc), where=origin) from None
            if self.states is None:
                raise ItmcdError("no states dataset: /mujoco/... paths need the stored states", where=self.where)
            width = self.states.shape[1]
            if width != 1 + kin.nq + kin.nv:
                raise ItmcdError(
                    f"states has width {width}; the model has nq = {kin.nq}, nv = {kin.nv}: expected "
                    f"1 + nq + nv = {1 + kin.nq + kin.nv} (time, qpos, qvel)",
                    where=self.where,
                    field=f"data/{self.key}/states",
                )
            self._kin = kin
        return self._kin

    # -- values

    def dataset_column(self, p: H5Path, fail) -> np.ndarray:
        ds = self.datasets.get(p.name)
        if ds is None:
            near = nearest(p.name, self.datasets, 3)
            raise fail(f"no dataset {p.name} in {self.where}" + (f"; nearest: {', '.join(near)}" if near else ""))
        if ds.dtype.kind not in "fiub":
            raise fail(f"dataset {p.name} in {self.where} is not numeric ({ds.dtype})")
        if ds.ndim == 0 or ds.ndim > 2:
            raise fail(f"dataset {p.name} in {self.where} has shape {ds.shape}; expected (steps,) or (steps, k)")
        if ds.shape[0] != self.steps:
            raise fail(f"dataset {p.name} in {self.where} has {ds.shape[0]} rows; the demo has {self.steps} steps "
                       f"(clock: {self.clock})")
        if ds.ndim == 1:
            if p.index not in (None, 0, -1):
                raise fail(f"dataset {p.name} in {self.where} is 1-D; index [{p.index}] does not exist")
            return np.asarray(ds[()], dtype=float)
        width = ds.shape[1]
        if p.index is None:
            raise fail(f"dataset {p.name} in {self.where} has {width} columns; pick one with [i] (0 .. {width - 1})")
        if not -width <= p.index < width:
            raise fail(f"index [{p.index}] is out of range: dataset {p.name} in {self.where} has {width} columns")
        return np.asarray(ds[:, p.index], dtype=float)

    def object_id(self, p: H5Path, fail) -> int:
        kin = self.kinematics()
        try:
            return kin.id(p.kind, p.name)
        except ValueError:
            near = nearest(p.name, [n for n in kin.names[p.kind] if n], 3)
            raise fail(f"no {p.kind} {p.name!r} in the model of {self.where}; nearest: {', '.join(near)}") from None

    def joint_column(self, p: H5Path, fail) -> np.ndarray:
        kin = self.kinematics()
        j = self.object_id(p, fail)
        cols = kin.joint_columns(j, p.attr)
        if p.index is None and len(cols) > 1:
            raise fail(f"joint {p.name!r} is a {joint_type(kin, j)} joint with {len(cols)} {p.attr} values; "
                       f"pick one with [i] (0 .. {len(cols) - 1})")
        i = 0 if p.index is None else p.index
        if not -len(cols) <= i < len(cols):
            raise fail(f"index [{i}] is out of range: joint {p.name!r} has {len(cols)} {p.attr} values")
        return self.states[:, cols[i]].copy()


def _check_vector(p: H5Path, fail) -> int:
    if p.index is None:
        raise fail(f"/mujoco/{p.kind}/{p.name}/pos is a 3-vector: pick [0], [1] or [2] (or use it in distance)")
    if not -3 <= p.index < 3:
        raise fail(f"index [{p.index}] is out of range: a position has 3 components")
    return p.index % 3


def read_hdf5(src: Path | str, mapping: Mapping) -> list[tuple[str, SourceData]]:
    """``(demo id, SourceData)`` of every selected demo of one HDF5 file (no resampling)."""
    path, sel = split_selector(src)
    if mapping.labels is not None:
        raise mapping.error(mapping.labels, f"HDF5 sources have no step labels ({path}); remove labels")
    parsed: list[tuple[Entry, H5Path]] = []
    for e in mapping.components:
        try:
            parsed.append((e, parse_path(e.path)))
        except ValueError as exc:
            raise mapping.error(e, str(exc)) from None
    out = []
    models: dict[str, Kinematics] = {}
    with _open(path) as f:
        sha = sha256_file(path)
        for key in _selected(f, path, sel):
            demo = _Demo(f, path, key, models)
            out.append((f"{path.stem}_{key}", _read_demo(demo, parsed, mapping, sha)))
    return out


def _read_demo(demo: _Demo, parsed: list[tuple[Entry, H5Path]], mapping: Mapping, sha: str) -> SourceData:
    columns: dict[str, np.ndarray] = {}
    sites: dict[str, int] = {}
    bodies: dict[str, int] = {}
    need: list[tuple[Entry, H5Path, int]] = []
    for e, p in parsed:
        def fail(message, e=e):
            return mapping.error(e, message)

        if p.kind == "dataset":
            columns[e.name] = demo.dataset_column(p, fail)
        elif p.kind == "joint":
            columns[e.name] = demo.joint_column(p, fail)
        else:
            axis = _check_vector(p, fail)
            (sites if p.kind == "site" else bodies).setdefault(p.name, demo.object_id(p, fail))
            need.append((e, p, axis))
    if need:
        kin = demo.kinematics()
        site_names, body_names = list(sites), list(bodies)
        spos, bpos = kin.positions(demo.states[:, 1 : 1 + kin.nq], [sites[n] for n in site_names],
                                   [bodies[n] for n in body_names])
        for e, p, axis in need:
            if p.kind == "site":
                columns[e.name] = spos[:, site_names.index(p.name), axis]
            else:
                columns[e.name] = bpos[:, body_names.index(p.name), axis]
    t = demo.t_ns
    info: dict = {
        "path": demo.where,
        "file": str(demo.path),
        "demo": demo.key,
        "sha256": sha,
        "kind": "hdf5",
        "steps": int(demo.steps),
        "clock": demo.clock,
    }
    signals = {e.name: (e.path, Signal(t, columns[e.name])) for e, _p in parsed}  # one clock: every path has N samples
    return SourceData(signals, None, info, [])


# ---------------------------------------------------------------- inspect


def _short(value: object, width: int = 100) -> str:
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        value = value.item()
    text = " ".join(str(value).split())
    return text if len(text) <= width else f"{text[:width]}... ({len(text)} chars)"


def inspect_hdf5(src: Path | str) -> dict:
    """Demos and their lengths, the first (or selected) demo's datasets with shapes, the ``data``
    group's attributes, the clock, and every site, body and joint of that demo's model."""
    path, sel = split_selector(src)
    with _open(path) as f:
        keys = _selected(f, path, sel)
        models: dict[str, Kinematics] = {}
        demos, first = [], None
        for k in keys:
            d = _Demo(f, path, k, models)
            first = first or d
            demos.append({"key": k, "id": f"{path.stem}_{k}", "steps": int(d.steps), "clock": d.clock})
        datasets = [
            {"path": p, "shape": list(ds.shape), "dtype": str(ds.dtype)} for p, ds in first.datasets.items()
        ]
        attrs = {k: _short(v) for k, v in f["data"].attrs.items()}
        rate = control_freq(f["data"].attrs)
        try:
            kin = first.kinematics()
        except ItmcdError as exc:  # dataset paths still work without a model
            model = {"error": str(exc)}
        else:
            model = {
                "from": first.model_from,
                "nq": kin.nq,
                "nv": kin.nv,
                "sites": [n for n in kin.names["site"] if n],
                "bodies": [n for n in kin.names["body"] if n],
                "joints": [
                    {"name": n, "type": joint_type(kin, j), "qpos": len(kin.joint_columns(j, "qpos")),
                     "qvel": len(kin.joint_columns(j, "qvel"))}
                    for j, n in enumerate(kin.names["joint"]) if n
                ],
            }
    return {
        "source": str(src),
        "kind": "hdf5",
        "demos": demos,
        "steps": int(sum(d["steps"] for d in demos)),
        "control_freq": rate,
        "attributes": attrs,
        "datasets_of": keys[0],
        "datasets": datasets,
        "model": model,
    }


def format_hdf5(info: dict, table) -> str:
    """The readable form of :func:`inspect_hdf5` (``table`` lays out columns)."""
    demos = info["demos"]
    lines = [
        f"source    {info['source']} (HDF5, {len(demos)} demo{'s' * (len(demos) != 1)}, {info['steps']} steps)",
        f"clock     {demos[0]['clock']}" + (f"; control_freq {info['control_freq']:g} Hz" if info["control_freq"]
                                             else ""),
        "",
    ]
    lines += table(["demo", "id (demo set)", "steps"], [[d["key"], d["id"], d["steps"]] for d in demos], {2})
    lines += ["", "attributes of group data:"]
    lines += [f"  {k}: {v}" for k, v in info["attributes"].items()]
    lines += ["", f"datasets of {info['datasets_of']} (mapping path /DATASET[i]):"]
    lines += table(["  dataset", "shape", "dtype"],
                   [[f"  {d['path']}", "(" + ", ".join(map(str, d["shape"])) + ")", d["dtype"]]
                    for d in info["datasets"]], set())
    m = info["model"]
    if "error" in m:
        lines += ["", f"MuJoCo model of {info['datasets_of']}: none usable, /mujoco/... paths will fail ({m['error']})"]
        return "\n".join(lines)
    lines += ["", f"MuJoCo model of {info['datasets_of']} (nq {m['nq']}, nv {m['nv']}; from {m['from']}):"]
    lines += ["  sites (a 3-vector; [i] picks a component):"] + [f"    /mujoco/site/{n}/pos" for n in m["sites"]]
    lines += ["  bodies:"] + [f"    /mujoco/body/{n}/pos" for n in m["bodies"]]
    lines += ["  joints (qpos, qvel):"]
    lines += table(["    joint", "type", "qpos", "qvel"],
                   [[f"    /mujoco/joint/{j['name']}/qpos", j["type"], j["qpos"], j["qvel"]] for j in m["joints"]],
                   {2, 3})
    return "\n".join(lines)
