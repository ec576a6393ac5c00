"""Closed-loop execution: a hand-built block-sorting model that must succeed and one that must time out;
report.json against its schema; `itmcd rollout` and `itmcd track` bad input (exit 2, one line, nothing written)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from itmcd_cli import api
from itmcd_cli.io.model_file import write_model
from itmcd_cli.model.execute import execute
from itmcd_cli.model.task import Dynamics, Features, Model, Node, Policy
from itmcd_cli.model.tracking import Tracker
from itmcd_cli.sim import blocksort as bs
from itmcd_cli.sim.env import BlockSortEnv

ROOT = Path(__file__).resolve().parents[1]
NAMES = bs.STATE_NAMES
IX = {nm: i for i, nm in enumerate(NAMES)}


def weights(const: float = 0.0, **coef) -> np.ndarray:
    """Classifier weights over phi = [1, s] (features: mean 0, scale 1)."""
    w = np.zeros(len(NAMES) + 1)
    w[0] = const
    for nm, c in coef.items():
        w[1 + IX[nm]] = c
    return w


def go_to(target, k: float, gain: float = 0.3, follow_block: bool = False) -> Policy:
    """de = gain (target - e) (target the block when ``follow_block``), gripper command k."""
    K = np.zeros((3, len(NAMES)))
    K[0, IX["e_x"]] = K[1, IX["e_y"]] = -gain
    kk = np.array([0.0, 0.0, k])
    if follow_block:
        K[0, IX["b_x"]] = K[1, IX["b_y"]] = gain
    else:
        kk[:2] = gain * np.asarray(target)
    return Policy(K, kk, 1e-6 * np.eye(3))


def dynamics(carry: bool) -> Dynamics:
    n = len(NAMES)
    B = np.zeros((n, 3))
    B[0, 0] = B[1, 1] = 1.0
    if carry:
        B[2, 0] = B[3, 1] = 1.0
    Sig = np.diag([1e-6] * 7 + [1e-3] * 4)
    return Dynamics(np.eye(n), B, Sig)


def hand_model(return_to=bs.START_CENTRE, name="hand") -> Model:
    """grasp (reach the block, open) -> sort_red (closed, to the red bin) -> return (open, to ``return_to``)."""
    nodes = (
        Node(0, "grasp", weights(-5.0), weights(12.0, d_block=-2000.0), dynamics(False),
             go_to(None, 0.0, follow_block=True)),
        Node(1, "sort_red", weights(-3.0, d_red=30.0), weights(12.0, d_red=-2000.0), dynamics(True),
             go_to(bs.BIN_CENTRES["red"], 1.0)),
        Node(2, "return", weights(5.0), weights(-20.0), dynamics(False), go_to(return_to, 0.0)),
    )
    feats = Features(np.zeros(len(NAMES)), np.ones(len(NAMES)))
    return Model(name, NAMES, bs.ACTION_NAMES, feats, nodes, ((0, 1), (1, 2)), (0,), rate_hz=bs.RATE_HZ)


def test_hand_built_model_succeeds():
    eps = execute(hand_model(), BlockSortEnv(), "red", range(10))
    assert [e.end for e in eps] == ["success"] * 10
    for e in eps:
        runs = [int(p) for i, p in enumerate(e.phase) if i == 0 or e.phase[i - 1] != p]
        assert runs == [0, 1, 2], runs  # grasp, sort, return: the FSA walked in order
        assert e.steps < BlockSortEnv().max_steps


def test_hand_built_model_that_returns_elsewhere_times_out():
    eps = execute(hand_model(return_to=(0.9, 0.1)), BlockSortEnv(time_limit_s=20.0), "red", range(3))
    assert [e.end for e in eps] == ["timeout"] * 3
    assert all(e.steps == 200 for e in eps)


def test_a_model_for_red_fails_on_green():
    """The red model sorts a green block into the red bin: never a success."""
    eps = execute(hand_model(), BlockSortEnv(time_limit_s=20.0), "green", range(3))
    assert not any(e.success for e in eps)


def test_lost_when_no_node_explains_a_step():
    eps = execute(hand_model(), BlockSortEnv(), "red", [0], lost_threshold=1e9)
    assert eps[0].end == "lost" and eps[0].lost_at == 0


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("m")
    write_model(d / "model.yaml", hand_model())
    return d / "model.yaml"


def test_rollout_report_matches_its_schema(model_file, tmp_path):
    res = api.rollout(model_file, scenario="red", n=3, seed=5, out=tmp_path / "ro")
    doc = json.loads((tmp_path / "ro" / "report.json").read_text())
    schema = json.loads((ROOT / "schemas" / "rollout.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(doc)
    assert doc["success_rate"] == 1.0 == res.success_rate
    assert [e["seed"] for e in doc["episodes"]] == [5, 6, 7]
    assert {"tool", "version", "command", "inputs"} <= set(doc["provenance"])
    assert doc["provenance"]["libraries"]["numpy"] == np.__version__
    for e in doc["episodes"]:
        assert (tmp_path / "ro" / e["timeline"]).stat().st_size > 0
        z = np.load(tmp_path / "ro" / f"episode_{e['seed']}.npz")
        assert z["states"].shape == (e["steps"] + 1, len(NAMES)) and z["phase"].shape == (e["steps"],)
    # the schema can fail
    bad = dict(doc, episodes=[dict(doc["episodes"][0], end="crashed")])
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft202012Validator(schema).validate(bad)


def run(*args):
    env = {k: v for k, v in os.environ.items() if k != "ITMCD_DEBUG"}
    return subprocess.run([sys.executable, "-m", "itmcd_cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300)


def test_rollout_unknown_scenario(model_file, tmp_path):
    r = run("rollout", "--model", model_file, "--scenario", "purple", "--n", "1", "--out", tmp_path / "o")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--scenario" in r.stderr and "purple" in r.stderr
    assert not (tmp_path / "o").exists() and list(tmp_path.iterdir()) == []


def test_rollout_model_with_other_state_names(tmp_path):
    m = hand_model()
    m = m.with_(state_names=("x",) + NAMES[1:])
    write_model(tmp_path / "model.yaml", m)
    r = run("rollout", "--model", tmp_path / "model.yaml", "--scenario", "red", "--out", tmp_path / "o")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(tmp_path / "model.yaml") in r.stderr and "$.state_names" in r.stderr
    assert not (tmp_path / "o").exists()


def test_rollout_unknown_sim_and_existing_output(model_file, tmp_path):
    r = run("rollout", "--model", model_file, "--sim", "kitchen", "--scenario", "red", "--out", tmp_path / "o")
    assert r.returncode == 2 and "--sim" in r.stderr and not (tmp_path / "o").exists()
    (tmp_path / "o").mkdir()
    r = run("rollout", "--model", model_file, "--scenario", "red", "--n", "1", "--out", tmp_path / "o")
    assert r.returncode == 2 and "already exists" in r.stderr and list((tmp_path / "o").iterdir()) == []


def test_rollout_cli_prints_episodes(model_file, tmp_path):
    r = run("rollout", "--model", model_file, "--scenario", "red", "--n", "2", "--seed", "1", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    assert "success rate 1.00" in r.stdout and r.stdout.count("success ") >= 2


def test_track_cli_json_and_bad_input(tmp_path):
    model = ROOT / "data" / "example" / "model.yaml"
    demos = ROOT / "data" / "example" / "demos"
    r = run("track", "--model", model, demos, "--json")
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert rows and {"demo", "t", "phase", "filtered", "predicted_p", "term", "loglik"} <= set(rows[0])
    assert all(abs(sum(x["filtered"]) - 1) < 1e-9 for x in rows)
    r = run("track", "--model", model, ROOT / "data" / "sample" / "csv" / "red_000.csv")  # a recording, no mapping
    assert r.returncode == 2 and "--mapping" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("track", "--model", model, ROOT / "data" / "sample" / "csv" / "red_000.csv", "--mapping",
            ROOT / "data" / "sample" / "csv" / "mapping.yaml")  # the example model has other state names
    assert r.returncode == 2 and "$.state_names" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_track_into_a_closed_pipe_stops_quietly():
    """`itmcd track ... | head`: the reader has gone away; no 'internal error', the shell's broken-pipe status."""
    env = {k: v for k, v in os.environ.items() if k != "ITMCD_DEBUG"}
    p = subprocess.Popen([sys.executable, "-m", "itmcd_cli", "track", "--model", str(ROOT / "data" / "example" /
                          "model.yaml"), str(ROOT / "data" / "example" / "demos")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # before the command has started writing (it takes ~1 s to import): every write fails
    err = p.stderr.read().decode()
    assert p.wait(timeout=300) == 141 and "error" not in err, err


def test_action_limits_clip_to_the_training_range_and_threshold_binary_channels():
    from itmcd_cli.model.execute import ActionLimits

    lim = ActionLimits.of([np.array([[0.01, -0.02, 0.0], [0.03, 0.0, 1.0]]), np.array([[-0.01, 0.02, 1.0]])])
    assert lim.binary.tolist() == [False, False, True]
    assert np.allclose(lim.low, [-0.01, -0.02, 0.0]) and np.allclose(lim.high, [0.03, 0.02, 1.0])
    big = lim.apply(np.array([0.5, -0.5, 0.8]))   # slowed to the top speed in its direction, then clipped
    assert big[2] == 1.0 and np.all(big <= lim.high) and np.all(big >= lim.low)
    assert np.linalg.norm(big[:2] / lim.scale[:2]) <= lim.speed + 1e-9 and big[0] < 0.03   # not the per-channel clip
    assert np.allclose(lim.apply(np.array([0.0, 0.01, 0.49])), [0.0, 0.01, 0.0])
    assert np.allclose(lim.apply(np.array([0.0, 0.0, 1.3])), [0.0, 0.0, 1.0])


def test_executed_actions_stay_in_the_demos_range_and_gripper_commands_are_binary():
    """A fast hand-built model (gain 0.9: steps far beyond the demonstrator's) with a 0.8 / 0.2 gripper mean:
    with limits from the demonstrator's recordings every executed action is in their range and k is 0 or 1;
    without, it is not (so this test can fail)."""
    from itmcd_cli.model.execute import ActionLimits

    base = hand_model()
    nodes = []
    for nd, k in zip(base.nodes, (0.2, 0.8, 0.2), strict=True):
        pol = go_to(None, k, gain=0.9, follow_block=True) if nd.name == "grasp" else go_to(
            bs.BIN_CENTRES["red"] if nd.name == "sort_red" else bs.START_CENTRE, k, gain=0.9)
        nodes.append(Node(nd.id, nd.name, nd.init, nd.term, nd.dynamics, pol))
    model = base.with_(nodes=tuple(nodes))
    demos = bs.generate("red", 3, seed=0)
    lim = ActionLimits.of(d.actions for d in demos)
    assert lim.binary.tolist() == [False, False, True]
    ep = execute(model, BlockSortEnv(time_limit_s=10.0), "red", [0], limits=lim)[0]
    acts = ep.actions
    assert np.all(acts >= lim.low - 1e-12) and np.all(acts <= lim.high + 1e-12)
    assert set(np.unique(acts[:, 2])) <= {0.0, 1.0}
    raw = execute(model, BlockSortEnv(time_limit_s=10.0), "red", [0])[0].actions
    assert np.abs(raw[:, :2]).max() > lim.high[:2].max() or not set(np.unique(raw[:, 2])) <= {0.0, 1.0}


def test_rollout_report_records_the_action_limits(model_file, tmp_path):
    ds = api.simulate("blocksort", "red", n=2, seed=0, out=tmp_path / "rec", fmt="csv")
    demos = api.ingest(sorted(Path(ds).glob("*.csv")), mapping=Path(ds) / "mapping.yaml", out=tmp_path / "d").out
    res = api.rollout(model_file, scenario="red", n=1, seed=0, out=tmp_path / "ro", demos=demos, pictures=False)
    lim = res.report["action_limits"]
    assert lim["k"] == {"low": 0.0, "high": 1.0, "binary": True} and lim["de_x"]["binary"] is False
    raw = api.rollout(model_file, scenario="red", n=1, seed=0, out=tmp_path / "raw", demos=demos, pictures=False,
                      raw_actions=True)
    assert raw.report["action_limits"] is None


def test_action_change_is_limited_to_the_demonstrators():
    """From rest, a far target's action grows by at most the largest consecutive change of the training
    actions (a step-change in velocity is not something the demonstrator did); without ``previous`` it is not."""
    from itmcd_cli.model.execute import ActionLimits

    acts = [np.array([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.01, 0.0, 1.0], [0.01, 0.0, 1.0]])]
    lim = ActionLimits.of(acts)
    a = lim.apply(np.array([0.01, 0.0, 1.0]), previous=np.zeros(3))
    assert np.isclose(a[0], 0.005) and a[2] == 1.0
    assert np.isclose(lim.apply(np.array([0.01, 0.0, 1.0]))[0], 0.01)


def test_a_movement_starts_as_slowly_as_the_demonstrator_s():
    """The demonstrator's strokes start from rest with a minimum-jerk speed profile. With the model given,
    ActionLimits has a ramp: k steps after a hand-over the executed speed is at most the fastest the
    demonstrator moved k steps after standing still (here well below its top speed for the first steps);
    without it the executor reaches the top speed within a few steps of each hand-over (so this can fail)."""
    from itmcd_cli.model.execute import ActionLimits

    m = hand_model()
    demos = bs.generate("red", 4, seed=2)
    ramped = ActionLimits.of((d.actions for d in demos), m)
    flat = ActionLimits.of(d.actions for d in demos)
    assert flat.ramp is None and ramped.ramp is not None
    assert ramped.ramp[0] < 0.5 * ramped.speed and np.all(ramped.ramp <= ramped.speed)

    def early_excess(lim):
        """max over each node's first 4 steps of executed speed / ramp[k] (k steps since the hand-over)."""
        ep = execute(m, BlockSortEnv(), "red", [0], limits=lim)[0]
        sp = np.linalg.norm(np.where(lim.binary, 0.0, ep.actions[:-1] / lim.scale), axis=1)
        starts = np.flatnonzero(np.r_[True, np.diff(ep.phase) != 0])
        return ep, max(sp[a + k] / ramped.ramp[k] for a in starts for k in range(4) if a + k < len(sp))

    ep, excess = early_excess(ramped)
    assert ep.success and excess <= 1.0 + 1e-9
    assert early_excess(flat)[1] > 1.5


def test_a_node_hands_over_only_once_it_has_converged():
    """The grasp node's termination fires everywhere (the predictive proposes sort_red from step 1): acting on
    the predictive's argmax would close the gripper at the start; the executor keeps reaching until grasp's
    commanded step is within its dynamics' noise, i.e. at the block, and the episode succeeds."""
    from itmcd_cli.model.execute import converged

    m = hand_model()
    early = [replace(nd, term=weights(20.0)) if nd.name == "grasp" else nd for nd in m.nodes]
    m = m.with_(nodes=tuple(early))
    s = BlockSortEnv().reset("red", 0)
    assert not converged(m, 0, s, m.nodes[0].policy.K @ s + m.nodes[0].policy.k)
    ep = execute(m, BlockSortEnv(), "red", [0])[0]
    first_sort = int(np.argmax(ep.phase == 1))
    assert ep.success and np.linalg.norm(ep.states[first_sort, :2] - ep.states[first_sort, 2:4]) < bs.GRASP_RADIUS


def test_the_successor_is_the_child_the_model_most_probably_enters():
    """grasp -> sort_red | sort_blue: the colour is in the sorts' initiations (as a correction's choice refit
    learns it), their terminations are colour-blind and sort_blue's is unsure at its own bin (log sigma -3; on
    block-sorting data the one the correction taught is). The executor hands over by the model's probability
    of entering each child, W_ij sigma_j(s) (docs/choices.md 35), so a red and a blue block both end in their
    bins; weighing in each child's termination where its controller leads (the rule before) would send the
    blue block to the red bin."""
    from itmcd_cli.model.execute import successor

    g = go_to(None, 0.0, follow_block=True)
    nodes = (
        Node(0, "grasp", weights(-5.0), weights(12.0, d_block=-2000.0), dynamics(False), g),
        Node(1, "sort_red", weights(-1.4, r=2.0, b=-2.0), weights(31.0, e_x=-60.0), dynamics(True),
             go_to(bs.BIN_CENTRES["red"], 1.0)),        # terminates at the left (red) bin
        Node(2, "sort_blue", weights(-1.4, r=-2.0, b=2.0), weights(-51.0, e_x=60.0), dynamics(True),
             go_to(bs.BIN_CENTRES["blue"], 1.0)),       # at the right (blue) bin, sigma 0.05
        Node(3, "return", weights(5.0), weights(-20.0), dynamics(False), go_to(bs.START_CENTRE, 0.0)),
    )
    feats = Features(np.zeros(len(NAMES)), np.ones(len(NAMES)))
    m = Model("two", NAMES, bs.ACTION_NAMES, feats, nodes, ((0, 1), (0, 2), (1, 3), (2, 3)), (0,), rate_hz=bs.RATE_HZ)
    W = Tracker(m).filter.W
    for colour, want in (("red", 1), ("blue", 2)):
        env = BlockSortEnv()
        s = env.reset(colour, 0)
        at_block = s.copy()
        at_block[:2] = s[2:4]
        assert successor(m, W, 0, at_block) == want
        # the rule before: sigma_j(s) times j's termination at its bin

        def before(j, at_block=at_block):
            end = at_block.copy()
            end[:2] = bs.BIN_CENTRES["red" if j == 1 else "blue"]
            phi = m.features.phi
            return -np.logaddexp(0, -nodes[j].init @ phi(at_block[None])[0]) - np.logaddexp(
                0, -nodes[j].term @ phi(end[None])[0])

        assert max((1, 2), key=before) == 1, colour  # red for both colours
        eps = execute(m, BlockSortEnv(), colour, range(3))
        assert [e.end for e in eps] == ["success"] * 3, colour


def _sorts(tight: str | None = None, start_sort: bool = False) -> Model:
    """grasp -> sort_red | sort_green -> return (START -> grasp, and -> sort_green when ``start_sort``): the
    colour in the sorts' initiations; the sort named ``tight`` (if any) has the same dynamics as the other with a 1e4
    times smaller noise on the positions, so it explains any carry better than the other does (by ~18 nats a
    step); sort_red's controller is slow (gain 0.05: a carry of ~100 steps)."""
    def sort(i, name, colour, gain):
        d = dynamics(True)
        if name == tight:
            d = Dynamics(d.A, d.B, np.diag(np.r_[np.full(4, 1e-10), np.diag(d.Sigma)[4:]]))
        w = weights(-1.4, r=2.0 if colour == "red" else -2.0, g=2.0 if colour == "green" else -2.0)
        return Node(i, name, w, weights(-20.0), d, go_to(bs.BIN_CENTRES[colour], 1.0, gain=gain))

    nodes = (
        Node(0, "grasp", weights(-5.0), weights(12.0, d_block=-2000.0), dynamics(False),
             go_to(None, 0.0, follow_block=True)),
        sort(1, "sort_red", "red", 0.05),
        sort(2, "sort_green", "green", 0.3),
        Node(3, "return", weights(5.0), weights(-20.0), dynamics(False), go_to(bs.START_CENTRE, 0.0)),
    )
    feats = Features(np.zeros(len(NAMES)), np.ones(len(NAMES)))
    return Model("sorts", NAMES, bs.ACTION_NAMES, feats, nodes, ((0, 1), (0, 2), (1, 3), (2, 3)),
                 (0, 2) if start_sort else (0,), rate_hz=bs.RATE_HZ)


def test_the_acting_node_is_kept_while_it_explains_its_own_steps():
    """sort_red carries a red block; sort_green explains every one of those steps better (a tighter noise),
    so the tracker's probability of sort_red underflows to 0 within the carry, yet sort_red's own emission of
    each step stays far above the lost threshold. The executor keeps the node it acts with (docs/choices.md
    36): leaving it whenever the tracker ruled it out (the rule before) handed the red block to sort_green."""
    m = _sorts(tight="sort_green")
    ep = execute(m, BlockSortEnv(), "red", [0], lost_threshold=-100.0)[0]
    assert ep.success and 2 not in ep.phase
    # the tracker did rule sort_red out during the carry: the rule before would have switched
    tr = Tracker(m, demonstrated=False)
    tr.reset()
    ruled_out = []
    for t in range(ep.steps):
        s = ep.states[t]
        if ep.phase[t] == 1:
            ruled_out.append(tr.predict(s)[1] == 0.0)
        tr.update(s, ep.actions[t], ep.states[t + 1])
    assert any(ruled_out)


def test_the_acting_node_is_left_when_it_does_not_explain_its_step():
    """A green block on the table, and START's choice wrongly favours sort_green (it may start holding
    the block): its dynamics carry the block with the gripper, the block stays put, and sort_green's own
    emission of that step is far below the lost threshold, so the executor leaves it for the tracker's most
    probable phase (grasp) and the episode succeeds; without a threshold it never leaves sort_green."""
    m = _sorts(start_sort=True)
    nodes = list(m.nodes)
    nodes[2] = replace(nodes[2], init=weights(3.0, g=2.0))  # START's argmax: sort_green for a green block
    m = m.with_(nodes=tuple(nodes))
    ep = execute(m, BlockSortEnv(), "green", [0], lost_threshold=-100.0)[0]
    assert ep.phase[0] == 2 and 0 in ep.phase and ep.success
    stuck = execute(m, BlockSortEnv(time_limit_s=20.0), "green", [0])[0]
    assert not stuck.success and 0 not in stuck.phase


def test_goal_regression_rarely_lets_a_chance_column_in():
    """Where a grasp ends is the block's x (4 mm landing noise); next to it, the block's y and three colour
    channels that vary by +-0.05 (one colour). Over 300 draws of 6 segments the partial-F rule (5%,
    Bonferroni) adds one of those four columns in at most 10% and never misses the block's x; forward
    selection by leave-one-segment-out (its rule before) added one in ~60% (it puts the gripper beside the
    block for other shades of the colour). With 4 segments at most one column can enter."""
    from itmcd_cli.model.dynamics import goal_regression

    rng = np.random.default_rng(1)
    for n, most in ((6, 0.10), (4, 0.0)):
        spurious = 0
        for _ in range(300):
            X = np.c_[rng.uniform(0.1, 0.9, n), rng.uniform(0.2, 0.4, n), 0.85 + rng.normal(0, 0.05, (n, 3))]
            coef, _c0 = goal_regression(X, X[:, 0] + rng.normal(0, 0.004, n))
            assert coef[0] != 0.0
            spurious += bool(np.any(coef[1:] != 0.0))
        assert spurious / 300 <= most, (n, spurious)


def test_goal_regression_keeps_chance_columns_out_of_every_goal_of_a_model_but_not_a_tracked_channel():
    """A sort primitive's 5 segments end where the demonstrator dropped the block (the bin's centre +- 3 cm),
    next to 3 colour channels of one colour. One regression at 5% (Bonferroni over its columns) lets a shade in
    now and then; a model executes 6 such goals (3 nodes x 2 moving actions), and one chance column in any of
    them sends the gripper beside the bin (rollout rounds 14 and 16). With ``family=6`` a model holds one about
    as rarely as one goal did. A goal that tracks a channel (a grasp ends at the block's y, coefficient 1) keeps
    the one-goal level: weak evidence from 4 segments lets it in as often as before, where the same evidence
    for another coefficient (-1.5) now rarely suffices."""
    from itmcd_cli.model.dynamics import goal_regression

    rng = np.random.default_rng(3)
    models, per_goal = [0, 0], 0
    for _ in range(300):
        hit = [False, False]
        for _goal in range(6):
            X = 0.85 + rng.normal(0, 0.05, (5, 3))
            y = 0.6 + rng.uniform(-0.03, 0.03, 5)
            for f, family in enumerate((1, 6)):
                coef, _c0 = goal_regression(X, y, family)
                hit[f] |= bool(np.any(coef != 0.0))
                per_goal += f == 0 and bool(np.any(coef != 0.0))
        models = [m + h for m, h in zip(models, hit, strict=True)]
    assert per_goal / 1800 <= 0.08
    assert models[0] / 300 > 0.12          # at one goal's level, a model holds a chance column often
    assert models[1] / 300 <= 0.08         # at the model's level, as rarely as one goal did
    entered = {1.0: [0, 0], -1.5: [0, 0]}
    for _ in range(300):
        X = np.c_[rng.uniform(0.2, 0.4, 4), 0.85 + rng.normal(0, 0.05, (4, 3))]
        for slope, counts in entered.items():
            y = slope * X[:, 0] + rng.normal(0, 0.02, 4)
            for f, family in enumerate((1, 6)):
                counts[f] += goal_regression(X, y, family)[0][0] != 0.0
    assert entered[1.0][1] >= 0.9 * entered[1.0][0] > 0      # a tracked channel: as often at the model's level
    assert entered[-1.5][1] <= 0.5 * entered[-1.5][0]        # another coefficient needs the model's level


def test_goal_regression_selects_the_context_channel_that_predicts_the_end():
    """4 segments, 5 context channels: where the gripper ends is the block's x (plus landing noise); forward
    selection finds it, and a goal that does not depend on the context stays a constant (a full
    least-squares fit would interpolate the 4 points with any 3 columns)."""
    from itmcd_cli.model.dynamics import goal_regression

    rng = np.random.default_rng(0)
    X, new = rng.uniform(0, 1, (4, 5)), rng.uniform(0, 1, (50, 5))
    coef, c0 = goal_regression(X, X[:, 2] + rng.normal(0, 0.002, 4))
    assert np.max(np.abs(new @ coef + c0 - new[:, 2])) < 0.03
    coef, c0 = goal_regression(X, 0.6 + rng.normal(0, 0.002, 4))
    assert np.max(np.abs(new @ coef + c0 - 0.6)) < 0.03
    full = np.linalg.lstsq(np.c_[X, np.ones(4)], 0.6 + rng.normal(0, 0.002, 4), rcond=None)[0]
    assert np.max(np.abs(np.c_[new, np.ones(50)] @ full - 0.6)) > 0.03   # what selection avoids


def test_segment_policy_drives_the_gripper_to_the_block():
    """The goal-directed fit (starhmm.segment_policies under the dynamics likelihood) on simulated grasp segments:
    its closed loop from new starts ends within the grasp radius of the block; the plain least-squares policy
    of the same segments does not (so this test can fail)."""
    from itmcd_cli.model import dynamics as dy
    from itmcd_cli.model import starhmm

    demos = bs.generate("red", 12, seed=3)
    steps, paths = [], []
    for d in demos:
        st = starhmm.Steps(d.states[:-1], d.actions[:-1], d.states[1:], np.zeros((len(d.states) - 1, 1)))
        steps.append(st)
        paths.append(np.array([0 if lab == "grasp" else 1 for lab in d.labels[:-1]]))
    S, A = np.vstack([st.S for st in steps]), np.vstack([st.A for st in steps])
    S1, P = np.vstack([st.S1 for st in steps]), np.concatenate(paths)
    scales = starhmm.Scales.of(steps, starhmm.DEFAULT_HYPER)
    nodes = []
    for q in (0, 1):
        w = (P == q).astype(float)
        dyn = dy.fit_dynamics(S, A, S1, w, floor=scales.floor, ridge=0.01, offset=False, col_scale=scales.col_scale)
        nodes.append(Node(q, f"n{q}", np.zeros(12), np.zeros(12), dyn, None))
    goal = starhmm.segment_policies(nodes, [0], steps, paths, scales, {"ridge": 0.01})[0].policy
    plain = scales.policy(S, A, (P == 0).astype(float), 0.01)

    def final_distance(pol):
        out = []
        for sd in range(100, 110):
            env = BlockSortEnv()
            s = env.reset("red", sd)
            for _ in range(150):
                a = pol.K @ s + pol.k
                a[:2] = np.clip(a[:2], -0.03, 0.03)
                s = env.step(np.r_[a[:2], 0.0])
            out.append(s[IX["d_block"]])
        return np.array(out)

    assert np.all(final_distance(goal) < bs.GRASP_RADIUS)
    assert np.median(final_distance(plain)) > bs.GRASP_RADIUS


# ---------------------------------------------------------------- calibrating 'lost' on held-out demos


def _chain_demos(noise_scale: float = 1.0, n: int = 4, seed: int = 0):
    """Demos of the known 3-node chain (sample.example_chain); ``noise_scale`` widens the last demo's dynamics
    noise (an operator the others do not predict)."""
    from itmcd_cli.model import starhmm
    from itmcd_cli.model.demos import Demo
    from itmcd_cli.model.sample import example_chain, sample_demo

    chain = example_chain()
    st = starhmm.fsa_structure(chain)
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n):
        wide = tuple(replace(nd, dynamics=replace(nd.dynamics, Sigma=nd.dynamics.Sigma * noise_scale ** 2))
                     for nd in chain.nodes)
        m = chain if i < n - 1 else chain.with_(nodes=wide)
        s, a, _ = sample_demo(m, st, np.array([0.0, 0.0]), 300, rng, stop_at=2)
        demos.append(Demo(f"d{i}", np.arange(len(s)) * 0.05, s, a))
    return chain, demos


