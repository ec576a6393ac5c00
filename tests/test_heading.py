"""A node's heading in the score (docs/choices.md 38): the direction of the moving actions, von Mises-Fisher
about the node's goal controller with concentration |a|^2 / s2; fitted once with a node's first controller,
kept by a modification, scored under ``score_heading`` and counted in k."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import vonmises

from itmcd_cli import api
from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.model_file import model_from_dict, model_to_dict
from itmcd_cli.learn import corrections
from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, sample_demo
from itmcd_cli.model.task import Heading, Policy, n_params, node_params, scores_heading
from itmcd_cli.select.scoring import score_model

SCORED = {"score_policy": True, "score_heading": True}


def _angle(a: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.arctan2(a[:, 1], a[:, 0]) - np.arctan2(u[:, 1], u[:, 0])


@pytest.mark.parametrize("kappa", [0.0, 0.3, 4.0, 60.0, 900.0])
def test_log_vmf_is_a_density_on_the_circle_and_the_sphere(kappa):
    th = np.linspace(-np.pi, np.pi, 400_001)
    f2 = np.exp(dynamics.log_vmf(kappa, np.cos(th), 2))
    assert np.trapezoid(f2, th) == pytest.approx(1.0, abs=1e-9)
    t = np.linspace(0.0, np.pi, 400_001)
    f3 = np.exp(dynamics.log_vmf(kappa, np.cos(t), 3))
    assert np.trapezoid(2 * np.pi * np.sin(t) * f3, t) == pytest.approx(1.0, abs=1e-6)
    if kappa > 0:  # the circle's is scipy's von Mises
        assert np.allclose(dynamics.log_vmf(kappa, np.cos(th[::5000]), 2), vonmises.logpdf(th[::5000], kappa))
    else:
        assert np.allclose(f2, 1 / (2 * np.pi)) and np.allclose(f3, 1 / (4 * np.pi))


def test_log_heading_by_hand():
    """Direction of K s + k, concentration |a|^2 / s2, the channels picked; still steps and a node without a
    heading get the uniform density."""
    rng = np.random.default_rng(0)
    N = 50
    S = rng.normal(size=(N, 3))
    A = np.c_[rng.normal(size=N), rng.integers(0, 2, N), rng.normal(size=N)]  # channel 1: a gripper command
    A[7, [0, 2]] = 0.0  # a still step
    K = np.array([[1.0, -2.0, 0.0], [0.0, 0.5, 1.0]])
    k = np.array([0.3, -0.1])
    h = Heading((0, 2), K, k, 0.25)
    got = dynamics.log_heading([h, None], S, A)
    a, u = A[:, [0, 2]], S @ K.T + k
    want = vonmises.logpdf(_angle(a, u), (a * a).sum(axis=1) / 0.25)
    want[7] = -np.log(2 * np.pi)
    assert np.allclose(got[:, 0], want)
    assert np.allclose(got[:, 1], -np.log(2 * np.pi))
    # a demo at twice the training pace: the concentration of a step at half its speed
    fast = dynamics.log_heading([h], S, A, pace=2.0)[:, 0]
    want2 = vonmises.logpdf(_angle(a, u), (a * a).sum(axis=1) / (4 * 0.25))
    want2[7] = -np.log(2 * np.pi)
    assert np.allclose(fast, want2) and not np.allclose(fast, want)
    # a direction the node does not head in costs more the faster it is taken
    opp = -u[0] / np.linalg.norm(u[0])
    slow, fast = (dynamics.log_heading([h], S[:1], np.array([[v * opp[0], 0.0, v * opp[1]]]))[0, 0] for v in (0.5, 1.5))
    assert fast < slow < -np.log(2 * np.pi)


def _draw(h: Heading, S: np.ndarray, speed: np.ndarray, rng) -> np.ndarray:
    """Actions moving at ``speed`` in directions vMF about h's, kappa = speed^2 / spread (2 channels)."""
    u = S @ h.K.T + h.k
    mu = np.arctan2(u[:, 1], u[:, 0])
    th = np.array([vonmises.rvs(r * r / h.spread, loc=m, random_state=rng) for r, m in zip(speed, mu, strict=True)])
    return np.c_[speed * np.cos(th), speed * np.sin(th), np.zeros(len(S))]


