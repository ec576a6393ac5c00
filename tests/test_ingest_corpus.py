"""Real files written by other tools (tests/data/mcap-corpus): each is read, or refused with one line."""

from __future__ import annotations

import numpy as np
import pytest
from test_ingest_support import CORPUS, write_mapping

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.inspect import inspect_source
from itmcd_cli.ingest.source import ingest
from itmcd_cli.io.demoset import read_demoset

MAL = CORPUS / "malformed"
CONTROLLED = CORPUS / "mcap_bag_parser" / "controlled_data_0.mcap"
ALL = sorted([*CORPUS.glob("*/*.mcap"), *(p for p in (CORPUS / "rosbag2").iterdir() if p.is_dir())])
REFUSED = {
    "controlled_data_0__bad_leading_magic.mcap": "not an MCAP file",
    "talker__bad_leading_magic.mcap": "not an MCAP file",
    "controlled_data_0__zeroed_16B_at_third.mcap": "corrupt MCAP data at byte 42: zstd chunk",
    "talker__zeroed_16B_at_third.mcap": "summary section CRC mismatch",
}
MAPPING_X = [("x", "/device/estimated_pose.position.x")]


@pytest.mark.parametrize("src", ALL, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_corpus_file_is_inspected_or_refused(src):
    if src.name in REFUSED:
        with pytest.raises(ItmcdError, match=REFUSED[src.name]):
            inspect_source(src)
        return
    info = inspect_source(src)
    assert info["channels"] or info["messages"] == 0
    for c in info["channels"]:
        assert c["decodable"] or c["reason"]


def test_controlled_data_custom_types(tmp_path):
    info = inspect_source(CONTROLLED)
    paths = {f["path"] for c in info["channels"] for f in c["fields"]}
    assert "/device/estimated_pose.position.x" in paths or any(
        p.startswith("/device/estimated_pose.") for p in paths
    )
    numeric = sorted(
        f["path"]
        for c in info["channels"]
        if c["topic"] == "/device/estimated_pose"
        for f in c["fields"]
        if f["type"] == "float"
    )
    m = write_mapping(
        tmp_path / "m.yaml", state=[("a", numeric[0]), ("b", numeric[1])], rate_hz=10.0, max_gap_s=2.0
    )
    res = ingest([CONTROLLED], m, tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert d.steps > 100 and np.isfinite(d.states).all() and not res.warnings


def _first_float_path():
    info = inspect_source(CONTROLLED)
    return next(
        f["path"]
        for c in info["channels"]
        if c["topic"] == "/device/state"
        for f in c["fields"]
        if f["type"] == "float"
    )


@pytest.mark.parametrize(
    "name, salvaged",
    [("controlled_data_0__trunc_50pct.mcap", 813), ("controlled_data_0__no_trailing_magic.mcap", 1356)],
)
def test_truncated_recordings_salvage_the_prefix(tmp_path, name, salvaged):
    path = _first_float_path()
    m = write_mapping(tmp_path / "m.yaml", state=[("a", path)], rate_hz=10.0, max_gap_s=2.0)
    ingest([CONTROLLED], m, tmp_path / "full", quiet=True)
    res = ingest([MAL / name], m, tmp_path / "cut", quiet=True)
    full, cut = read_demoset(tmp_path / "full").demos[0], read_demoset(tmp_path / "cut").demos[0]
    assert any("damaged recording" in w for w in res.warnings)
    note = cut.source["salvaged"][0]
    assert note["messages_salvaged"] == salvaged and note["kind"] == "truncated"
    # what was salvaged is exactly the front of the intact recording
    assert cut.source["range"]["start_ns"] == full.source["range"]["start_ns"]
    n = cut.steps - 1  # the last sample may interpolate towards a message the cut removed
    assert 0 < n and np.array_equal(cut.states[:n], full.states[:n])
    with pytest.raises(ItmcdError, match="--strict"):
        ingest([MAL / name], m, tmp_path / "strict", quiet=True, strict=True)
    assert not (tmp_path / "strict").exists()


@pytest.mark.parametrize(
    "name", ["talker__trunc_50pct.mcap", "talker__trunc_minus_1.mcap", "talker__no_trailing_magic.mcap"]
)
def test_truncated_talker_keeps_all_messages(name):
    info = inspect_source(MAL / name)
    assert info["files"][0]["damage"]["messages_salvaged"] == 20
    assert {c["topic"]: c["messages"] for c in info["channels"]}["/topic"] == 10


def test_cut_after_magic_has_nothing_to_salvage(tmp_path):
    m = write_mapping(tmp_path / "m.yaml", state=MAPPING_X)
    with pytest.raises(
        ItmcdError, match=r"no topic for /device/estimated_pose.*no topics \(damaged: file ends"
    ):
        ingest([MAL / "talker__trunc_magic_only.mcap"], m, tmp_path / "set", quiet=True)
    assert not (tmp_path / "set").exists()


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_not_mcap_and_corrupt_are_refused_by_ingest(tmp_path, name):
    m = write_mapping(tmp_path / "m.yaml", state=MAPPING_X)
    with pytest.raises(ItmcdError, match=REFUSED[name]):
        ingest([MAL / name], m, tmp_path / "set", quiet=True)
    assert not (tmp_path / "set").exists()


def test_service_events_are_skipped_or_refused(tmp_path):
    bag = CORPUS / "rosbag2" / "cdr_test"
    m = write_mapping(
        tmp_path / "m.yaml",
        state=[("f", "/test_topic.float64_value"), ("i", "/test_topic.int32_value")],
        action=[("b", "/test_topic.bool_value", "hold")],
        rate_hz=100.0,
    )
    ingest([bag], m, tmp_path / "ok", quiet=True)
    d = read_demoset(tmp_path / "ok").demos[0]
    assert d.steps >= 2 and d.source["topics"]["/array_topic"]["used"] is False
    svc = CORPUS / "rosbag2" / "bag_with_topics_and_service_events"
    m = write_mapping(tmp_path / "s.yaml", state=[("x", "/test_service1/_service_event.info.event_type")])
    with pytest.raises(
        ItmcdError,
        match=r"\$\.state\[0\]\.path: topic /test_service1/_service_event .* cannot be "
        r"decoded: cannot parse ROS 2 schema",
    ):
        ingest([svc], m, tmp_path / "svc", quiet=True)


def test_wrong_encoding_names_the_channel(tmp_path):
    m = write_mapping(tmp_path / "m.yaml", state=[("f", "/test_topic.float64_value")])
    with pytest.raises(ItmcdError, match=r"topic /test_topic .* unknown message encoding 'wrong_format'"):
        ingest([CORPUS / "rosbag2" / "wrong_rmw_test"], m, tmp_path / "set", quiet=True)


def test_split_bag_without_metadata():
    info = inspect_source(CORPUS / "rosbag2" / "multiple_files")
    assert [f["path"].rsplit("/", 1)[1] for f in info["files"]] == [
        f"multiple_files_{i}.mcap" for i in range(3)
    ]
    assert info["channels"][0]["messages"] == 1324 + 1324 + 529


def test_skipped_channels_are_reported(tmp_path):
    import json

    from mcap.writer import Writer

    info = inspect_source(CORPUS / "rosbag2" / "cpp_bags" / "topics_and_services.mcap")
    bad = [c for c in info["channels"] if not c["decodable"]]
    assert bad and all("cannot parse ROS 2 schema" in c["reason"] for c in bad)
    rec = tmp_path / "mixed.mcap"
    with open(rec, "wb") as f:
        w = Writer(f)
        w.start()
        ok = w.register_channel("/ok", "json", 0)
        fb = w.register_channel("/fb", "flatbuffer", w.register_schema("X", "flatbuffer", b"\0"))
        for i in range(20):
            w.add_message(ok, log_time=i * 10**8, publish_time=0, data=json.dumps({"v": i}).encode())
            w.add_message(fb, log_time=i * 10**8, publish_time=0, data=b"\1\2")
        w.finish()
    m = write_mapping(tmp_path / "m.yaml", state=[("v", "/ok.v")])
    res = ingest([rec], m, tmp_path / "set", quiet=True)
    assert res.warnings == [
        f"{rec}: skipped channel /fb (unknown message encoding 'flatbuffer' (supported: cdr, json, protobuf))"
    ]
    assert read_demoset(tmp_path / "set").demos[0].source["skipped"][0]["topic"] == "/fb"
