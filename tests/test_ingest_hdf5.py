"""HDF5 sources (robosuite / robomimic demo.hdf5) on the shipped real demos in data/real: MuJoCo kinematics
against an independent chain of MJCF body transforms, the robomimic layout, both model_file forms, the clock,
inspect, and every kind of bad file or path (one error line, nothing written)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import itmcd, listing, one_error_line
from test_ingest_support import write_mapping

h5py = pytest.importorskip("h5py")
pytest.importorskip("mujoco")

from itmcd_cli.ingest.inspect import format_inspect, inspect_source  # noqa: E402
from itmcd_cli.ingest.mujoco_model import load_kinematics  # noqa: E402
from itmcd_cli.ingest.source import ingest  # noqa: E402
from itmcd_cli.io.demoset import read_demoset  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / "data" / "real"
LIFT, DOOR, HANDOVER = REAL / "lift.hdf5", REAL / "door.hdf5", REAL / "handover.hdf5"
GRIP = "/mujoco/site/gripper0_grip_site/pos"


# ---------------------------------------------------------------- an independent forward kinematics


def _vec(text: str | None, default) -> np.ndarray:
    return np.asarray([float(x) for x in text.split()] if text else default, dtype=float)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _frame(pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, pos
    return T


def chain_position(xml: str, kind: str, name: str, qpos_of: dict[str, float]) -> np.ndarray:
    """World position of a site or body: the product of the MJCF body transforms (pos, quat) from the world
    down to it, each body's hinge / slide joints applied about / along their axes through their positions."""
    root = ET.fromstring(xml)
    parent = {c: p for p in root.iter() for c in p}
    target = next(e for e in root.iter(kind) if e.get("name") == name)
    chain = []
    node = target if kind == "body" else parent[target]
    while node.tag == "body":
        chain.append(node)
        node = parent[node]
    T = np.eye(4)
    for body in reversed(chain):
        assert not {"euler", "axisangle", "xyaxes", "zaxis"} & set(body.attrib), body.attrib
        T = T @ _frame(_vec(body.get("pos"), [0, 0, 0]), _quat_to_matrix(_vec(body.get("quat"), [1, 0, 0, 0])))
        for j in body.findall("joint"):
            jtype = j.get("type", "hinge")
            assert jtype in ("hinge", "slide"), jtype
            axis, at = _vec(j.get("axis"), [0, 0, 1]), _vec(j.get("pos"), [0, 0, 0])
            q = qpos_of[j.get("name")] - float(j.get("ref", 0))
            if jtype == "hinge":
                R = _axis_angle(axis, q)
                T = T @ _frame(at - R @ at, R)
            else:
                T = T @ _frame(q * axis / np.linalg.norm(axis), np.eye(3))
    if kind == "site":
        T = T @ _frame(_vec(target.get("pos"), [0, 0, 0]), np.eye(3))
    return T[:3, 3]


def _qpos_by_joint(xml: str, qpos: np.ndarray) -> dict[str, float]:
    """Joint name -> its qpos (from a state row without its time), walking the joints in document order
    (hinge/slide 1 value, free 7, ball 4)."""
    out, adr = {}, 0
    for j in ET.fromstring(xml).iter():
        if j.tag == "freejoint" or (j.tag == "joint" and j.get("type") == "free"):
            adr += 7
        elif j.tag == "joint" and j.get("type") == "ball":
            adr += 4
        elif j.tag == "joint":
            out[j.get("name")] = float(qpos[adr])
            adr += 1
    return out


def _demo(path: Path, key: str) -> tuple[np.ndarray, str]:
    with h5py.File(path, "r") as f:
        g = f["data"][key]
        xml = g.attrs["model_file"]
        if not xml.lstrip().startswith("<"):
            xml = (path.parent / "models" / xml).read_text()
        return g["states"][()], xml


def _ingest_one(tmp_path, src, state, action=None, name="set") -> object:
    m = write_mapping(tmp_path / f"{name}.yaml", state=state, action=action)
    ingest([src], m, tmp_path / name, quiet=True)
    return read_demoset(tmp_path / name)


def _xyz(prefix: str, path: str) -> list[tuple[str, str]]:
    return [(f"{prefix}_{a}", f"{path}[{i}]") for i, a in enumerate("xyz")]


