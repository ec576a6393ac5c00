"""ROS 1 bags and rosbag2 sqlite3 folders, written by rosbags' own writers: known signals in, resampled values
out; the errors a user meets (one line, exit 2, nothing written); what ``inspect`` shows."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from cli_helpers import itmcd, listing, one_error_line
from test_ingest_support import T0, write_mapping

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.bag_source import rosbags_kind
from itmcd_cli.ingest.source import ingest
from itmcd_cli.io.demoset import read_demoset

MS = 1_000_000
KINDS = ["rosbag1", "rosbag2"]


class Bag:
    """Messages for one bag, built with the typestore of its ROS version, written in log-time order."""

    def __init__(self, kind: str):
        from rosbags.typesys import Stores, get_typestore

        self.kind = kind
        self.ts = get_typestore(Stores.ROS1_NOETIC if kind == "rosbag1" else Stores.ROS2_HUMBLE)
        self.msgs: list[tuple[int, int, str, str, object]] = []  # log time, order, topic, type, message
        self.empty: list[tuple[str, str]] = []

    def _t(self, name):
        return self.ts.types[name]

    def header(self, t_ns: int):
        Header, Time = self._t("std_msgs/msg/Header"), self._t("builtin_interfaces/msg/Time")
        stamp = Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.kind == "rosbag1":
            return Header(seq=0, stamp=stamp, frame_id="base")
        return Header(stamp=stamp, frame_id="base")

    def add(self, topic: str, typ: str, msg, log_t: int) -> None:
        self.msgs.append((log_t, len(self.msgs), topic, typ, msg))

    def pose(self, topic: str, x: float, stamp_ns: int, log_t: int | None = None) -> None:
        T = self._t
        pose = T("geometry_msgs/msg/Pose")(
            position=T("geometry_msgs/msg/Point")(x=x, y=0.5, z=0.0),
            orientation=T("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        )
        typ = "geometry_msgs/msg/PoseStamped"
        self.add(topic, typ, T(typ)(header=self.header(stamp_ns), pose=pose), stamp_ns if log_t is None else log_t)

    def joints(self, topic: str, values: dict, t_ns: int) -> None:
        typ = "sensor_msgs/msg/JointState"
        names = list(values)
        msg = self._t(typ)(
            header=self.header(t_ns),
            name=names,
            position=np.array([values[n] for n in names], dtype=np.float64),
            velocity=np.array([], dtype=np.float64),
            effort=np.array([], dtype=np.float64),
        )
        self.add(topic, typ, msg, t_ns)

    def scalar(self, topic: str, typ: str, value, t_ns: int) -> None:
        self.add(topic, typ, self._t(typ)(data=value), t_ns)

    def write(self, path, bz2_chunks: int = 0):
        """Write the bag (ROS 1 with ``bz2_chunks``: bz2-compressed chunks of about that many bytes)."""
        if self.kind == "rosbag1":
            from rosbags.rosbag1 import Writer

            writer, serialize = Writer(path), self.ts.serialize_ros1
            if bz2_chunks:
                writer.set_compression(Writer.CompressionFormat.BZ2)
                writer.chunk_threshold = bz2_chunks
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            writer, serialize = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3), self.ts.serialize_cdr
        with writer as w:
            conns = {}
            for topic, typ in self.empty:
                conns[topic] = w.add_connection(topic, typ, typestore=self.ts)
            for log_t, _i, topic, typ, msg in sorted(self.msgs, key=lambda m: m[:2]):
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, typ, typestore=self.ts)
                w.write(conns[topic], log_t, serialize(msg, typ))
        return path


def _name(kind: str, stem: str) -> str:
    return f"{stem}.bag" if kind == "rosbag1" else stem


def _recording(kind, path):
    """2 s: joints at 100 Hz (order changes), pose x = 2t + 1 at 50 Hz, a Bool gripper command published on
    change (False, True at 0.73 s, False at 1.51 s, repeated at 2.0 s), step labels at 0.25, 1.0, 1.62 s."""
    b = Bag(kind)
    for i in range(201):
        t, ts = T0 + i * 10 * MS, i * 0.01
        vals = {"j1": 3 * ts, "j2": -ts}
        b.joints("/joint_states", vals if i % 2 else dict(reversed(vals.items())), t)
    for i in range(101):
        b.pose("/gripper/pose", 2 * (i * 0.02) + 1, T0 + i * 20 * MS)
    for ms, v in ((0, False), (730, True), (1510, False), (2000, False)):
        b.scalar("/gripper/cmd", "std_msgs/msg/Bool", v, T0 + ms * MS)
    for ms, s in ((250, "reach"), (1000, "grasp"), (1620, "lift")):
        b.scalar("/task/step", "std_msgs/msg/String", s, T0 + ms * MS)
    b.empty.append(("/silent", "std_msgs/msg/Float64"))
    return b.write(path / _name(kind, "demo_a"))


def _mapping(path, **kw):
    return write_mapping(
        path,
        state=[
            ("q1", '/joint_states.position[name=="j1"]'),
            ("q2", '/joint_states.position[name=="j2"]'),
            ("x", "/gripper/pose.pose.position.x"),
        ],
        action=[("grip", "/gripper/cmd.data", "hold")],
        labels="/task/step.data",
        rate_hz=10.0,
        **kw,
    )


@pytest.mark.parametrize("kind", KINDS)
def test_round_trip_exact_values(tmp_path, kind):
    bag = _recording(kind, tmp_path)
    assert rosbags_kind(bag) == kind
    ingest([bag], _mapping(tmp_path / "m.yaml"), tmp_path / "set", quiet=True)
    ds = read_demoset(tmp_path / "set")
    d = ds.demos[0]
    assert d.id == "demo_a" and d.source["kind"] == kind and d.source["storage"] in ("rosbag1", "sqlite3")
    assert d.steps == 21 and np.allclose(d.t, np.arange(21) / 10)
    t = np.arange(21) / 10
    assert np.allclose(d.states[:, 0], 3 * t, atol=1e-12)  # picked by name although the order changes
    assert np.allclose(d.states[:, 1], -t, atol=1e-12)
    assert np.allclose(d.states[:, 2], 2 * t + 1, atol=1e-12)
    # hold: True from 0.73 s (first at the 0.8 s tick), False again from 1.51 s (first at 1.6 s)
    assert list(d.actions[:, 0]) == [0] * 8 + [1] * 8 + [0] * 5
    # labels: -1 before 0.25 s, reach, grasp from 1.0 s, lift from 1.62 s (first at 1.7 s)
    assert ds.label_names == ("reach", "grasp", "lift")
    assert list(d.labels) == [-1] * 3 + [0] * 7 + [1] * 7 + [2] * 4
    topics = d.source["topics"]
    assert topics["/joint_states"]["messages"] == 201 and topics["/task/step"]["messages"] == 3
    assert topics["/silent"] == {"messages": 0, "start_ns": None, "end_ns": None,
                                 "schema": "std_msgs/msg/Float64", "used": False}
    assert topics["/gripper/pose"]["start_ns"] == T0 and topics["/gripper/pose"]["end_ns"] == T0 + 2000 * MS
    assert d.source["sha256"] and d.source["reader"].startswith("rosbags ")


@pytest.mark.parametrize("kind", KINDS)
def test_hold_never_looks_ahead(tmp_path, kind):
    # a command that jumps 1 ms after a grid point must not show at that grid point
    b = Bag(kind)
    for i in range(101):
        b.scalar("/a", "std_msgs/msg/Float64", float(i), T0 + i * 10 * MS)
    for ms, v in ((0, 0.0), (501, 5.0), (1000, 7.0)):
        b.scalar("/cmd", "std_msgs/msg/Float64", v, T0 + ms * MS)
    bag = b.write(tmp_path / _name(kind, "r"))
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("a", "/a.data"), ("c", "/cmd.data", "hold")],
        action=[("cl", "/cmd.data")],
        rate_hz=10.0,
        max_gap_s=0.6,
    )
    ingest([bag], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert list(d.states[:, 0]) == [10.0 * k for k in range(11)]
    assert list(d.states[:, 1]) == [0, 0, 0, 0, 0, 0, 5, 5, 5, 5, 7]  # 0.5 s still 0: the jump is at 0.501
    assert d.actions[5, 0] == pytest.approx(5.0 * 0.5 / 0.501)  # linear (the default) does interpolate
    assert d.actions[6, 0] == pytest.approx(5.0 + 2.0 * (0.6 - 0.501) / 0.499)


@pytest.mark.parametrize("kind", KINDS)
def test_header_time_vs_log_time(tmp_path, kind):
    # /late is logged 200 ms after its header stamp; both carry x = 3 * header time
    b = Bag(kind)
    for i in range(100):
        th = T0 + i * 10 * MS
        b.pose("/early", 3 * i * 0.01, th)
        b.pose("/late", 3 * i * 0.01, th, log_t=th + 200 * MS)
        b.scalar("/f", "std_msgs/msg/Float64", 1.0, th)
    b.scalar("/step", "std_msgs/msg/String", "go", T0)
    bag = b.write(tmp_path / _name(kind, "r"))
    common = dict(state=[("a", "/early.pose.position.x"), ("b", "/late.pose.position.x")], labels="/step.data")
    write_mapping(tmp_path / "h.yaml", **common, time="header")
    write_mapping(tmp_path / "l.yaml", **common, time="log")
    ingest([bag], tmp_path / "h.yaml", tmp_path / "h", quiet=True)
    ingest([bag], tmp_path / "l.yaml", tmp_path / "l", quiet=True)
    h = read_demoset(tmp_path / "h").demos[0]
    lg = read_demoset(tmp_path / "l").demos[0]
    assert np.allclose(h.states[:, 0], h.states[:, 1], atol=1e-12)  # header time aligns them
    assert np.allclose(h.states[:, 0], 3 * h.t, atol=1e-12)
    assert np.allclose(lg.states[:, 0] - lg.states[:, 1], 0.6, atol=1e-12)  # log time: /late lags 0.6
    assert h.source["topics"]["/early"]["time_source"] == "header"
    assert h.source["topics"]["/step"]["time_source"] == "log (no header)"
    assert lg.source["topics"]["/early"]["time_source"] == "log"
    # a mapped state topic without a header under time: header is an error naming the entry
    write_mapping(tmp_path / "bad.yaml", state=[("a", "/early.pose.position.x"), ("s", "/f.data")], time="header")
    with pytest.raises(ItmcdError, match=r"state\[1\]\.path: clock.time is header but /f has no header.stamp"):
        ingest([bag], tmp_path / "bad.yaml", tmp_path / "bad", quiet=True)
    assert not (tmp_path / "bad").exists()


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    out = {}
    for kind in KINDS:
        folder = tmp_path_factory.mktemp(kind)
        out[kind] = _recording(kind, folder)
    return out


ERRORS = [
    ("/gripper/pos.pose.position.x", ("$.state[0].path: no topic for /gripper/pos.pose.position.x",
                                      "nearest topics: /gripper/pose")),
    ("/gripper/pose.pose.positon.x", ("no field 'positon' at .pose", "nearest: /gripper/pose.pose.position.x")),
    ('/joint_states.position[name=="j9"]', ("'j9' not in name (j2, j1)", "$.state[0].path")),
    ("/joint_states.position", ("is an array of 2", "pick an element")),
    ("/silent.data", ("topic /silent has no messages in", "$.state[0].path")),
]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("path,needles", ERRORS, ids=["topic", "field", "joint", "array", "empty"])
def test_mapping_errors_are_one_line(tmp_path, bags, kind, path, needles):
    m = write_mapping(tmp_path / "m.yaml", state=[("x", path)])
    before = listing(tmp_path)
    one_error_line(itmcd("ingest", bags[kind], "--mapping", m, "--out", tmp_path / "set"), str(m), *needles)
    assert listing(tmp_path) == before


def _damaged(kind, bags, tmp_path):
    if kind == "rosbag1":
        data = bags[kind].read_bytes()
        junk, cut = tmp_path / "junk.bag", tmp_path / "cut.bag"
        junk.write_bytes(b"not a bag at all\n" * 50)
        cut.write_bytes(data[: len(data) - 40])
        return [(junk, "cannot read this ROS 1 bag: File magic is invalid"),
                (cut, "cannot read this ROS 1 bag: Bag index looks damaged")]
    junk, cut = tmp_path / "junk", tmp_path / "cut"
    for folder in (junk, cut):
        shutil.copytree(bags[kind], folder)
    db = junk / "demo_a.db3"
    db.write_bytes(b"garbage" * 1000)
    (cut / "demo_a.db3").write_bytes((bags[kind] / "demo_a.db3").read_bytes()[:8192])
    return [(junk, "cannot read this rosbag2 folder (sqlite3): Cannot open database"),
            (cut, "cannot read this rosbag2 folder (sqlite3)")]


@pytest.mark.parametrize("kind", KINDS)
def test_unreadable_bags_are_one_line(tmp_path, bags, kind):
    m = _mapping(tmp_path / "m.yaml")
    for src, needle in _damaged(kind, bags, tmp_path):
        before = listing(tmp_path)
        one_error_line(itmcd("ingest", src, "--mapping", m, "--out", tmp_path / "set"), str(src), needle)
        one_error_line(itmcd("inspect", src), str(src), needle)
        assert listing(tmp_path) == before


def test_damaged_chunk_is_one_line(tmp_path):
    # the index is intact, a compressed chunk is not: the error comes while reading the messages
    b = Bag("rosbag1")
    for i in range(3000):
        b.scalar("/x", "std_msgs/msg/Float64", float(i), T0 + i * 10 * MS)
    bag = b.write(tmp_path / "z.bag", bz2_chunks=2000)
    data = bytearray(bag.read_bytes())
    at = data.index(b"BZh9") + 20
    data[at : at + 100] = bytes(x ^ 0xFF for x in data[at : at + 100])
    bag.write_bytes(bytes(data))
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "/x.data")])
    before = listing(tmp_path)
    one_error_line(itmcd("ingest", bag, "--mapping", m, "--out", tmp_path / "set"), str(bag),
                   "corrupt bag: reading message 1 failed")
    assert listing(tmp_path) == before


def test_storage_identifier_picks_the_reader(tmp_path):
    from test_ingest_writers import _rosbags_bag

    from itmcd_cli.ingest.inspect import inspect_source

    mcap_bag = _rosbags_bag(tmp_path / "m2")  # rosbag2 with mcap storage: itmcd's MCAP reader
    assert rosbags_kind(mcap_bag) is None
    info = inspect_source(mcap_bag)
    assert info["kind"] == "rosbag2" and "reader" not in info and info["files"][0]["path"].endswith(".mcap")
    meta = mcap_bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap", "storage_identifier: rocksdb"))
    with pytest.raises(ItmcdError, match=r"metadata.yaml: storage_identifier: storage 'rocksdb' is not supported"):
        inspect_source(mcap_bag)


def test_db3_folder_without_metadata_is_explained(tmp_path, bags):
    bare = tmp_path / "bare"
    shutil.copytree(bags["rosbag2"], bare)
    (bare / "metadata.yaml").unlink()
    m = _mapping(tmp_path / "m.yaml")
    with pytest.raises(ItmcdError, match=r"no \.mcap files in this folder; a folder of \.db3 .* needs its metadata"):
        ingest([bare], m, tmp_path / "set", quiet=True)
    assert not (tmp_path / "set").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_inspect(bags, kind):
    r = itmcd("inspect", bags[kind], "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["kind"] == kind and info["messages"] == 201 + 101 + 4 + 3
    ch = {c["topic"]: c for c in info["channels"]}
    assert sorted(ch) == ["/gripper/cmd", "/gripper/pose", "/joint_states", "/silent", "/task/step"]
    assert ch["/gripper/pose"]["schema"] == "geometry_msgs/msg/PoseStamped"
    assert ch["/joint_states"]["messages"] == 201 and ch["/joint_states"]["rate_hz"] == pytest.approx(100.0)
    assert ch["/gripper/pose"]["rate_hz"] == pytest.approx(50.0)
    assert ch["/silent"]["messages"] == 0 and ch["/silent"]["rate_hz"] is None and ch["/silent"]["fields"] == []
    assert ch["/gripper/pose"]["has_header_stamp"] and not ch["/task/step"]["has_header_stamp"]
    fields = {f["path"]: f["type"] for c in info["channels"] for f in c["fields"]}
    assert fields['/joint_states.position[name=="j1"]'] == "float"
    assert fields["/gripper/pose.pose.position.x"] == "float"
    assert fields["/gripper/cmd.data"] == "bool" and fields["/task/step.data"] == "string"
    assert fields["/joint_states.velocity[]"] == "empty array"  # a numpy array is not a number
    assert info["time"]["duration_s"] == pytest.approx(2.0)
    text = itmcd("inspect", bags[kind])
    assert text.returncode == 0, text.stderr
    out = text.stdout
    assert ("ROS 1 bag" if kind == "rosbag1" else "rosbag2 folder (sqlite3)") in out
    assert "reader    rosbags " in out and "/gripper/pose.pose.position.x" in out
    assert "/gripper/pose  (geometry_msgs/msg/PoseStamped)  [has header.stamp: time: header works]" in out
    assert "/silent  (std_msgs/msg/Float64): no messages" in out
    row = next(line for line in out.splitlines() if line.startswith("/joint_states "))
    assert row.split()[-2:] == ["201", "100.00"]