def test_heldout_worst_step_refits_each_node_without_the_demo():
    """Against a direct computation: per demo, each node's dynamics fitted by the single-node least squares on
    the other demos' Viterbi steps of that node; then the demo's worst best-node step."""
    from itmcd_cli.model import dynamics, starhmm
    from itmcd_cli.model.execute import heldout_lowest_best_emission

    chain, demos = _chain_demos()
    hyper = starhmm.hyper_of(chain)
    steps = starhmm.prepare(chain, demos)
    paths = [p for p, _ in starhmm.viterbi(chain.nodes, starhmm.fsa_structure(chain), steps)]
    scales = starhmm.Scales.of(steps, hyper)
    worst = np.inf
    for d in range(len(demos)):
        others = [j for j in range(len(demos)) if j != d]
        S, A, S1 = (np.vstack([getattr(steps[j], f) for j in others]) for f in ("S", "A", "S1"))
        lab = np.concatenate([paths[j] for j in others])
        dyns = [dynamics.fit_dynamics(S, A, S1, (lab == q).astype(float), floor=scales.floor, ridge=hyper["ridge"],
                                      offset=hyper["offset"], col_scale=scales.col_scale) or nd.dynamics
                for q, nd in enumerate(chain.nodes)]
        st = steps[d]
        worst = min(worst, float(dynamics.log_emission(dyns, st.S, st.A, st.S1).max(axis=1).min()))
    assert heldout_lowest_best_emission(chain, demos) == pytest.approx(worst, rel=1e-9, abs=1e-9)