@pytest.mark.parametrize("src, key, name", [(LIFT, "demo_1", "lift"), (DOOR, "demo_1", "door"),
                                            (HANDOVER, "demo_4", "handover")])
def test_site_and_body_positions_match_the_chain_of_mjcf_transforms(tmp_path, src, key, name):
    states, xml = _demo(src, key)
    ds = _ingest_one(tmp_path, f"{src}#{key}",
                     _xyz("site", GRIP) + _xyz("hand", "/mujoco/body/robot0_right_hand/pos")
                     + _xyz("finger", "/mujoco/body/gripper0_leftfinger/pos"))
    d = ds.demos[0]
    assert d.id == f"{name}_{key}" and d.steps == states.shape[0]
    for k in range(0, d.steps, 7):
        q = _qpos_by_joint(xml, states[k, 1:])
        assert np.abs(d.states[k, 0:3] - chain_position(xml, "site", "gripper0_grip_site", q)).max() < 1e-9
        assert np.abs(d.states[k, 3:6] - chain_position(xml, "body", "robot0_right_hand", q)).max() < 1e-9
        assert np.abs(d.states[k, 6:9] - chain_position(xml, "body", "gripper0_leftfinger", q)).max() < 1e-9
    assert np.ptp(d.states[:, 2]) > 0.05  # the arm moves: the comparison is not of constants


def test_gripper_opening_and_object_position_are_the_stored_qpos(tmp_path):
    states, _xml = _demo(LIFT, "demo_2")
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[{"name": "grip", "difference": ["/mujoco/joint/gripper0_finger_joint1/qpos",
                                               "/mujoco/joint/gripper0_finger_joint2/qpos"]},
               *_xyz("cube", "/mujoco/body/cube_main/pos"),
               ("cube_qw", "/mujoco/joint/cube_joint0/qpos[3]"),
               ("f1_vel", "/mujoco/joint/gripper0_finger_joint1/qvel"),
               {"name": "d", "distance": [GRIP, "/mujoco/body/cube_main/pos"]}],
        action=[("grip_cmd", "/actions[6]")])
    ingest([f"{LIFT}#demo_2"], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    # Lift: qpos = 7 arm joints, 2 finger slides, the cube's free joint (x y z qw qx qy qz); qvel follows (nv 15)
    assert np.allclose(d.states[:, 0], states[:, 8] - states[:, 9], atol=1e-12, rtol=0)
    assert np.allclose(d.states[:, 1:4], states[:, 10:13], atol=1e-12, rtol=0)
    assert np.allclose(d.states[:, 4], states[:, 13], atol=1e-12, rtol=0)
    assert np.allclose(d.states[:, 5], states[:, 1 + 16 + 7], atol=1e-12, rtol=0)
    assert np.allclose(d.t, states[:, 0] - states[0, 0], atol=1e-9, rtol=0)
    assert np.allclose(d.actions[:, 0], h5py.File(LIFT)["data/demo_2/actions"][:, 6], atol=1e-12, rtol=0)
    grip = _ingest_one(tmp_path, f"{LIFT}#demo_2", _xyz("g", GRIP), name="g").demos[0].states
    assert np.allclose(d.states[:, 6], np.linalg.norm(grip - d.states[:, 1:4], axis=1), atol=1e-12, rtol=0)
    assert d.states[:, 6].min() < 0.03 < 0.15 < d.states[:, 6].max()  # the gripper reaches the cube


# ---------------------------------------------------------------- robomimic layout


def _robomimic_copy(dst: Path, *, with_states: bool) -> Path:
    """A robomimic-style file from lift demo_1 and demo_3 (as demo_0 and demo_1): obs/robot0_eef_pos and
    obs/object (cube pos, then its quaternion) computed with the product's kinematics, env_args with control_freq."""
    with h5py.File(LIFT, "r") as src, h5py.File(dst, "w") as out:
        data = out.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}})
        for new, old in (("demo_0", "demo_1"), ("demo_1", "demo_3")):
            g = src["data"][old]
            states = g["states"][()]
            kin = load_kinematics(g.attrs["model_file"])
            site, body = kin.positions(states[:, 1 : 1 + kin.nq], [kin.id("site", "gripper0_grip_site")],
                                       [kin.id("body", "cube_main")])
            d = data.create_group(new)
            d.create_dataset("actions", data=g["actions"][()])
            if with_states:
                d.create_dataset("states", data=states)
            d.create_dataset("obs/robot0_eef_pos", data=site[:, 0])
            d.create_dataset("obs/object", data=np.column_stack([body[:, 0], states[:, 13:17]]))
            d.create_dataset("rewards", data=np.zeros(states.shape[0]))
            d.attrs["num_samples"] = states.shape[0]
    return dst


