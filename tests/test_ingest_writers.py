"""Round trips from files written by other writers: known signals in, resampled values out."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from test_ingest_support import T0, header, stamp, write_mapping, write_ros2

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.source import ingest
from itmcd_cli.io.demoset import read_demoset

MS = 1_000_000


def j1(t):
    return np.sin(2 * np.pi * 0.5 * t)


def _ros2_recording(path, label_times=((0.3, "reach"), (1.05, "grasp"), (2.0, "lift"))):
    msgs = []
    for i in range(300):  # JointState at 100 Hz, joint order changes, sometimes an extra joint
        t = T0 + i * 10 * MS
        ts = i * 0.01
        vals = {"j1": float(j1(ts)), "j2": 2 * ts + 1, "j3": -1.0}
        names = [["j1", "j2"], ["j2", "j1"], ["j3", "j2", "j1"]][i % 3]
        msgs.append(
            (
                "/joint_states",
                "sensor_msgs/msg/JointState",
                {
                    "header": header(t),
                    "name": names,
                    "position": [vals[n] for n in names],
                    "velocity": [],
                    "effort": [],
                },
                t,
            )
        )
    for i in range(150):  # PoseStamped at 50 Hz, x = t^2
        t = T0 + i * 20 * MS
        ts = i * 0.02
        msgs.append(
            (
                "/gripper/pose",
                "geometry_msgs/msg/PoseStamped",
                {
                    "header": header(t),
                    "pose": {"position": {"x": ts * ts, "y": 0.5, "z": 0.0}, "orientation": {"w": 1.0}},
                },
                t,
            )
        )
    for i in range(15):  # Float64 at 5 Hz, alternating 0/1
        t = T0 + i * 200 * MS
        msgs.append(("/gripper/cmd", "std_msgs/msg/Float64", {"data": float(i % 2)}, t))
    for ts, name in label_times:
        msgs.append(("/task/step", "std_msgs/msg/String", {"data": name}, T0 + round(ts * 1e9)))
    msgs.sort(key=lambda m: m[3])
    return write_ros2(path, msgs)


@pytest.mark.parametrize("rate", [10.0, 20.0, 50.0])
def test_ros2_writer_round_trip(tmp_path, rate):
    rec = _ros2_recording(tmp_path / "demo_a.mcap")
    mapping = write_mapping(
        tmp_path / "m.yaml",
        state=[
            ("q1", '/joint_states.position[name=="j1"]'),
            ("q2", '/joint_states.position[name=="j2"]'),
            ("x", "/gripper/pose.pose.position.x"),
        ],
        action=[("k", "/gripper/cmd.data", "hold")],
        labels="/task/step.data",
        rate_hz=rate,
    )
    res = ingest([rec], mapping, tmp_path / "set", quiet=True)
    ds = read_demoset(tmp_path / "set")
    d = ds.demos[0]
    assert d.id == "demo_a" and ds.state_names == ("q1", "q2", "x") and ds.action_names == ("k",)
    assert ds.rate_hz == rate
    # shared range: all start at 0; ends 2.99 (joints), 2.98 (pose), 2.8 (cmd) -> 0 .. 2.8 s
    n = int(np.floor(2.8 * rate + 1e-9)) + 1
    assert d.steps == n
    assert np.allclose(d.t, np.arange(n) / rate)
    t = d.t
    # linear interpolation of a sampled sine (h = 10 ms): error <= h^2/8 * max|f''| = 1.3e-4
    assert np.max(np.abs(d.states[:, 0] - j1(t))) < 1.5e-4
    assert np.allclose(d.states[:, 1], 2 * t + 1, atol=1e-9)  # linear signal: exact
    assert np.max(np.abs(d.states[:, 2] - t**2)) <= 0.02**2 / 8 * 2 + 1e-9
    # hold: the value of the last command at or before t, never the next one
    expected_k = (np.floor(np.round(t * 1e9) / 200e6 + 1e-9) % 2).astype(float)
    assert np.array_equal(d.actions[:, 0], expected_k)
    # labels: -1 before 0.3 s, then reach, grasp from 1.05 s, lift from 2.0 s
    assert ds.label_names == ("reach", "grasp", "lift")
    want = np.where(t < 0.3 - 1e-9, -1, np.where(t < 1.05 - 1e-9, 0, np.where(t < 2.0 - 1e-9, 1, 2)))
    assert np.array_equal(d.labels, want)
    src = d.source
    assert src["topics"]["/joint_states"]["messages"] == 300 and src["topics"]["/task/step"]["messages"] == 3
    assert ds.provenance["mapping"]["sha256"] and src["sha256"] and not res.warnings


def test_hold_never_looks_ahead(tmp_path):
    # a command that jumps 1 ms before a grid point must not show at that grid point
    msgs = [("/a", "std_msgs/msg/Float64", {"data": float(i)}, T0 + i * 10 * MS) for i in range(101)]
    msgs += [
        ("/cmd", "std_msgs/msg/Float64", {"data": 0.0}, T0),
        ("/cmd", "std_msgs/msg/Float64", {"data": 5.0}, T0 + 501 * MS),
        ("/cmd", "std_msgs/msg/Float64", {"data": 7.0}, T0 + 1000 * MS),
    ]
    rec = write_ros2(tmp_path / "r.mcap", sorted(msgs, key=lambda m: m[3]))
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("a", "/a.data"), ("c", "/cmd.data", "hold")],
        action=[("cl", "/cmd.data")],
        rate_hz=10.0,
        max_gap_s=0.6,
    )
    ingest([rec], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert np.array_equal(d.states[:, 1], [0, 0, 0, 0, 0, 0, 5, 5, 5, 5, 7])  # 0.5 s still 0: jump at 0.501
    assert d.actions[5, 0] == pytest.approx(5.0 * 0.5 / 0.501)  # linear (the default) does interpolate
    assert d.actions[6, 0] == pytest.approx(5.0 + (7.0 - 5.0) * (0.6 - 0.501) / 0.499)


def test_header_time_vs_log_time(tmp_path):
    # /late is logged 200 ms after its header stamp; both carry x = 3 * header time
    msgs = []
    for i in range(100):
        th = T0 + i * 10 * MS
        for topic, delay in (("/early", 0), ("/late", 200 * MS)):
            msgs.append(
                (
                    topic,
                    "geometry_msgs/msg/PoseStamped",
                    {
                        "header": {"stamp": stamp(th), "frame_id": ""},
                        "pose": {"position": {"x": 3 * i * 0.01}},
                    },
                    th + delay,
                )
            )
    msgs.append(("/step", "std_msgs/msg/String", {"data": "go"}, T0))
    rec = write_ros2(tmp_path / "r.mcap", sorted(msgs, key=lambda m: m[3]))
    common = dict(
        state=[("a", "/early.pose.position.x"), ("b", "/late.pose.position.x")], labels="/step.data"
    )
    write_mapping(tmp_path / "h.yaml", **common, time="header")
    write_mapping(tmp_path / "l.yaml", **common, time="log")
    ingest([rec], tmp_path / "h.yaml", tmp_path / "h", quiet=True)
    ingest([rec], tmp_path / "l.yaml", tmp_path / "l", quiet=True)
    h = read_demoset(tmp_path / "h").demos[0]
    lg = read_demoset(tmp_path / "l").demos[0]
    assert np.allclose(h.states[:, 0], h.states[:, 1], atol=1e-9)  # header time aligns them
    assert np.allclose(h.states[:, 0], 3 * h.t, atol=1e-9)
    assert np.allclose(lg.states[:, 0] - lg.states[:, 1], 0.6, atol=1e-9)  # log time: /late lags 0.6
    assert h.source["topics"]["/early"]["time_source"] == "header"
    assert h.source["topics"]["/step"]["time_source"] == "log (no header)"
    # a mapped state topic without a header under time: header is an error naming the entry
    write_mapping(
        tmp_path / "bad.yaml", state=[("a", "/early.pose.position.x"), ("s", "/step.data")], time="header"
    )
    with pytest.raises(ItmcdError, match=r"state\[1\]"):
        ingest([rec], tmp_path / "bad.yaml", tmp_path / "bad", quiet=True)
    assert not (tmp_path / "bad").exists()


def _json_recording(path, with_schema: bool):
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test-json")
        sid = 0
        if with_schema:
            schema = {
                "type": "object",
                "properties": {"timestamp": {"type": "object"}, "x": {"type": "number"}},
            }
            sid = w.register_schema("Point", "jsonschema", json.dumps(schema).encode())
        pc = w.register_channel("/point", "json", sid)
        jc = w.register_channel("/joints", "json", 0)
        for i in range(50):
            t = T0 + i * 20 * MS
            ts = i * 0.02
            msg = {"timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "x": math.cos(ts), "tag": "p"}
            w.add_message(pc, log_time=t + 5 * MS, publish_time=t, data=json.dumps(msg).encode())
            names = ["j1", "j2"] if i % 2 else ["j2", "j1"]
            val = {"j1": ts, "j2": -ts}
            w.add_message(
                jc,
                log_time=t,
                publish_time=t,
                data=json.dumps({"name": names, "position": [val[n] for n in names]}).encode(),
            )
        w.finish()
    return path


@pytest.mark.parametrize("with_schema", [True, False])
def test_mcap_json_writer(tmp_path, with_schema):
    rec = _json_recording(tmp_path / "j.mcap", with_schema)
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("x", "/point.x"), ("q1", '/joints.position[name=="j1"]')],
        action=[("q2", '/joints.position[name=="j2"]')],
    )
    ingest([rec], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    t_abs = (d.source["range"]["start_ns"] - T0) / 1e9 + d.t
    assert np.allclose(d.states[:, 1], t_abs, atol=1e-9)
    assert np.allclose(d.actions[:, 0], -t_abs, atol=1e-9)
    # log time of /point is 5 ms after its timestamp
    assert np.max(np.abs(d.states[:, 0] - np.cos(t_abs - 0.005))) < 1e-4
    # header time: the Foxglove-style `timestamp` {sec, nsec}
    m = write_mapping(tmp_path / "h.yaml", state=[("x", "/point.x")], time="header")
    ingest([rec], m, tmp_path / "hset", quiet=True)
    d = read_demoset(tmp_path / "hset").demos[0]
    assert d.source["range"]["start_ns"] == T0
    assert np.max(np.abs(d.states[:, 0] - np.cos(d.t))) < 1e-4


def test_protobuf_foxglove_schemas(tmp_path):
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap_protobuf.writer import Writer

    rec = tmp_path / "pb.mcap"
    with open(rec, "wb") as f:
        w = Writer(f)
        for i in range(60):
            t = T0 + i * 25 * MS
            p = PoseInFrame(frame_id="world")
            p.timestamp.seconds, p.timestamp.nanos = t // 10**9, t % 10**9
            p.pose.position.x = 0.1 * i
            p.pose.orientation.w = 1.0
            w.write_message("/pose", p, log_time=t + 3 * MS, publish_time=t)
            js = JointStates()
            js.timestamp.seconds, js.timestamp.nanos = t // 10**9, t % 10**9
            for name in ["a", "b"] if i % 2 else ["b", "a"]:
                j = js.joints.add()
                j.name, j.position = name, (i if name == "a" else -i)
            w.write_message("/joints", js, log_time=t, publish_time=t)
        w.finish()
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("x", "/pose.pose.position.x"), ("a", '/joints.joints[name=="a"].position')],
        action=[("b", '/joints.joints[:]{name=="b"}.position')],
        time="header",
        rate_hz=40.0,
    )
    ingest([rec], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    i = d.t / 0.025
    assert np.allclose(d.states[:, 0], 0.1 * i, atol=1e-9)
    assert np.allclose(d.states[:, 1], i, atol=1e-9)
    assert np.allclose(d.actions[:, 0], -i, atol=1e-9)
    assert d.source["topics"]["/pose"]["time_source"] == "header"


def _rosbags_bag(path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Float64 = ts.types["std_msgs/msg/Float64"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cj = w.add_connection("/joint_states", JointState.__msgtype__, typestore=ts)
        cf = w.add_connection("/effort", Float64.__msgtype__, typestore=ts)
        for i in range(80):
            t = T0 + i * 12_500_000
            names = ["elbow", "shoulder"] if i % 2 else ["shoulder", "elbow"]
            val = {"shoulder": 0.01 * i, "elbow": 1.0 - 0.02 * i}
            msg = JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=""),
                name=names,
                position=np.array([val[n] for n in names]),
                velocity=np.array([]),
                effort=np.array([]),
            )
            w.write(cj, t, ts.serialize_cdr(msg, JointState.__msgtype__))
            w.write(cf, t, ts.serialize_cdr(Float64(data=float(i * i)), Float64.__msgtype__))
    return path


def test_rosbags_rosbag2_writer(tmp_path):
    bag = _rosbags_bag(tmp_path / "bag_one")
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[
            ("sh", '/joint_states.position[name=="shoulder"]'),
            ("el", '/joint_states.position[name=="elbow"]'),
        ],
        action=[("f", "/effort.data")],
        rate_hz=10.0,
    )
    ingest([bag], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    i = d.t / 0.0125
    assert d.id == "bag_one" and d.source["kind"] == "rosbag2"
    assert np.allclose(d.states[:, 0], 0.01 * i) and np.allclose(d.states[:, 1], 1.0 - 0.02 * i)
    assert np.allclose(d.actions[:, 0], i * i)  # grid points land on samples: exact
    # the same bag without metadata.yaml: its .mcap files are read in name order
    bare = tmp_path / "bag_two"
    shutil.copytree(bag, bare)
    (bare / "metadata.yaml").unlink()
    ingest([bare], m, tmp_path / "set2", quiet=True)
    d2 = read_demoset(tmp_path / "set2").demos[0]
    assert np.array_equal(d.states, d2.states) and np.array_equal(d.actions, d2.actions)


def test_label_names_first_seen_across_sources(tmp_path):
    recs = []
    for name, labels in (("s1", ((0.0, "b"), (0.5, "a"))), ("s2", ((0.0, "a"), (0.4, "c"), (0.8, "b")))):
        msgs = [("/x", "std_msgs/msg/Float64", {"data": 0.01 * i}, T0 + i * 10 * MS) for i in range(100)]
        msgs += [("/step", "std_msgs/msg/String", {"data": s}, T0 + round(t * 1e9)) for t, s in labels]
        recs.append(write_ros2(tmp_path / f"{name}.mcap", sorted(msgs, key=lambda m: m[3])))
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/x.data")], labels="/step.data", rate_hz=10.0)
    ingest(recs, m, tmp_path / "set", quiet=True)
    ds = read_demoset(tmp_path / "set")
    assert ds.label_names == ("b", "a", "c")
    assert list(ds.demos[0].labels) == [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    assert list(ds.demos[1].labels) == [1, 1, 1, 1, 2, 2, 2, 2, 0, 0]


def test_duplicate_and_unsorted_stamps(tmp_path):
    # equal stamps keep the last message; out-of-order log times are sorted
    msgs = [("/x", "std_msgs/msg/Float64", {"data": float(i)}, T0 + i * 100 * MS) for i in range(11)]
    msgs.insert(5, ("/x", "std_msgs/msg/Float64", {"data": 99.0}, T0 + 300 * MS))  # dup of i=3, written later
    msgs[1], msgs[2] = msgs[2], msgs[1]
    rec = write_ros2(tmp_path / "r.mcap", msgs, chunk_size=64)
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/x.data", "hold")], rate_hz=10.0)
    ingest([rec], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert list(d.states[:, 0]) == [0, 1, 2, 99, 4, 5, 6, 7, 8, 9, 10]
    assert d.source["duplicate_stamps_dropped"] == {"/x": 1}


def test_gap_is_an_error_naming_topic_and_time(tmp_path):
    msgs = [
        ("/x", "std_msgs/msg/Float64", {"data": 0.0}, T0 + i * 10 * MS)
        for i in range(100)
        if not 40 <= i < 95
    ]
    rec = write_ros2(tmp_path / "r.mcap", msgs)
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/x.data")])
    with pytest.raises(ItmcdError, match=r"/x: gap of 0\.560 s at t=0\.390 s") as e:
        ingest([rec], m, tmp_path / "set", quiet=True)
    assert "max_gap_s" in str(e.value) and not (tmp_path / "set").exists()
    write_mapping(tmp_path / "m2.yaml", state=[("x", "/x.data")], max_gap_s=0.6)
    ingest([rec], tmp_path / "m2.yaml", tmp_path / "set", quiet=True)


def test_bad_paths_name_the_entry_and_nearest(tmp_path):
    rec = _ros2_recording(tmp_path / "r.mcap")
    cases = [
        (
            "/gripper/pose.pose.positon.x",
            r"\$\.state\[0\]\.path: .*no field 'positon'.*nearest: /gripper/pose\.pose\."
            r"position\.x",
        ),
        ("/gripper/pos.pose.position.x", r"no topic .*nearest topics: /gripper/pose"),
        ("/gripper/pose.pose.position", r"is a message"),
        ("/joint_states.position", r"is an array of"),
        ('/joint_states.position[name=="j9"]', r"'j9' not in name"),
        ("/task/step.data", r"is a string, not a number"),
        ("/gripper/pose.pose..x", r"cannot parse"),
    ]
    for path, pattern in cases:
        m = write_mapping(tmp_path / "m.yaml", state=[("x", path)])
        with pytest.raises(ItmcdError, match=pattern):
            ingest([rec], m, tmp_path / "set", quiet=True)
        assert not (tmp_path / "set").exists()


def test_names_and_ids(tmp_path):
    rec = _ros2_recording(tmp_path / "r.mcap")
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("x", "/gripper/pose.pose.position.x")],
        action=[("x", "/gripper/cmd.data")],
    )
    with pytest.raises(ItmcdError, match=r"\$\.action\[0\]\.name: name 'x' already used"):
        ingest([rec], m, tmp_path / "set", quiet=True)
    (tmp_path / "b").mkdir()
    shutil.copy(rec, tmp_path / "b" / "r.mcap")
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/gripper/pose.pose.position.x")])
    with pytest.raises(ItmcdError, match="demo id 'r'"):
        ingest([rec, tmp_path / "b" / "r.mcap"], m, tmp_path / "set", quiet=True)
    ingest([rec], m, tmp_path / "set", quiet=True)
    with pytest.raises(ItmcdError, match="already exists"):
        ingest([rec], m, tmp_path / "set", quiet=True)
    ingest([rec], m, tmp_path / "set", quiet=True, force=True)