def test_fit_heading_recovers_the_spread_and_maximises_the_likelihood():
    rng = np.random.default_rng(1)
    N = 4000
    S = rng.normal(size=(N, 2))
    true = Heading((0, 1), np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([0.5, 0.2]), 4e-4)
    A = _draw(true, S, rng.uniform(0.0, 0.06, N), rng)
    pol = Policy(np.vstack([true.K, np.zeros((1, 2))]), np.r_[true.k, 0.0], np.eye(3))
    w = np.ones(N)
    fit = dynamics.fit_heading(pol, S, A, w)
    assert fit.channels == (0, 1) and np.array_equal(fit.K, true.K) and np.array_equal(fit.k, true.k)
    assert fit.spread == pytest.approx(true.spread, rel=0.08)

    def loglik(s2):
        return dynamics.log_heading([replace(fit, spread=s2)], S, A)[:, 0].sum()

    grid = fit.spread * np.exp(np.linspace(-0.5, 0.5, 201))
    assert loglik(fit.spread) >= max(loglik(g) for g in grid) - 1e-6
    # steps of weight 0 do not count: garbage there changes nothing
    S2, A2 = np.vstack([S, rng.normal(size=(500, 2))]), np.vstack([A, np.c_[rng.normal(size=(500, 2)), np.zeros(500)]])
    again = dynamics.fit_heading(pol, S2, A2, np.r_[w, np.zeros(500)])
    assert again.spread == pytest.approx(fit.spread, rel=1e-5)
    assert dynamics.fit_heading(pol, S, np.c_[A[:, :1], np.zeros((N, 2))], w) is None  # one moving channel


def _headed(model, spread=1e-4):
    """The example chain with each node heading where its policy goes (k: right, up, left)."""
    nodes = tuple(replace(nd, heading=Heading((0, 1), np.zeros((2, 2)), nd.policy.k.copy(), spread))
                  for nd in model.nodes)
    return model.with_(nodes=nodes)


def test_the_score_adds_exactly_the_headings_and_k_counts_them():
    rng = np.random.default_rng(2)
    base = example_chain()
    st0 = starhmm.fsa_structure(base)
    s, a, _ = sample_demo(base, st0, np.zeros(2), 300, rng, stop_at=2)
    ds = DemoSet(base.state_names, base.action_names, 10.0, (Demo("d0", np.arange(len(s)) / 10.0, s, a),))
    policy_only = _headed(base.with_(hyper={**base.hyper, "score_policy": True}))
    headed = policy_only.with_(hyper={**policy_only.hyper, **SCORED})
    assert scores_heading(headed.hyper) and not scores_heading(policy_only.hyper)
    assert not scores_heading({**SCORED, "likelihood": "joint"})
    [p0], [p1] = starhmm.prepare(policy_only, ds.demos, scoring=True), starhmm.prepare(headed, ds.demos, scoring=True)
    assert not p0.heading and p1.heading
    assert not starhmm.prepare(headed, ds.demos)[0].heading  # EM's steps: the dynamics alone
    assert starhmm.prepare(headed, ds.demos, segmenting=True)[0].heading  # the FSA update's paths
    e0, e1 = starhmm.phase_inputs(headed.nodes, p0)[0], starhmm.phase_inputs(headed.nodes, p1)[0]
    assert np.allclose(e1 - e0, dynamics.log_heading([nd.heading for nd in headed.nodes], p1.S, p1.A))
    # at a demo's own pace (choice 32) the heading's concentration follows it
    e0f, e1f = (starhmm.phase_inputs(headed.nodes, replace(p, pace=1.7))[0] for p in (p0, p1))
    assert np.allclose(e1f - e0f, dynamics.log_heading([nd.heading for nd in headed.nodes], p1.S, p1.A, 1.7))
    assert not np.allclose(e1f - e0f, e1 - e0)
    # k: each heading's non-zero coefficients (k's two, one of them 0 for right and up, left) and its spread
    assert [nd.heading.n_params for nd in headed.nodes] == [2, 2, 2]
    assert n_params(headed) == n_params(policy_only) + 6
    assert node_params(headed)[0] == node_params(policy_only)[0] + 2
    # the demo heads where its nodes do: the headings raise its likelihood over the uniform direction
    lo, hi = score_model(policy_only, ds), score_model(headed, ds)
    moving = int(np.sum(np.abs(a[:-1]).sum(axis=1) > 0))
    assert hi.demos[0].loglik > lo.demos[0].loglik + moving * (-np.log(2 * np.pi)) + 100
    # a model whose nodes head the wrong way explains the same demo worse
    wrong = headed.with_(nodes=tuple(replace(nd, heading=replace(nd.heading, k=-nd.heading.k)) for nd in headed.nodes))
    assert score_model(wrong, ds).demos[0].loglik < hi.demos[0].loglik - 1000