@pytest.mark.parametrize("with_states", [True, False])
def test_robomimic_layout_ingests_to_the_raw_files_arrays(tmp_path, with_states):
    rm = _robomimic_copy(tmp_path / "lift_rm.hdf5", with_states=with_states)
    obs = write_mapping(
        tmp_path / "obs.yaml",
        state=[*_xyz("ee", "/obs/robot0_eef_pos"), *_xyz("cube", "/obs/object"),
               {"name": "d", "distance": ["/obs/robot0_eef_pos", [f"/obs/object[{i}]" for i in range(3)]]}],
        action=[(f"a{i}", f"/actions[{i}]") for i in range(7)])
    raw = write_mapping(
        tmp_path / "raw.yaml",
        state=[*_xyz("ee", GRIP), *_xyz("cube", "/mujoco/body/cube_main/pos"),
               {"name": "d", "distance": [GRIP, "/mujoco/body/cube_main/pos"]}],
        action=[(f"a{i}", f"/actions[{i}]") for i in range(7)])
    ingest([rm], obs, tmp_path / "rm", quiet=True)
    ingest([f"{LIFT}#demo_1", f"{LIFT}#demo_3"], raw, tmp_path / "raw", quiet=True)
    a, b = read_demoset(tmp_path / "rm"), read_demoset(tmp_path / "raw")
    assert [d.id for d in a.demos] == ["lift_rm_demo_0", "lift_rm_demo_1"]
    assert [d.id for d in b.demos] == ["lift_demo_1", "lift_demo_3"]
    for x, y in zip(a.demos, b.demos, strict=True):
        assert x.steps == y.steps and np.allclose(x.t, y.t, atol=1e-9, rtol=0)
        assert np.array_equal(x.states, y.states) and np.array_equal(x.actions, y.actions)
    assert a.demos[0].source["clock"] == ("states[:, 0]" if with_states else "step / control_freq (20 Hz)")
    text = format_inspect(inspect_source(rm))  # no model_file: the datasets are still listed
    assert "/obs/robot0_eef_pos  (482, 3)" in text and "lift_rm_demo_1" in text
    assert "none usable" in text and "no model_file attribute" in text


def test_demos_are_sorted_by_number_and_one_can_be_picked(tmp_path):
    f = tmp_path / "many.hdf5"
    with h5py.File(LIFT, "r") as src, h5py.File(f, "w") as out:
        out.create_group("data")
        for new, old in (("demo_10", "demo_1"), ("demo_2", "demo_2"), ("demo_9", "demo_3")):
            src.copy(src["data"][old], out["data"], name=new)
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/mujoco/joint/robot0_joint1/qpos")])
    ingest([f], m, tmp_path / "all", quiet=True)
    assert [d.id for d in read_demoset(tmp_path / "all").demos] == ["many_demo_2", "many_demo_9", "many_demo_10"]
    ingest([f"{f}#demo_9"], m, tmp_path / "one", quiet=True)
    ds = read_demoset(tmp_path / "one")
    assert [d.id for d in ds.demos] == ["many_demo_9"] and ds.demos[0].steps == 392
    assert ds.provenance["sources"] == [{"path": f"{f}#demo_9", "sha256": ds.demos[0].source["sha256"]}]


# ---------------------------------------------------------------- model_file forms, the shipped mappings


