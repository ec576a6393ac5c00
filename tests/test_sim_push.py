"""The pushing domain (itmcd_cli.sim.reach, ``itmcd sim push``): seeded, its physics, its steps, its operators."""

from __future__ import annotations

import numpy as np
import pytest

from itmcd_cli import api
from itmcd_cli.errors import ItmcdError
from itmcd_cli.sim import DOMAINS, reach
from itmcd_cli.sim.recording import Episode

OPS = tuple(reach.OPERATORS)


@pytest.fixture(scope="module")
def eps() -> dict[str, list[Episode]]:
    return {sc: reach.generate(sc, 8, seed=21) for op in OPS for sc in (op, f"{op}-press")}


def _all(eps):
    return [ep for v in eps.values() for ep in v]


def _xy(ep, a, b):
    return np.column_stack([ep.state(a), ep.state(b)])


def test_registered_and_scenarios_parsed():
    assert DOMAINS["push"] is reach
    assert reach.parse_scenario("bob-press") == reach.Scenario("bob", "press")
    for bad in ("dave", "alice-pull", "alice-press-press", ""):
        with pytest.raises(ValueError, match="alice"):
            reach.parse_scenario(bad)


def test_seeded_and_per_index():
    a, b = reach.generate("carol-press", 3, seed=4), reach.generate("carol-press", 3, seed=4)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.states, y.states) and np.array_equal(x.actions, y.actions) and x.labels == y.labels
    c = reach.generate("carol-press", 2, seed=5)
    assert not np.array_equal(a[0].states[:20], c[0].states[:20])
    # demo i depends only on (seed, i)
    assert np.array_equal(reach.generate("carol-press", 1, seed=4)[0].states, a[0].states)
    assert [ep.id for ep in a] == ["carol_press_000", "carol_press_001", "carol_press_002"]


def test_shapes_and_features(eps):
    for ep in _all(eps):
        assert ep.state_names == reach.STATE_NAMES and ep.action_names == ("de_x", "de_y")
        assert np.allclose(np.diff(ep.t), 0.1) and np.isfinite(ep.states).all()
        e, o = _xy(ep, "e_x", "e_y"), _xy(ep, "o_x", "o_y")
        goal = np.asarray(ep.meta["goal"])
        np.testing.assert_allclose(ep.state("d_obj"), np.linalg.norm(e - o, axis=1), atol=1e-12)
        np.testing.assert_allclose(ep.state("d_goal"), np.linalg.norm(o - goal, axis=1), atol=1e-12)
        np.testing.assert_allclose(ep.state("d_home"), np.linalg.norm(e - np.asarray(reach.HOME), axis=1), atol=1e-12)
        np.testing.assert_allclose(ep.state("d_button"), np.linalg.norm(e - np.asarray(reach.BUTTON), axis=1),
                                   atol=1e-12)


def test_increments_equal_actions_exactly(eps):
    for ep in _all(eps):
        de = ep.actions
        np.testing.assert_array_equal(de[:-1], np.diff(_xy(ep, "e_x", "e_y"), axis=0))
        assert np.all(de[-1] == 0)


def test_object_moves_only_in_contact_and_then_with_the_gripper(eps):
    pushed = 0
    for ep in _all(eps):
        e, o = _xy(ep, "e_x", "e_y"), _xy(ep, "o_x", "o_y")
        do, de = np.diff(o, axis=0), np.diff(e, axis=0)
        rel = o[:-1] - e[:-1]
        dist = np.linalg.norm(rel, axis=1)
        towards = np.sum(de * rel, axis=1) > reach.PUSH_COS * dist * np.linalg.norm(de, axis=1)
        contact = (dist <= reach.CONTACT) & towards
        moved = np.any(do != 0, axis=1)
        assert np.array_equal(moved, contact & np.any(de != 0, axis=1))
        np.testing.assert_allclose(do[contact], de[contact], atol=1e-15, rtol=0)  # carried along (to rounding)
        assert np.all(do[~contact] == 0)                               # else exactly still
        lab = np.array(ep.labels[:-1])
        assert not np.any(moved[lab == "reach"])                       # reaching never touches it
        assert np.sum(moved[lab == "push"]) >= 10                      # pushing does
        pushed += int(moved.sum())
        assert ep.state("d_goal")[-1] <= 0.02                          # onto the goal
        assert ep.state("d_goal")[0] > 0.2
    assert pushed > 0


def test_plunger_follows_the_gripper_only_in_the_press_step(eps):
    for ep in _all(eps):
        e, btn = _xy(ep, "e_x", "e_y"), ep.state("btn")
        on = (np.abs(e[:, 0] - reach.BUTTON[0]) <= reach.BUTTON_HALF) & (e[:, 1] < reach.BUTTON[1])
        np.testing.assert_allclose(btn[on], np.minimum(reach.BUTTON[1] - e[on, 1], reach.BUTTON_TRAVEL), atol=1e-15)
        off = np.flatnonzero(~on[1:]) + 1
        np.testing.assert_allclose(btn[off], reach.BUTTON_LAG * btn[off - 1], atol=1e-15)
        lab = np.array(ep.labels)
        if ep.meta["subtask"] == "press":
            assert btn[lab == "press"].max() >= 0.025                  # pushed about 3 cm in
            assert btn[lab == "retract"].max() < 0.003                 # and let back up
        else:
            assert np.all(btn == 0)                                    # the base task never touches it