def test_only_a_new_node_gets_a_heading_from_its_controller():
    rng = np.random.default_rng(3)
    base = example_chain().with_(hyper={**example_chain().hyper, **SCORED})
    st0 = starhmm.fsa_structure(base)
    demos = [sample_demo(base, st0, np.zeros(2), 300, rng, stop_at=2) for _ in range(3)]
    steps = [starhmm.Steps(s[:-1], a[:-1], s[1:], base.features.phi(s[:-1])) for s, a, _ in demos]
    paths = [np.asarray(ph) for _, _, ph in demos]
    scales = starhmm.Scales.of(steps, starhmm.hyper_of(base))
    hyper = starhmm.hyper_of(base)
    kept = starhmm.segment_policies(base.nodes, range(3), steps, paths, scales, hyper)
    new = starhmm.segment_policies(base.nodes, range(3), steps, paths, scales, hyper, headings=True)
    unscored = starhmm.segment_policies(base.nodes, range(3), steps, paths, scales, {**hyper, "score_heading": False},
                                        headings=True)
    for i in range(3):
        assert kept[i].heading is None and kept[i].controller is not None
        assert unscored[i].heading is None and unscored[i].controller is not None
        h = new[i].heading
        assert h.channels == (0, 1)
        assert np.array_equal(h.K, new[i].controller.K[[0, 1]]) and np.array_equal(h.k, new[i].controller.k[[0, 1]])
        S, A = np.vstack([st.S for st in steps]), np.vstack([st.A for st in steps])
        w = (np.concatenate(paths) == i).astype(float)
        assert h.spread == dynamics.fit_heading(new[i].controller, S, A, w).spread
    # the three nodes head right, up and left (at a state half-way along each one's segments)
    dirs = [new[i].heading.K @ np.array(s) + new[i].heading.k for i, s in enumerate([(0.5, 0.0), (1.05, 0.5),
                                                                                      (0.5, 1.05)])]
    assert dirs[0][0] > abs(dirs[0][1]) and dirs[1][1] > abs(dirs[1][0]) and -dirs[2][0] > abs(dirs[2][1])


