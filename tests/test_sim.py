"""Tests of the simulated domains (itmcd_cli.sim): block sorting, pouring and their recordings."""

from __future__ import annotations

import csv
from collections import Counter

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from itmcd_cli.sim import blocksort, pour
from itmcd_cli.sim.recording import (
    BASE_EPOCH_S,
    Episode,
    mapping,
    write_csv,
    write_dataset,
    write_mapping,
    write_mcap,
)

UPRIGHT = np.array([0.125, 0.75, 0.125])


@pytest.fixture(scope="module")
def sorts() -> dict[str, list[Episode]]:
    scenarios = ["red", "green", "blue", "red-left", "red-right", "blue-held"]
    return {sc: blocksort.generate(sc, 12, seed=11) for sc in scenarios}


@pytest.fixture(scope="module")
def pours() -> dict[str, list[Episode]]:
    return {lid: pour.generate(lid, 4, seed=5) for lid in ("closed", "open")}


def _all(sorts: dict[str, list[Episode]]) -> list[Episode]:
    return [ep for eps in sorts.values() for ep in eps]


def _cols(ep: Episode, *names: str) -> np.ndarray:
    return np.column_stack([ep.state(n) for n in names])


# ---------------------------------------------------------------------------------------------------
# block sorting


def test_blocksort_shapes_names_and_lengths(sorts):
    for ep in _all(sorts):
        assert ep.state_names == blocksort.STATE_NAMES and len(ep.state_names) == 11
        assert ep.action_names == ("de_x", "de_y", "k")
        assert np.allclose(np.diff(ep.t), 0.1)
        assert 8.0 <= ep.t[-1] <= 25.0
        assert np.isfinite(ep.states).all() and np.isfinite(ep.actions).all()


def test_blocksort_distances_match_positions(sorts):
    for ep in _all(sorts):
        e, b = _cols(ep, "e_x", "e_y"), _cols(ep, "b_x", "b_y")
        for colour in ("red", "green", "blue"):
            expected = np.linalg.norm(e - np.asarray(blocksort.BIN_CENTRES[colour]), axis=1)
            np.testing.assert_allclose(ep.state(f"d_{colour}"), expected, atol=1e-9, rtol=0)
        np.testing.assert_allclose(ep.state("d_block"), np.linalg.norm(e - b, axis=1), atol=1e-9, rtol=0)


def test_blocksort_action_is_the_gripper_displacement(sorts):
    for ep in _all(sorts):
        e = _cols(ep, "e_x", "e_y")
        de = np.column_stack([ep.action("de_x"), ep.action("de_y")])
        np.testing.assert_allclose(de[:-1], np.diff(e, axis=0), atol=1e-12, rtol=0)
        assert set(np.unique(ep.action("k"))) <= {0.0, 1.0}


def test_blocksort_block_still_while_open_and_not_over_a_bin(sorts):
    checked = 0
    for ep in _all(sorts):
        e, b, k = _cols(ep, "e_x", "e_y"), _cols(ep, "b_x", "b_y"), ep.action("k")
        for t in range(len(ep) - 1):
            if k[t] == 0 and blocksort.over_bin(e[t]) is None:
                np.testing.assert_array_equal(b[t + 1], b[t])
                checked += 1
    assert checked > 500


def test_blocksort_block_moves_with_closed_gripper(sorts):
    for ep in _all(sorts):
        e, b, k = _cols(ep, "e_x", "e_y"), _cols(ep, "b_x", "b_y"), ep.action("k")
        closed = np.flatnonzero(k[:-1] == 1)
        assert closed.size > 10
        np.testing.assert_allclose(b[closed + 1] - b[closed], e[closed + 1] - e[closed], atol=1e-12, rtol=0)
        assert np.all(ep.state("d_block")[closed] <= blocksort.GRASP_RADIUS)
        carried = np.linalg.norm(b[closed[-1] + 1] - b[closed[0]])
        assert carried > 0.1


def test_blocksort_block_ends_in_its_bin_and_gripper_returns(sorts):
    for sc, eps in sorts.items():
        colour = sc.split("-")[0]
        for ep in eps:
            b_end = _cols(ep, "b_x", "b_y")[-1]
            assert blocksort.over_bin(b_end) == colour
            e_end = _cols(ep, "e_x", "e_y")[-1]
            assert np.linalg.norm(e_end - np.asarray(blocksort.START_CENTRE)) <= blocksort.START_RADIUS
            assert ep.action("k")[-1] == 0