def test_steps_in_order_and_long_enough(eps):
    for sc, demos in eps.items():
        want = ["reach", "push", "press", "retract"] if sc.endswith("-press") else ["reach", "push", "retract"]
        for ep in demos:
            assert ep.step_names() == want, sc
            lab = np.array(ep.labels[:-1])
            for step in want:
                assert np.sum(lab == step) * 0.1 >= reach.MIN_STEP_S - 1e-9, (sc, step)
            assert 5.0 <= ep.t[-1] <= 30.0


def test_a_fast_operators_short_step_is_held_to_the_minimum():
    """bob's reach in demo set 178001 (push case 178's initial demos) came out 1.3 s long and the generator
    raised; it now stands still until the step has lasted MIN_STEP_S (every other demo set is unchanged:
    padding only where a step fell short)."""
    for ep in reach.generate("bob", 4, 178001):
        lab = np.array(ep.labels[:-1])
        for step in ("reach", "push", "retract"):
            assert np.sum(lab == step) * 0.1 >= reach.MIN_STEP_S - 1e-9, step


def _speed(ep):
    """Mean gripper speed while moving (m/s)."""
    v = np.linalg.norm(ep.actions[:-1], axis=1) * reach.RATE_HZ
    return float(v[v > 0.02].mean())


def _bow(ep, step="reach"):
    """Signed largest lateral deviation of a step's path from its chord, as a fraction of the chord."""
    lab = np.array(ep.labels)
    e = _xy(ep, "e_x", "e_y")[lab == step]
    chord = e[-1] - e[0]
    L = np.linalg.norm(chord)
    n = np.array([-chord[1], chord[0]]) / L
    dev = (e - e[0]) @ n
    return float(dev[np.argmax(np.abs(dev))] / L)


def _standoff(ep):
    lab = np.array(ep.labels)
    last = np.flatnonzero(lab == "reach")[-1]
    return float(ep.state("d_obj")[last])


def test_operators_differ_in_style(eps):
    speed = {op: np.mean([_speed(ep) for ep in eps[op]]) for op in OPS}
    dur = {op: np.mean([ep.t[-1] for ep in eps[op]]) for op in OPS}
    bow = {op: np.mean([_bow(ep) for ep in eps[op]]) for op in OPS}
    standoff = {op: np.mean([_standoff(ep) for ep in eps[op]]) for op in OPS}
    # pace: bob fast, carol slow (durations x0.65 .. x1.45 of alice's)
    assert speed["bob"] > 1.3 * speed["alice"] > 1.3 * 1.3 * speed["carol"]
    assert dur["bob"] < 0.8 * dur["alice"] < 0.8 * 0.8 * dur["carol"]
    # curvature: bob bows to the left of the stroke, carol to the right, alice nearly straight
    assert bow["bob"] > 0.08 and bow["carol"] < -0.05 and abs(bow["alice"]) < 0.05
    # bob stops further behind the object before pushing
    assert standoff["bob"] > standoff["alice"] + 0.02 > standoff["carol"] + 0.02


def test_physics_identical_for_every_operator(eps):
    """Replaying any operator's gripper path through the physics gives back its object and plunger exactly."""
    for ep in _all(eps):
        o, _, btn = reach.physics(_xy(ep, "e_x", "e_y"), np.asarray(ep.meta["object_start"]))
        np.testing.assert_array_equal(o, _xy(ep, "o_x", "o_y"))
        np.testing.assert_array_equal(btn, ep.state("btn"))


def test_api_simulate_and_user_init(tmp_path):
    rec = api.simulate("push", "alice", n=2, seed=0, out=tmp_path / "rec", fmt="csv")
    assert sorted(p.name for p in rec.glob("*.csv")) == ["alice_000.csv", "alice_001.csv"]
    ds = api.ingest(sorted(rec.glob("*.csv")), mapping=rec / "mapping.yaml", out=tmp_path / "demos")
    assert ds.demoset.label_names is not None and set(ds.demoset.label_names) >= {"reach", "push", "retract"}
    model = api.init(ds.out, out=tmp_path / "m", name="P", task="data/push/tasks/push.yaml", refine=False)
    assert [nd.name for nd in model.model.nodes] == ["reach", "push", "retract"]
    with pytest.raises(ItmcdError, match="--scenario.*alice") as exc:
        api.simulate("push", "dave", n=1, seed=0, out=tmp_path / "bad")
    assert "--scenario" in str(exc.value)