def test_correct_keeps_the_existing_nodes_headings_and_fits_the_new_ones():
    from tests.test_corrections import FULL, LEFT, TWO, UP, sample_set

    rng = np.random.default_rng(0)
    two = _headed(TWO.with_(hyper={**TWO.hyper, **SCORED}))
    prior = sample_set(TWO, 4, UP, "p", rng)
    corr = sample_set(FULL, 2, LEFT, "c", rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res, _ = corrections.correct(two, prior, corr, 1, seed=0, jobs=1)
    old = {nd.id: nd.heading for nd in two.nodes}
    got = {}
    for m, e in res:
        for nd in m.nodes:
            if nd.id in old:
                assert _same(nd.heading, old[nd.id]), e["name"]
            else:
                assert nd.heading is not None and nd.heading.channels == (0, 1), e["name"]
                got[e["name"]] = nd
    assert got, "no candidate kept a new node"
    mod = next(m for m, e in res if e["name"] == "mod")
    assert all(nd.controller is not None for nd in mod.nodes)  # `mod` still acts as refitted (docs/choices.md 26)


def _same(a: Heading, b: Heading) -> bool:
    return (a.channels == b.channels and a.spread == b.spread and np.array_equal(a.K, b.K)
            and np.array_equal(a.k, b.k))


def test_headings_round_trip_and_bad_ones_name_the_field():
    model = _headed(example_chain().with_(hyper={**example_chain().hyper, **SCORED}), spread=3.5e-4)
    doc = model_to_dict(model)
    back = model_from_dict(doc)
    assert all(_same(a.heading, b.heading) for a, b in zip(model.nodes, back.nodes, strict=True))
    assert model_to_dict(back) == doc
    for key, value, fld in (("spread", 0.0, "spread"), ("spread", -1.0, "spread"), ("channels", [0, 2], "channels"),
                            ("channels", [1, 1], "channels"), ("K", [[0.0, 0.0]], "K")):
        bad = model_to_dict(model)
        bad["nodes"][1]["heading"][key] = value
        with pytest.raises(ItmcdError) as err:
            model_from_dict(bad, "m.yaml")
        assert "m.yaml" in str(err.value) and "$.nodes[1].heading" in str(err.value), (key, str(err.value))
        if key != "K":
            assert fld in str(err.value)


def test_headings_are_off_in_both_presets_and_on_by_hyper(tmp_path):
    """Measured and not the default (docs/choices.md 38): neither preset fits or scores headings; ``--hyper
    score_heading=true`` gives every node of a user-defined model one, written to its file, and select
    scores them."""
    from pathlib import Path

    import yaml

    assert not scores_heading(api.get_preset(None).hyper) and not scores_heading(api.get_preset("paper").hyper)
    rec = api.simulate("blocksort", "red", n=2, seed=4, out=tmp_path / "rec")
    api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=tmp_path / "demos")
    task = Path(__file__).resolve().parents[1] / "data" / "blocksort" / "tasks" / "R.yaml"
    for tag, hyper in (("off", None), ("on", {"score_heading": True})):
        api.init(tmp_path / "demos", out=tmp_path / tag, name="R", method="user", task=task, hyper=hyper,
                 refine=False)
        doc = yaml.safe_load((tmp_path / tag / "model.yaml").read_text())
        has = ["heading" in nd for nd in doc["nodes"]]
        assert has == [tag == "on"] * len(has), tag
    on = model_from_dict(yaml.safe_load((tmp_path / "on" / "model.yaml").read_text()))
    assert all(nd.heading.channels == (0, 1) for nd in on.nodes)  # the gripper's x, y; not its binary command
    for tag in ("off", "on"):
        api.select(tmp_path / "demos", out=tmp_path / f"sel-{tag}", models=[tmp_path / tag])
    k = {tag: json.loads((tmp_path / f"sel-{tag}" / "report.json").read_text())["models"][0]["k"]
         for tag in ("off", "on")}
    assert k["on"] == k["off"] + sum(nd.heading.n_params for nd in on.nodes)


def test_select_refuses_to_compare_a_model_scored_with_headings_and_one_without():
    from itmcd_cli.model.sample import example_demos
    from itmcd_cli.select.selection import score_table

    chain = example_chain()
    demos, _ = example_demos(1, np.random.default_rng(0))
    ds = DemoSet(chain.state_names, chain.action_names, 10.0, tuple(demos))
    policy = chain.with_(hyper={**chain.hyper, "score_policy": True})
    headed = _headed(chain.with_(hyper={**chain.hyper, **SCORED}))
    assert set(score_table([headed.with_(name="a"), headed.with_(name="b")], ds, "demos").models) == {"a", "b"}
    with pytest.raises(ItmcdError) as e:
        score_table([policy.with_(name="a"), headed.with_(name="b")], ds, "demos")
    assert e.value.field == "$.hyper.score_heading" and "different likelihoods" in str(e.value)
