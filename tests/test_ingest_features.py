"""Mapping features: hold channels across pauses, per-entry max_gap_s, the milliseconds hint, derived
features (distance, difference) and unknown keys in a mapping."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from test_ingest_support import T0, header, write_mapping, write_ros2

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.mapping import load_mapping
from itmcd_cli.ingest.resample import SourceData, sort_dedupe
from itmcd_cli.ingest.source import build_demo, ingest
from itmcd_cli.io.demoset import read_demoset


def _csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    return path


def _paused_csv(path):
    """t = 0 .. 4 s every 50 ms; x = t everywhere; y = t^2 with no samples in (1, 3) s; the command g
    published on change only: 0 at 0 s, 1 at 1 s, 0 at 3 s (a 2 s pause), repeated at 4 s."""
    g = {0: "0", 20: "1", 60: "0", 80: "0"}
    rows = []
    for i in range(81):
        t = i * 0.05
        y = f"{t * t:.9f}" if not 20 < i < 60 else ""
        rows.append([f"{t:.6f}", f"{t:.9f}", y, g.get(i, "")])
    return _csv(path, ["t", "x", "y", "g"], rows)


def test_hold_channel_is_held_across_a_pause_and_never_looks_ahead(tmp_path):
    src = _paused_csv(tmp_path / "d.csv")
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "x")], action=[("g", "g", "hold")])
    ingest([src], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert d.steps == 81 and np.allclose(d.t, np.arange(81) * 0.05)
    expected = np.where(d.t < 1 - 1e-9, 0.0, np.where(d.t < 3 - 1e-9, 1.0, 0.0))
    assert np.array_equal(d.actions[:, 0], expected)  # 1 until 3 s: the 0 published at 3 s is not used early
    assert d.actions[59, 0] == 1.0 and d.actions[60, 0] == 0.0


def test_linear_channel_with_the_same_pause_is_refused(tmp_path):
    src = _paused_csv(tmp_path / "d.csv")
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "x"), ("y", "y")], action=[("g", "g", "hold")])
    with pytest.raises(ItmcdError, match=r"d\.csv: y: gap of 2\.000 s at t=1\.000 s .* longer than "
                       r"clock\.max_gap_s = 0\.5 s$"):
        ingest([src], m, tmp_path / "set", quiet=True)
    assert not (tmp_path / "set").exists()


def test_entry_max_gap_s_overrides_the_clock(tmp_path):
    src = _paused_csv(tmp_path / "d.csv")
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("x", "x"), {"name": "y", "path": "y", "max_gap_s": 3}],
        action=[("g", "g", "hold")],
    )
    ingest([src], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    y = d.states[:, 1]
    assert y[40] == pytest.approx(5.0)  # t = 2 s: linear between y(1) = 1 and y(3) = 9, not 2^2
    assert y[10] == pytest.approx(0.25) and y[70] == pytest.approx(12.25)
    # a hold entry with its own limit is checked against it
    m2 = write_mapping(
        tmp_path / "m2.yaml", state=[("x", "x")], action=[{"name": "g", "path": "g", "interpolate": "hold",
                                                          "max_gap_s": 1.5}]
    )
    with pytest.raises(ItmcdError, match=r"g: gap of 2\.000 s .* longer than \$\.action\[0\]\.max_gap_s = 1\.5 s"):
        ingest([src], m2, tmp_path / "set2", quiet=True)


def test_clock_in_milliseconds_is_named(tmp_path):
    rows = [[str(i * 50), f"{np.sin(i * 0.05):.9f}"] for i in range(41)]  # 20 Hz, but t in ms
    src = _csv(tmp_path / "ms.csv", ["t", "x"], rows)
    m = write_mapping(tmp_path / "m.yaml", state=[("x", "x")])
    with pytest.raises(ItmcdError, match=r"x: gap of 50\.000 s .*clock\.max_gap_s = 0\.5 s; "
                       r"median step 50 s for a 20 Hz clock: is t in milliseconds\?$"):
        ingest([src], m, tmp_path / "set", quiet=True)
    # an ordinary gap on a seconds clock gets no such hint
    with pytest.raises(ItmcdError, match="gap of 2.000 s") as exc:
        ingest([_paused_csv(tmp_path / "d.csv")], write_mapping(tmp_path / "m2.yaml", state=[("y", "y")]),
               tmp_path / "set", quiet=True)
    assert "median step" not in str(exc.value)


def test_clock_hint_on_other_clock_errors_and_for_recordings(tmp_path):
    m = load_mapping(write_mapping(tmp_path / "m.yaml", state=[("x", "/x.data")], rate_hz=1000.0))
    t_ns = T0 + np.arange(3) * 50_000_000  # 20 Hz messages against a 1 kHz clock...
    data = SourceData({"x": ("/x", sort_dedupe(t_ns, np.ones(3)))}, None, {"path": "r.mcap", "kind": "mcap"})
    demo = build_demo("r", data, m, [])  # ...is fine (no gap longer than 0.5 s)
    assert demo.steps == 101
    t_ns = T0 + np.arange(3) * 1_000_000_000  # 1 s steps: a gap, and 1000 periods
    data = SourceData({"x": ("/x", sort_dedupe(t_ns, np.ones(3)))}, None, {"path": "r.mcap", "kind": "mcap"})
    with pytest.raises(ItmcdError, match=r"median step 1 s for a 1000 Hz clock: is clock\.rate_hz right\?$"):
        build_demo("r", data, m, [])
    m = load_mapping(write_mapping(tmp_path / "m.yaml", state=[("x", "x", "hold")], rate_hz=0.001))
    data = SourceData({"x": ("x", sort_dedupe(t_ns, np.ones(3)))}, None, {"path": "c.csv", "kind": "csv"})
    with pytest.raises(ItmcdError, match="fewer than 2 samples") as exc:
        build_demo("c", data, m, [])
    assert "median step" not in str(exc.value)  # 1 s steps are not slow for a 0.001 Hz clock


# ---------------------------------------------------------------- derived features


def test_distance_and_difference_from_csv_columns(tmp_path):
    rows = []
    for i in range(31):  # samples every 70 ms (off the 50 ms grid): ee = (t, 2t, 0), cube fixed, a = 3t, b = 1 - t
        t = i * 0.07
        rows.append([f"{t:.6f}", f"{t:.9f}", f"{2 * t:.9f}", "0", "1", "0", "0.5", f"{3 * t:.9f}", f"{1 - t:.9f}"])
    src = _csv(tmp_path / "d.csv", ["t", "ee_x", "ee_y", "ee_z", "cube.x", "cube.y", "cube.z", "a", "b"], rows)
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("a", "a"), {"name": "d_ee_cube", "distance": [["ee_x", "ee_y", "ee_z"], "cube"]}],
        action=[{"name": "dz", "difference": ["a", "b"]}],
    )
    ingest([src], m, tmp_path / "set", quiet=True)
    ds = read_demoset(tmp_path / "set")
    d = ds.demos[0]
    assert ds.state_names == ("a", "d_ee_cube") and ds.action_names == ("dz",)
    t = d.t
    assert d.steps == 43 and t[-1] == pytest.approx(2.1)
    # the distance of the resampled components (resampling the distance itself would be off by ~1e-3)
    assert np.max(np.abs(d.states[:, 1] - np.sqrt((t - 1) ** 2 + (2 * t) ** 2 + 0.25))) < 1e-7
    assert np.max(np.abs(d.actions[:, 0] - (4 * t - 1))) < 1e-7
    assert d.states[20, 1] == pytest.approx(np.sqrt(4.25))  # t = 1: ee = (1, 2, 0), cube = (1, 0, 0.5)


def test_distance_between_pose_messages(tmp_path):
    msgs = []
    for i in range(101):  # the gripper moves along (t, 2t, 0) at 50 Hz; the cube sits at (1, 0, 0.5) at 10 Hz
        t = T0 + i * 20_000_000
        s = i * 0.02
        msgs.append(("/gripper/pose", "geometry_msgs/msg/PoseStamped",
                     {"header": header(t), "pose": {"position": {"x": s, "y": 2 * s, "z": 0.0},
                                                    "orientation": {"w": 1.0}}}, t))
        if i % 5 == 0:
            msgs.append(("/cube/pose", "geometry_msgs/msg/PoseStamped",
                         {"header": header(t), "pose": {"position": {"x": 1.0, "y": 0.0, "z": 0.5},
                                                        "orientation": {"w": 1.0}}}, t))
    src = write_ros2(tmp_path / "rec.mcap", msgs)
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[{"name": "d", "distance": ["/gripper/pose.pose.position", "/cube/pose.pose.position"]}],
    )
    ingest([src], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert d.steps == 41
    assert np.max(np.abs(d.states[:, 0] - np.sqrt((d.t - 1) ** 2 + (2 * d.t) ** 2 + 0.25))) < 1e-9
    bad = write_mapping(tmp_path / "bad.yaml", state=[{"name": "d", "distance": ["/gripper/pose.pose", "/cube/pose"]}])
    with pytest.raises(ItmcdError, match=r"bad\.yaml: \$\.state\[0\]\.distance\[0\]: /gripper/pose\.pose\.x: "):
        ingest([src], bad, tmp_path / "set2", quiet=True)


def _mapping_doc(tmp_path, clock=None, state=None):
    doc = {"format": "itmcd.mapping/1", "clock": clock or {"rate_hz": 20}, "state": state or [{"name": "x",
                                                                                               "path": "x"}]}
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize(
    "clock, state, pattern",
    [
        (None, [{"name": "d", "path": "x", "distance": ["a", "b"]}],
         r"\$\.state\[0\]: expected exactly one of path, distance, difference, got path and distance"),
        (None, [{"name": "d"}], r"\$\.state\[0\]: expected exactly one of path, distance, difference, got none"),
        (None, [{"name": "d", "distance": ["a", ["b", "c"]]}],
         r"\$\.state\[0\]\.distance\[1\]: expected a path to a message with fields x, y, z, or a list of 3"),
        (None, [{"name": "d", "difference": ["a"]}], r"\$\.state\[0\]\.difference: "),
        ({"rate": 20}, None, r"\$\.clock\.rate: unknown key 'rate' \(did you mean 'rate_hz'\?\)"),
        (None, [{"name": "g", "path": "g", "interpolation": "hold"}],
         r"\$\.state\[0\]\.interpolation: unknown key 'interpolation' \(did you mean 'interpolate'\?\)"),
        (None, [{"name": "g", "path": "g", "zzz": 1}], r"\$\.state\[0\]\.zzz: unknown key 'zzz'; known keys: name, "),
    ],
)
def test_mapping_schema_errors(tmp_path, clock, state, pattern):
    with pytest.raises(ItmcdError, match=r"m\.yaml: " + pattern):
        load_mapping(_mapping_doc(tmp_path, clock, state))


def test_unknown_top_level_and_labels_keys(tmp_path):
    p = _mapping_doc(tmp_path)
    p.write_text(p.read_text() + "label: {path: step}\n")
    with pytest.raises(ItmcdError, match=r"\$\.label: unknown key 'label' \(did you mean 'labels'\?\)"):
        load_mapping(p)
    p.write_text(p.read_text().replace("label:", "labels:").replace("path: step", "pth: step"))
    with pytest.raises(ItmcdError, match=r"\$\.labels\.pth: unknown key 'pth' \(did you mean 'path'\?\)"):
        load_mapping(p)


def test_part_names_cannot_shadow_a_column(tmp_path):
    p = _mapping_doc(tmp_path, state=[{"name": "d", "difference": ["a", "b"]}, {"name": "d[0]", "path": "c"}])
    with pytest.raises(ItmcdError, match=r"\$\.state\[1\]\.name: name 'd\[0\]' is reserved for a part of 'd'"):
        load_mapping(p)
