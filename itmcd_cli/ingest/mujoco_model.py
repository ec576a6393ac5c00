"""MuJoCo models of recorded demos: load the stored MJCF, compute site/body positions with MuJoCo.

robosuite stores each demo's model as MJCF (the XML text itself, or a file name under ``models/``
beside the HDF5 file). The XML names meshes and textures by absolute paths on the recording
machine; kinematics needs none of them, so :func:`clean_mjcf` drops every file-backed ``mesh``,
``hfield`` and ``skin`` asset and every texture (built-in ones too: generating them is most of the
compile time), turns mesh geoms into tiny spheres (a geom still gives its body some mass) and
removes material references to the textures. Old files write vectors as
``pos="[0, 0, 0.005]"``; they are rewritten as ``"0 0 0.005"``.

Positions come from ``mujoco.mj_kinematics`` (the library's forward kinematics); a joint's
``qpos``/``qvel`` are read straight from the stored state through ``jnt_qposadr``/``jnt_dofadr``.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

INSTALL_HINT = "pip install 'itmcd[hdf5]'"
_FILE_ASSETS = ("mesh", "texture", "hfield", "skin")
_LIST_VALUE = re.compile(r"^\s*\[(.*)\]\s*$", re.S)
KINDS = ("site", "body", "joint")


class ModelError(ValueError):
    """The MJCF does not parse or MuJoCo refuses it."""


def import_mujoco():
    """The ``mujoco`` module, or ImportError with the install hint."""
    try:
        import mujoco
    except ImportError:
        raise ImportError(f"MuJoCo kinematics needs the mujoco package: {INSTALL_HINT}") from None
    return mujoco


def clean_mjcf(xml: str) -> str:
    """The MJCF without file-backed assets (see the module docstring), vectors in MuJoCo's form."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise ModelError(f"not MJCF XML ({exc})") from None
    dropped_textures: set[str] = set()
    for asset in root.iter("asset"):
        for el in list(asset):
            # textures go even when built in: generating them is most of the compile time
            if el.tag == "texture" or (el.tag in _FILE_ASSETS and el.get("file") is not None):
                if el.tag == "texture" and el.get("name"):
                    dropped_textures.add(el.get("name"))
                asset.remove(el)
    lists = "[" in xml
    for el in root.iter():
        if lists:
            for key, value in list(el.attrib.items()):
                m = _LIST_VALUE.match(value)
                if m:
                    el.set(key, " ".join(m.group(1).replace(",", " ").split()))
        if el.tag == "material" and el.get("texture") in dropped_textures:
            del el.attrib["texture"]
        if el.tag == "geom" and (el.get("mesh") is not None or el.get("type") == "mesh"):
            el.attrib.pop("mesh", None)
            el.set("type", "sphere")
            el.set("size", "0.001")
    return ET.tostring(root, encoding="unicode")


@dataclass
class Kinematics:
    """A compiled model and what a mapping can name in it."""

    model: object  # mujoco.MjModel
    names: dict[str, list[str]]  # site / body / joint -> names in id order

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    def id(self, kind: str, name: str) -> int:
        """The id of a named site, body or joint; KeyError if there is none."""
        return self.names[kind].index(name)

    def joint_columns(self, joint: int, what: str) -> list[int]:
        """Columns of ``[time, qpos, qvel]`` state rows holding joint ``joint``'s ``qpos`` or ``qvel``
        (a free joint has 7 qpos and 6 qvel, a ball joint 4 and 3, hinge and slide joints 1)."""
        jtype = joint_type(self, joint)
        if what == "qpos":
            start, size = int(self.model.jnt_qposadr[joint]), {"free": 7, "ball": 4}.get(jtype, 1)
            return [1 + start + i for i in range(size)]
        start, size = int(self.model.jnt_dofadr[joint]), {"free": 6, "ball": 3}.get(jtype, 1)
        return [1 + self.nq + start + i for i in range(size)]

    def positions(self, qpos: np.ndarray, sites: list[int], bodies: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(T, len(sites), 3)`` and ``(T, len(bodies), 3)`` for each row of ``qpos (T, nq)``."""
        mujoco = import_mujoco()
        m = self.model
        d = mujoco.MjData(m)
        T = qpos.shape[0]
        # whole-array copies through views fetched once are cheaper per step than picking rows
        site_all = np.empty((T, m.nsite, 3)) if sites else None
        body_all = np.empty((T, m.nbody, 3)) if bodies else None
        kin, q, sx, bx = mujoco.mj_kinematics, d.qpos, d.site_xpos, d.xpos
        for k in range(T):
            q[:] = qpos[k]
            kin(m, d)
            if site_all is not None:
                site_all[k] = sx
            if body_all is not None:
                body_all[k] = bx
        site_out = site_all[:, sites] if site_all is not None else np.empty((T, 0, 3))
        body_out = body_all[:, bodies] if body_all is not None else np.empty((T, 0, 3))
        return site_out, body_out


def load_kinematics(xml: str) -> Kinematics:
    """Compile stored MJCF text (cleaned first); ModelError with MuJoCo's message if it does not load."""
    mujoco = import_mujoco()
    text = clean_mjcf(xml)
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:
        msg = " ".join(str(exc).split())
        raise ModelError(f"MuJoCo cannot load the model: {msg[:300]}") from None
    obj = {"site": mujoco.mjtObj.mjOBJ_SITE, "body": mujoco.mjtObj.mjOBJ_BODY, "joint": mujoco.mjtObj.mjOBJ_JOINT}
    count = {"site": model.nsite, "body": model.nbody, "joint": model.njnt}
    names = {
        kind: [mujoco.mj_id2name(model, obj[kind], i) or "" for i in range(count[kind])] for kind in KINDS
    }
    return Kinematics(model, names)


JOINT_TYPES = {0: "free", 1: "ball", 2: "slide", 3: "hinge"}


def joint_type(kin: Kinematics, joint: int) -> str:
    return JOINT_TYPES.get(int(kin.model.jnt_type[joint]), "?")