def test_blocksort_labels_follow_the_gripper(sorts):
    for sc, eps in sorts.items():
        colour = sc.split("-")[0]
        for ep in eps:
            held = sc.endswith("-held")
            expected = ([] if held else ["grasp"]) + [f"sort_{colour}", "return"]
            assert ep.step_names() == expected
            k = ep.action("k")
            if not held:
                first_closed = int(np.argmax(k == 1))
                assert ep.labels[first_closed] == "grasp" and ep.labels[first_closed + 1] == f"sort_{colour}"
            first_open = int(np.flatnonzero((k[:-1] == 1) & (k[1:] == 0))[0]) + 1
            assert ep.labels[first_open] == f"sort_{colour}"
            assert np.all(k[np.array(ep.labels) == "return"] == 0)


def test_blocksort_colours_in_range_and_constant(sorts):
    for sc, eps in sorts.items():
        colour = sc.split("-")[0]
        mean, std = blocksort.COLOURS[colour]
        for ep in eps:
            rgb = _cols(ep, "r", "g", "b")
            assert np.ptp(rgb, axis=0).max() == 0.0
            assert np.all(np.abs(rgb[0] - np.asarray(mean)) <= 3 * std + 1e-12)
            assert np.all((rgb >= 0) & (rgb <= 1))
            assert int(np.argmax(rgb[0])) == ("red", "green", "blue").index(colour)
        firsts = np.array([_cols(ep, "r", "g", "b")[0] for ep in eps])
        assert np.ptp(firsts, axis=0).min() > 0.0  # varies between demos


def test_blocksort_regions(sorts):
    def starts(sc):
        return np.array([_cols(ep, "b_x", "b_y")[0] for ep in sorts[sc]])

    left, right, anywhere = starts("red-left"), starts("red-right"), starts("red")
    assert np.all(left[:, 0] <= 0.48) and np.all(left[:, 0] >= blocksort.PICK_X[0])
    assert np.all(right[:, 0] >= 0.52) and np.all(right[:, 0] <= blocksort.PICK_X[1])
    for pts in (left, right, anywhere, starts("green"), starts("blue")):
        assert np.all((pts[:, 1] >= blocksort.PICK_Y[0]) & (pts[:, 1] <= blocksort.PICK_Y[1]))
    many = np.array([_cols(ep, "b_x", "b_y")[0] for ep in blocksort.generate("red", 40, seed=2)])
    assert (many[:, 0] < 0.5).any() and (many[:, 0] > 0.5).any()


def test_blocksort_held_starts_in_closed_gripper(sorts):
    for ep in sorts["blue-held"]:
        assert ep.action("k")[0] == 1
        assert ep.state("d_block")[0] <= blocksort.GRASP_RADIUS
        e0 = _cols(ep, "e_x", "e_y")[0]
        assert np.linalg.norm(e0 - np.asarray(blocksort.START_CENTRE)) <= blocksort.START_RADIUS
        assert ep.labels[0] == "sort_blue" and ep.meta["held"] is True
    for ep in sorts["blue"]:
        assert ep.action("k")[0] == 0 and ep.state("d_block")[0] > 0.1


def test_blocksort_seeded(sorts):
    a, b = blocksort.generate("green", 3, seed=4), blocksort.generate("green", 5, seed=4)
    for x, y in zip(a, b[:3], strict=True):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.actions, y.actions)
        assert x.labels == y.labels and x.meta == y.meta
    c = blocksort.generate("green", 3, seed=5)
    assert not np.array_equal(a[0].states[:5], c[0].states[:5])
    assert not np.array_equal(a[0].states[:5], a[1].states[:5])
    assert [ep.id for ep in a] == ["green_000", "green_001", "green_002"]
    assert blocksort.generate("red-left", 1, seed=0)[0].id == "red_left_000"


@pytest.mark.parametrize("bad", ["purple", "", "red-top", "red-held-left", "Red", "red-left-held", "redleft"])
def test_blocksort_bad_scenario(bad):
    with pytest.raises(ValueError, match="colour|region"):
        blocksort.parse_scenario(bad)
    with pytest.raises(ValueError):
        blocksort.simulate(bad, np.random.default_rng(0))


def test_blocksort_parse_scenario():
    assert blocksort.parse_scenario("red-right") == blocksort.Scenario("red", "right", False)
    assert blocksort.parse_scenario("green-held") == blocksort.Scenario("green", None, True)
    assert blocksort.parse_scenario("blue-left").name == "blue-left"


# ---------------------------------------------------------------------------------------------------
# pouring