def test_both_model_file_forms_and_the_shipped_mappings(tmp_path):
    for name, n in (("lift", 3), ("door", 1), ("handover", 7)):
        r = itmcd("ingest", REAL / f"{name}.hdf5", "--mapping", REAL / f"{name}.mapping.yaml", "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr
        ds = read_demoset(tmp_path / name)
        assert len(ds.demos) == n and all(np.isfinite(d.states).all() for d in ds.demos)
        assert ds.rate_hz == 20.0 and all(np.allclose(np.diff(d.t), 0.05) for d in ds.demos)
    door = read_demoset(tmp_path / "door").demos[0]
    hinge = door.states[:, list(read_demoset(tmp_path / "door").state_names).index("hinge")]
    assert hinge[0] < 0.01 and hinge.max() > 0.3  # the door is opened


def test_vectors_written_as_lists_are_read(tmp_path):
    """1.0.1 files write some vectors as pos="[0, 0, 0.005]": the same model either way."""
    shutil.copy(DOOR, tmp_path / "door.hdf5")
    (tmp_path / "models").mkdir()
    text = (REAL / "models" / "model_1.xml").read_text()
    listed, n = re.subn(r'(<body[^>]*?) pos="([-\d.e]+) ([-\d.e]+) ([-\d.e]+)"', r'\1 pos="[\2, \3, \4]"', text)
    assert n > 5
    (tmp_path / "models" / "model_1.xml").write_text(listed)
    state = _xyz("ee", GRIP) + _xyz("h", "/mujoco/site/door_handle/pos")
    a = _ingest_one(tmp_path, tmp_path / "door.hdf5", state, name="listed").demos[0].states
    b = _ingest_one(tmp_path, DOOR, state, name="orig").demos[0].states
    assert np.array_equal(a, b)


# ---------------------------------------------------------------- inspect


def test_inspect_names_demos_datasets_sites_bodies_joints():
    info = inspect_source(HANDOVER)
    assert [d["key"] for d in info["demos"]] == [f"demo_{i}" for i in range(7)]
    assert info["steps"] == 2775 and info["control_freq"] == 20
    text = format_inspect(info)
    for needle in ("handover_demo_6", "/actions  ", "(641, 14)", "/mujoco/site/gripper1_grip_site/pos",
                   "/mujoco/body/hammer_root/pos", "/mujoco/joint/gripper1_finger_joint2/qpos",
                   "/mujoco/joint/hammer_joint0/qpos", "free", "env: TwoArmHandover"):
        assert needle in text, needle
    r = itmcd("inspect", f"{DOOR}#demo_1")
    assert r.returncode == 0, r.stderr
    assert "door_demo_1" in r.stdout and "/mujoco/site/door_handle/pos" in r.stdout
    assert "/mujoco/joint/door_hinge/qpos" in r.stdout and "from models/model_1.xml" in r.stdout
    assert "/mujoco/body/latch/pos" in r.stdout and "/states  " in r.stdout


# ---------------------------------------------------------------- errors: one line, exit 2, nothing written


def _refused(tmp_path, src, mapping, *needles):
    before = listing(tmp_path)
    r = itmcd("ingest", src, "--mapping", mapping, "--out", tmp_path / "out")
    one_error_line(r, *needles)
    assert listing(tmp_path) == before


def _grip_mapping(tmp_path, extra=()):
    return write_mapping(tmp_path / "m.yaml", state=[*_xyz("ee", GRIP), *extra])


def test_missing_model_file(tmp_path):
    shutil.copy(DOOR, tmp_path / "door.hdf5")
    _refused(tmp_path, tmp_path / "door.hdf5", _grip_mapping(tmp_path), "door.hdf5#demo_1",
             f"model file {tmp_path / 'models' / 'model_1.xml'} not found")


@pytest.mark.parametrize("text, needle", [
    ("<mujoco><worldbody><body><joint type='spiral'/></body></worldbody></mujoco>", "MuJoCo cannot load the model"),
    ("<mujoco><worldbody>", "not MJCF XML"),
])
def test_model_that_does_not_load(tmp_path, text, needle):
    shutil.copy(DOOR, tmp_path / "door.hdf5")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "model_1.xml").write_text(text)
    _refused(tmp_path, tmp_path / "door.hdf5", _grip_mapping(tmp_path), "model_1.xml", needle)