def test_lost_calibration_reaches_below_a_demo_the_others_do_not_predict():
    """A last demo with 4x the dynamics noise: in sample the (true) model scores its steps as they are; its
    nodes refitted on the other demos score them no better, and the calibration is the smaller of the two.
    With the noisy demo left out of the set entirely, the calibration is much higher: it is that demo's
    worst step which sets it."""
    from itmcd_cli.model.execute import heldout_lowest_best_emission, lost_calibration, lowest_best_emission

    chain, demos = _chain_demos(noise_scale=4.0)
    cal = lost_calibration(chain, demos)
    assert cal == min(lowest_best_emission(chain, demos), heldout_lowest_best_emission(chain, demos))
    assert heldout_lowest_best_emission(chain, demos) < lowest_best_emission(chain, demos[:-1])
    assert lost_calibration(chain, demos[:-1]) > cal + 10.0


def test_rollout_threshold_is_the_calibration_minus_the_margin(model_file, tmp_path):
    from itmcd_cli.io.demoset import read_demoset
    from itmcd_cli.io.model_file import read_model
    from itmcd_cli.model.execute import lost_calibration

    ds = api.simulate("blocksort", "red", n=3, seed=1, out=tmp_path / "rec", fmt="csv")
    demos = api.ingest(sorted(Path(ds).glob("*.csv")), mapping=Path(ds) / "mapping.yaml", out=tmp_path / "d").out
    res = api.rollout(model_file, scenario="red", n=1, seed=0, out=tmp_path / "ro", demos=demos, pictures=False,
                      lost_margin=7.0)
    calibration = lost_calibration(read_model(model_file), [d for d in read_demoset(demos).demos if d.steps >= 2])
    assert res.report["lost_threshold"] == pytest.approx(calibration - 7.0)
    # the default margin, in the API and the CLI alike (docs/choices.md 27)
    res = api.rollout(model_file, scenario="red", n=1, seed=0, out=tmp_path / "ro2", demos=demos, pictures=False)
    assert res.report["lost_threshold"] == pytest.approx(calibration - 500.0)
    r = run("rollout", "--model", model_file, "--scenario", "red", "--n", "1", "--demos", demos, "--out",
            tmp_path / "ro3")
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "ro3" / "report.json").read_text())
    assert report["lost_threshold"] == pytest.approx(calibration - 500.0)