def test_pour_shapes_steps_and_lengths(pours):
    for ep in pours["closed"]:
        assert ep.step_names() == [*pour.LID_STEPS, *pour.POUR_STEPS]
        assert 20.0 <= ep.t[-1] <= 40.0
    for ep in pours["open"]:
        assert ep.step_names() == list(pour.POUR_STEPS)
        assert ep.labels[0] == "reach_pitcher" and ep.meta["reach_pitcher_index"] == 0
    for ep in pours["closed"] + pours["open"]:
        assert ep.state_names == pour.STATE_NAMES and len(ep.state_names) == 10
        assert ep.action_names == ("v_x", "v_y", "v_z", "v_k")
        assert np.isfinite(ep.states).all() and np.isfinite(ep.actions).all()


def test_pour_histogram_sums_to_one_and_changes_only_when_tilting(pours):
    for ep in pours["closed"] + pours["open"]:
        h = _cols(ep, "n0", "n1", "n2")
        np.testing.assert_allclose(h.sum(axis=1), 1.0, atol=1e-12)
        labels = np.array(ep.labels)
        tilted = np.any(h != UPRIGHT, axis=1)
        assert tilted.sum() >= 5
        assert set(labels[tilted]) == {"pour"}
        np.testing.assert_array_equal(h[labels != "pour"], np.tile(UPRIGHT, (np.sum(labels != "pour"), 1)))
        assert h[labels == "pour"][:, 1].min() < 0.5  # the side normals tip out of the middle bin


def test_pour_only_after_lid_is_off(pours):
    for ep in pours["closed"]:
        h = _cols(ep, "n0", "n1", "n2")
        first_tilt = int(np.flatnonzero(np.any(h != UPRIGHT, axis=1))[0])
        lid_off = ep.meta["lid_off_index"]
        starts = ep.meta["step_starts"]
        assert starts["lift_lid"] <= lid_off <= starts["place_lid"]
        assert lid_off < ep.meta["reach_pitcher_index"] < first_tilt
        assert ep.labels[ep.meta["reach_pitcher_index"]] == "reach_pitcher"
        assert ep.labels[ep.meta["reach_pitcher_index"] - 1] == "release_lid"


def test_pour_with_lid_on_raises():
    with pytest.raises(pour.LidClosedError):
        pour.simulate("closed", np.random.default_rng(3), remove_lid=False)
    scene = pour.Scene(
        pitcher_base=np.array([0.5, 0.0, 0.0]),
        mug_base=np.array([0.5, 0.2, 0.0]),
        u=np.array([0.0, 1.0, 0.0]),
        e=np.array([0.3, 0.0, 0.3]),
    )
    with pytest.raises(pour.LidClosedError):
        scene.step(scene.e, pour.K_MAX, 0.3)
    open_scene = pour.Scene(
        pitcher_base=np.array([0.5, 0.0, 0.0]),
        mug_base=np.array([0.5, 0.2, 0.0]),
        u=np.array([0.0, 1.0, 0.0]),
        e=np.array([0.3, 0.0, 0.3]),
        lid=None,
    )
    with pytest.raises(pour.SimError):  # not holding the pitcher
        open_scene.step(open_scene.e, pour.K_MAX, 0.3)
    open_scene.step(open_scene.handle(), 0.0, 0.0)
    assert open_scene.held == "pitcher" and open_scene.k == pour.HANDLE_WIDTH
    open_scene.step(open_scene.e + [0, 0, 0.2], 0.0, 1.2)  # lid off: tilting is fine
    assert open_scene.histogram()[1] < 0.75


def test_pour_heights_fingers_and_velocities(pours):
    for ep in pours["closed"] + pours["open"]:
        assert np.all(_cols(ep, "h_g", "h_p", "h_m") >= 0)
        k = ep.state("k")
        assert np.all((k >= 0) & (k <= pour.K_MAX))
        labels = np.array(ep.labels)
        # fingers stop on the knob / handle, never close past them
        assert k[labels == "pour"].min() == pytest.approx(pour.HANDLE_WIDTH, abs=1e-12)
        expected_min = pour.KNOB_WIDTH if ep.meta["lid"] == "closed" else pour.HANDLE_WIDTH
        assert k.min() == pytest.approx(expected_min, abs=1e-12)
        np.testing.assert_allclose(ep.action("v_k")[:-1] * 0.1, np.diff(k), atol=1e-12)
        np.testing.assert_allclose(ep.action("v_z")[:-1] * 0.1, np.diff(ep.state("h_g")), atol=1e-12)
        assert np.all(ep.actions[-1] == 0)
        lifted = ep.state("h_p")[labels == "pour"]
        assert lifted.min() > ep.state("h_p")[0] + 0.03  # pours from above the table


