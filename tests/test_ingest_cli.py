"""`itmcd inspect` / `itmcd ingest` through the real command line: output, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_ingest_support import CORPUS, T0, header, write_mapping, write_ros2

ITMCD = [sys.executable, "-m", "itmcd_cli"]


def run(*args, cwd=None):
    return subprocess.run([*ITMCD, *map(str, args)], capture_output=True, text=True, cwd=cwd)


@pytest.fixture
def rec(tmp_path) -> Path:
    msgs = []
    for i in range(100):
        t = T0 + i * 10_000_000
        msgs.append(
            (
                "/gripper/pose",
                "geometry_msgs/msg/PoseStamped",
                {"header": header(t), "pose": {"position": {"x": 0.01 * i}}},
                t,
            )
        )
        msgs.append(
            (
                "/joint_states",
                "sensor_msgs/msg/JointState",
                {"header": header(t), "name": ["j2", "j1"], "position": [1.0, 2.0]},
                t,
            )
        )
    msgs.append(("/task/step", "std_msgs/msg/String", {"data": "reach"}, T0))
    return write_ros2(tmp_path / "red_000.mcap", sorted(msgs, key=lambda m: m[3]))


def test_inspect_table_and_json(rec):
    r = run("inspect", rec)
    assert r.returncode == 0, r.stderr
    assert "/gripper/pose  geometry_msgs/msg/PoseStamped" in r.stdout
    assert '/joint_states.position[name=="j1"]' in r.stdout and "100.00" in r.stdout
    r = run("inspect", rec, "--json")
    info = json.loads(r.stdout)
    assert info["profile"] == "ros2" and info["messages"] == 201
    ch = {c["topic"]: c for c in info["channels"]}
    assert ch["/gripper/pose"]["messages"] == 100 and ch["/gripper/pose"]["rate_hz"] == pytest.approx(100.0)
    assert {"path": "/gripper/pose.pose.position.x", "type": "float"} in ch["/gripper/pose"]["fields"]


def test_inspect_corpus_damaged_and_bad():
    r = run("inspect", CORPUS / "malformed" / "talker__trunc_50pct.mcap")
    assert r.returncode == 0 and "damaged" in r.stdout
    r = run("inspect", CORPUS / "rosbag2" / "wrong_rmw_test")
    assert r.returncode == 0 and "unknown message encoding 'wrong_format'" in r.stdout
    for name in ("talker__bad_leading_magic.mcap", "controlled_data_0__zeroed_16B_at_third.mcap"):
        r = run("inspect", CORPUS / "malformed" / name)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("itmcd: error: ")


def test_ingest_ok(tmp_path, rec):
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("x", "/gripper/pose.pose.position.x")],
        action=[("q1", '/joint_states.position[name=="j1"]')],
        labels="/task/step.data",
    )
    r = run("ingest", rec, "--mapping", m, "--out", tmp_path / "set")
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout and (tmp_path / "set" / "manifest.yaml").is_file()
    assert (tmp_path / "set" / "red_000.npz").is_file() and r.stderr == ""


def _bad_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("format: itmcd.mapping/1\nclock: {rate_hz: 20\n")
    return p


def _no_state(tmp_path):
    p = tmp_path / "nostate.yaml"
    p.write_text("format: itmcd.mapping/1\nclock: {rate_hz: 20}\nstate: []\n")
    return p


def _typo_key(tmp_path):
    p = tmp_path / "typo.yaml"
    p.write_text("format: itmcd.mapping/1\nclock: {rate: 20}\nstate: [{name: x, path: /a.b}]\n")
    return p


def _bad_rate(tmp_path):
    p = tmp_path / "rate.yaml"
    p.write_text("format: itmcd.mapping/1\nclock: {rate_hz: -1}\nstate: [{name: x, path: /a.b}]\n")
    return p


@pytest.mark.parametrize(
    "case, pattern",
    [
        ("missing source", r"nope\.mcap: source not found"),
        ("missing mapping", r"missing\.yaml: file not found"),
        ("bad yaml", r"bad\.yaml: not valid YAML"),
        ("no state", r"nostate\.yaml: \$\.state: "),
        ("bad rate", r"rate\.yaml: \$\.clock\.rate_hz: "),
        ("typo key", r"typo\.yaml: \$\.clock\.rate: unknown key 'rate' \(did you mean 'rate_hz'\?\)"),
        (
            "unknown field",
            r"m\.yaml: \$\.state\[0\]\.path: .*no field 'positon'.*nearest: /gripper/pose\.pose\.position\.x",
        ),
        ("unknown topic", r"m\.yaml: \$\.state\[0\]\.path: no topic .*nearest topics: /gripper/pose"),
        ("not numeric", r"m\.yaml: \$\.state\[0\]\.path: /task/step\.data is a string, not a number"),
        ("not mcap", r"red_000\.mcap: not an MCAP file"),
    ],
)
def test_ingest_bad_inputs_exit_2_one_line_nothing_written(tmp_path, rec, case, pattern):
    src, mapping = rec, None
    paths = {
        "unknown field": "/gripper/pose.pose.positon.x",
        "unknown topic": "/gripper/pos.pose.position.x",
        "not numeric": "/task/step.data",
    }
    if case == "missing source":
        src = tmp_path / "nope.mcap"
    elif case == "missing mapping":
        mapping = tmp_path / "missing.yaml"
    elif case == "bad yaml":
        mapping = _bad_yaml(tmp_path)
    elif case == "no state":
        mapping = _no_state(tmp_path)
    elif case == "bad rate":
        mapping = _bad_rate(tmp_path)
    elif case == "typo key":
        mapping = _typo_key(tmp_path)
    elif case == "not mcap":
        src.write_bytes(b"PAR1" + b"\0" * 100)
    if mapping is None:
        mapping = write_mapping(
            tmp_path / "m.yaml", state=[("x", paths.get(case, "/gripper/pose.pose.position.x"))]
        )
    out = tmp_path / "set"
    r = run("ingest", src, "--mapping", mapping, "--out", out)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("itmcd: error: "), r.stderr
    import re

    assert re.search(pattern, r.stderr), r.stderr
    assert not out.exists() and not list(tmp_path.glob(".set.*"))