@pytest.mark.parametrize("path, needles", [
    ("/mujoco/site/gripper0_grip_sit/pos[0]", ("$.state[3].path", "no site 'gripper0_grip_sit'", "gripper0_grip_site")),
    ("/mujoco/body/cube/pos[2]", ("no body 'cube'", "nearest: cube_main")),
    ("/mujoco/joint/gripper0_finger_joint3/qpos", ("no joint", "gripper0_finger_joint1", "gripper0_finger_joint2")),
    ("/obs/robot0_eef_pos[0]", ("no dataset /obs/robot0_eef_pos", "nearest:")),
    ("/actions[7]", ("index [7] is out of range", "7 columns")),
    ("/actions", ("pick one with [i]",)),
    ("/mujoco/site/gripper0_grip_site/pos", ("3-vector",)),
    ("/mujoco/joint/cube_joint0/qpos", ("free joint with 7 qpos values",)),
    ("/mujoco/geom/x/pos[0]", ("cannot parse",)),
])
def test_names_and_paths_that_do_not_exist(tmp_path, path, needles):
    _refused(tmp_path, LIFT, _grip_mapping(tmp_path, [("bad", path)]), *needles)


def test_state_width_that_is_not_1_nq_nv(tmp_path):
    f = tmp_path / "narrow.hdf5"
    with h5py.File(LIFT, "r") as src, h5py.File(f, "w") as out:
        g = out.create_group("data").create_group("demo_1")
        g.attrs["model_file"] = src["data/demo_1"].attrs["model_file"]
        g.create_dataset("states", data=src["data/demo_1/states"][:, :-1])
    _refused(tmp_path, f, _grip_mapping(tmp_path), "narrow.hdf5#demo_1", "states has width 31",
             "nq = 16, nv = 15", "1 + nq + nv = 32")


def test_demo_that_does_not_exist(tmp_path):
    _refused(tmp_path, f"{LIFT}#demo_4", _grip_mapping(tmp_path), "no demo 'demo_4'", "demo_1 .. demo_3")
    _refused(tmp_path, f"{LIFT}#demo_4", _grip_mapping(tmp_path), "lift.hdf5#demo_4")


def test_labels_and_files_that_are_not_demo_files(tmp_path):
    m = write_mapping(tmp_path / "l.yaml", state=[("x", "/actions[0]")], labels="/step")
    _refused(tmp_path, LIFT, m, "$.labels.path", "no step labels")
    (tmp_path / "junk.hdf5").write_text("not hdf5")
    _refused(tmp_path, tmp_path / "junk.hdf5", _grip_mapping(tmp_path), "cannot read as HDF5")
    with h5py.File(tmp_path / "empty.h5", "w") as out:
        out.create_group("other")
    _refused(tmp_path, tmp_path / "empty.h5", _grip_mapping(tmp_path), "no group 'data'")


def test_without_the_extra_the_line_says_how_to_install(tmp_path):
    m = _grip_mapping(tmp_path)
    before = listing(tmp_path)
    argv = ["itmcd", "ingest", str(LIFT), "--mapping", str(m), "--out", str(tmp_path / "o")]
    code = f"import sys; sys.modules['h5py'] = None; from itmcd_cli.cli import main; sys.argv = {argv!r}; main()"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    one_error_line(r, "lift.hdf5", "pip install 'itmcd[hdf5]'")
    assert listing(tmp_path) == before


def test_a_clock_or_rows_that_do_not_fit(tmp_path):
    f = tmp_path / "bare.hdf5"
    with h5py.File(LIFT, "r") as src, h5py.File(f, "w") as out:
        g = out.create_group("data").create_group("demo_1")
        g.create_dataset("actions", data=src["data/demo_1/actions"][()])
        g.create_dataset("obs/short", data=np.zeros((10, 3)))
    m = write_mapping(tmp_path / "a.yaml", state=[("a0", "/actions[0]")])
    _refused(tmp_path, f, m, "bare.hdf5#demo_1", "no states dataset", "env_kwargs.control_freq")
    with h5py.File(f, "a") as out:  # robosuite's env_info names the rate too
        out["data"].attrs["env_info"] = json.dumps({"env_name": "Lift", "control_freq": 10})
    ingest([f], m, tmp_path / "ok", quiet=True)
    d = read_demoset(tmp_path / "ok").demos[0]
    assert d.source["clock"] == "step / control_freq (10 Hz)" and d.steps == 2 * 482 - 1  # 10 Hz steps on 20 Hz
    short = write_mapping(tmp_path / "s.yaml", state=[("a0", "/actions[0]"), ("s", "/obs/short[1]")])
    _refused(tmp_path, f, short, "$.state[1].path", "has 10 rows; the demo has 482 steps")