def test_pour_placements_vary_and_seeded(pours):
    a = pour.generate("open", 2, seed=9)
    b = pour.generate("open", 2, seed=9)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.actions, y.actions)
        assert x.labels == y.labels and x.meta == y.meta
    c = pour.generate("open", 1, seed=10)[0]
    assert not np.array_equal(a[0].states[:5], c.states[:5])
    xy = np.array([ep.meta["pitcher_xy"] + ep.meta["mug_xy"] for ep in pours["closed"]])
    assert np.ptp(xy, axis=0).min() > 0.005
    assert [ep.id for ep in pours["closed"]] == ["closed_000", "closed_001", "closed_002", "closed_003"]
    with pytest.raises(ValueError, match="open"):
        pour.generate("ajar", 1, seed=0)


def test_pour_trim_to_open(pours):
    ep = pours["closed"][1]
    trimmed = pour.trim_to_open(ep)
    start = ep.meta["reach_pitcher_index"]
    assert trimmed.id == "trimmed_001" and trimmed.meta["trimmed_from"] == "closed_001"
    assert trimmed.labels[0] == "reach_pitcher" and trimmed.step_names() == list(pour.POUR_STEPS)
    assert len(trimmed) == len(ep) - start and trimmed.t[0] == 0.0
    np.testing.assert_array_equal(trimmed.states, ep.states[start:])
    with pytest.raises(ValueError):
        pour.trim_to_open(pours["open"][0])


# ---------------------------------------------------------------------------------------------------
# recording


def _read_mcap(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        out = [(sch, ch, msg, dec) for sch, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True)]
    return out


def test_mcap_round_trip(tmp_path):
    ep = blocksort.generate("red", 2, seed=3)[1]
    path = write_mcap(tmp_path / "demo.mcap", ep, domain="blocksort", start_time_s=BASE_EPOCH_S + 42.0)
    records = _read_mcap(path)
    counts = Counter(ch.topic for _, ch, _, _ in records)
    changes = [0] + [i for i in range(1, len(ep)) if ep.labels[i] != ep.labels[i - 1]]
    assert counts == {"/blocksort/state": len(ep), "/blocksort/action": len(ep), "/task/step": len(changes)}

    schemas = {ch.topic: sch for sch, ch, _, _ in records}
    assert schemas["/blocksort/state"].name == "itmcd_sim/msg/BlocksortState"
    assert schemas["/blocksort/action"].name == "itmcd_sim/msg/BlocksortAction"
    assert schemas["/task/step"].name == "std_msgs/msg/String"
    text = schemas["/blocksort/state"].data.decode()
    assert text.startswith("std_msgs/Header header\nfloat64 e_x\n")
    assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text
    assert all(sch.encoding == "ros2msg" and ch.message_encoding == "cdr" for sch, ch, _, _ in records)

    base_ns = int(round((BASE_EPOCH_S + 42.0) * 1e9))
    states = [(m, d) for _, ch, m, d in records if ch.topic == "/blocksort/state"]
    actions = [(m, d) for _, ch, m, d in records if ch.topic == "/blocksort/action"]
    steps = [(m, d) for _, ch, m, d in records if ch.topic == "/task/step"]
    for i, ((sm, s), (am, a)) in enumerate(zip(states, actions, strict=True)):
        stamp = s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec
        assert stamp == base_ns + round(ep.t[i] * 1e9)
        assert 0 < sm.log_time - stamp <= 2_000_000 and 0 < am.log_time - stamp <= 2_000_000
        assert [getattr(s, n) for n in ep.state_names] == list(ep.states[i])
        assert [getattr(a, n) for n in ep.action_names] == list(ep.actions[i])
    jitter = [sm.log_time - base_ns - round(ep.t[i] * 1e9) for i, (sm, _) in enumerate(states)]
    assert len(set(jitter)) > 10

    assert [d.data for _, d in steps] == [ep.labels[i] for i in changes]
    assert [m.log_time + 1_000_000 for m, _ in steps] == [base_ns + round(ep.t[i] * 1e9) for i in changes]
    # holding the latest step message at each header stamp gives the labels back
    step_times = np.array([m.log_time for m, _ in steps])
    for i, (_, s) in enumerate(states):
        stamp = s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec
        j = int(np.searchsorted(step_times, stamp, side="right")) - 1
        assert steps[j][1].data == ep.labels[i]