def test_the_successor_has_something_to_do():
    """A corrected model's wander edge, sort_red -> grasp, entered more probably than return (grasp's
    initiation high everywhere): at the bin the released block lies under the gripper, so grasp's controller
    commands no movement there, and handing over to it hands straight back to sort_red (converged too), a
    cycle until the time limit. The executor hands over to a child with something to do (return), and only
    when no child has to the most probable one (docs/choices.md 41)."""
    from itmcd_cli.model.execute import converged, policy_action, successor

    m = hand_model(name="wander")
    nodes = list(m.nodes)
    nodes[0] = replace(nodes[0], init=weights(8.0))
    nodes[2] = replace(nodes[2], init=weights(-2.0))
    m = replace(m, nodes=tuple(nodes), edges=((0, 1), (1, 0), (1, 2)))
    W = Tracker(m).filter.W
    eps = execute(m, BlockSortEnv(), "red", range(3))
    assert [e.end for e in eps] == ["success"] * 3
    for e in eps:
        runs = [int(p) for i, p in enumerate(e.phase) if i == 0 or e.phase[i - 1] != p]
        assert runs == [0, 1, 2], runs
        s = e.states[int(np.argmax(e.phase == 2))]  # where sort_red handed over
        logit = np.array([m.nodes[j].init for j in (0, 2)]) @ m.features.phi(s[None])[0]
        assert np.argmax(np.log(W[1, [0, 2]]) - np.logaddexp(0.0, -logit)) == 0  # grasp the more probable
        assert converged(m, 0, s, policy_action(m, 0, s, None))                   # with nothing to do
        assert successor(m, W, 1, s) == 2
    # no child with anything to do (the gripper on the block, in the start area): the most probable one
    s = eps[0].states[-1].copy()
    s[:2] = s[2:4] = bs.START_CENTRE
    assert converged(m, 2, s, policy_action(m, 2, s, None)) and converged(m, 0, s, policy_action(m, 0, s, None))
    assert successor(m, W, 1, s) == 0