def test_mcap_pour_and_default_start(tmp_path):
    ep = pour.generate("open", 2, seed=1)[1]
    path = write_mcap(tmp_path / "p.mcap", ep, domain="pour")
    records = _read_mcap(path)
    state = next(d for _, ch, _, d in records if ch.topic == "/pour/state")
    assert state.header.stamp.sec == int(BASE_EPOCH_S) + 120  # demo index 1
    assert state.n1 == ep.state("n1")[0] and state.header.frame_id == "table"
    assert {ch.topic for _, ch, _, _ in records} == {"/pour/state", "/pour/action", "/task/step"}
    again = write_mcap(tmp_path / "q.mcap", ep, domain="pour")
    assert path.read_bytes() == again.read_bytes()  # reproducible files


def test_csv_round_trip(tmp_path):
    ep = blocksort.generate("blue-held", 1, seed=2)[0]
    path = write_csv(tmp_path / "d.csv", ep)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t", *ep.state_names, *ep.action_names, "label"]
    assert len(rows) == len(ep)
    np.testing.assert_array_equal([float(r["t"]) for r in rows], ep.t)
    np.testing.assert_array_equal([[float(r[n]) for n in ep.state_names] for r in rows], ep.states)
    np.testing.assert_array_equal([[float(r[n]) for n in ep.action_names] for r in rows], ep.actions)
    assert [r["label"] for r in rows] == ep.labels


def test_mapping(tmp_path):
    m = mapping("blocksort", blocksort.STATE_NAMES, blocksort.ACTION_NAMES, fmt="mcap", rate_hz=10.0)
    assert m["format"] == "itmcd.mapping/1"
    assert m["clock"] == {"rate_hz": 10.0, "time": "header", "max_gap_s": 0.5}
    assert [s["name"] for s in m["state"]] == list(blocksort.STATE_NAMES)
    assert [a["name"] for a in m["action"]] == list(blocksort.ACTION_NAMES)
    names = [e["name"] for e in m["state"] + m["action"]]
    assert len(names) == len(set(names)) == 14
    assert m["state"][0]["path"] == "/blocksort/state.e_x"
    assert {a["name"]: a.get("interpolate") for a in m["action"]} == {"de_x": None, "de_y": None, "k": "hold"}
    assert m["labels"] == {"path": "/task/step.data"}

    c = mapping("pour", pour.STATE_NAMES, pour.ACTION_NAMES, fmt="csv", rate_hz=10.0)
    assert [s["path"] for s in c["state"]] == list(pour.STATE_NAMES)
    assert all("interpolate" not in a for a in c["action"]) and c["labels"] == {"path": "label"}
    with pytest.raises(ValueError):
        mapping("pour", pour.STATE_NAMES, pour.ACTION_NAMES, fmt="bag", rate_hz=10.0)

    path = write_mapping(tmp_path / "m.yaml", m)
    text = path.read_text()
    assert text.startswith("format: itmcd.mapping/1\n")
    assert yaml.safe_load(text) == m
    assert write_mapping(tmp_path / "m2.yaml", m).read_text() == text


@pytest.mark.parametrize("fmt", ["mcap", "csv"])
def test_write_dataset(tmp_path, fmt):
    eps = blocksort.generate("red", 2, seed=1)
    out = tmp_path / "set"
    written = write_dataset(out, eps, domain="blocksort", fmt=fmt)
    assert sorted(p.name for p in written) == sorted(
        [f"red_000.{fmt}", f"red_001.{fmt}", "mapping.yaml", "episodes.yaml"]
    )
    index = yaml.safe_load((out / "episodes.yaml").read_text())
    assert [e["id"] for e in index["episodes"]] == ["red_000", "red_001"]
    assert index["episodes"][1]["steps"] == len(eps[1]) and index["episodes"][1]["seed"] == 1
    assert index["episodes"][0]["scenario"] == "red"
    assert index["episodes"][0]["step_names"] == ["grasp", "sort_red", "return"]
    m = yaml.safe_load((out / "mapping.yaml").read_text())
    assert m["labels"]["path"] == ("/task/step.data" if fmt == "mcap" else "label")
    before = (out / f"red_000.{fmt}").read_bytes()
    with pytest.raises(FileExistsError):
        write_dataset(out, eps, domain="blocksort", fmt=fmt)
    assert (out / f"red_000.{fmt}").read_bytes() == before
    assert not list(out.glob(".*.tmp"))
    with pytest.raises(ValueError):
        write_dataset(tmp_path / "dup", [eps[0], eps[0]], domain="blocksort", fmt=fmt)
