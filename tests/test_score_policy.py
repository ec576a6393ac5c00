"""``score_policy``: the segmentation by the dynamics alone, each free node's policy fitted on EM's last
posteriors, and demos scored with the policies' density as well (docs/choices.md 24); ``new_init: time``;
a node's ``controller`` (what execution acts with) apart from its policy."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from itmcd_cli import api
from itmcd_cli.errors import ItmcdError
from itmcd_cli.learn.corrections import time_labels
from itmcd_cli.model import dynamics, execute, kernels, starhmm
from itmcd_cli.model.demos import Demo
from itmcd_cli.model.sample import example_chain, example_demos
from itmcd_cli.model.task import Policy, check_likelihood, n_params, policy_params, scores_policy
from itmcd_cli.select.scoring import score_model


def _chain(**hyper):
    model = example_chain()
    return model.with_(hyper={**model.hyper, **hyper})


def _free(model):
    return replace(starhmm.fsa_structure(model), free=np.ones(model.kappa, bool))


def _start(model):
    """The example chain's parameters blurred, so that EM has something to do."""
    return tuple(replace(nd, init=0.3 * nd.init, term=0.3 * nd.term,
                         dynamics=replace(nd.dynamics, Sigma=10 * nd.dynamics.Sigma)) for nd in model.nodes)


def test_time_labels_split_each_demo_in_time_order():
    # demo 0: rows 0-4, demo 1: rows 5-24; anomalous rows given out of order
    idx = np.array([12, 1, 3, 2, 4, 10, 11, 13, 14, 15])
    lab = time_labels(idx, [5, 20], 2)
    assert dict(zip(idx.tolist(), lab.tolist(), strict=True)) == {
        1: 0, 2: 0, 3: 1, 4: 1, 10: 0, 11: 0, 12: 0, 13: 1, 14: 1, 15: 1}
    lab3 = time_labels(np.arange(9), [9], 3)
    assert lab3.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert time_labels(np.arange(4), [4], 1).tolist() == [0, 0, 0, 0]


def test_em_segments_by_dynamics_and_fits_policies_on_its_last_posteriors():
    demos, phases = example_demos(5, np.random.default_rng(3))
    plain, scored = _chain(), _chain(score_policy=True)
    start = _start(plain)
    res = {}
    for name, model in (("plain", plain), ("scored", scored)):
        steps = starhmm.prepare(model, demos)
        assert not any(st.joint for st in steps)  # EM's steps: the dynamics alone
        res[name] = (starhmm.fit_em(start, _free(model), steps, starhmm.hyper_of(model)), steps)
    (rp, steps), (rs, _) = res["plain"], res["scored"]
    # the same EM run: dynamics, classifiers and likelihood trace are untouched
    assert rp.loglik_history == rs.loglik_history
    for a, b in zip(rp.nodes, rs.nodes, strict=True):
        np.testing.assert_array_equal(a.dynamics.A, b.dynamics.A)
        np.testing.assert_array_equal(a.init, b.init)
        assert a.policy is not b.policy
    # each policy: the weighted regression on the last posteriors (the joint M-step's closed form)
    hyper = starhmm.hyper_of(scored)
    scales = starhmm.Scales.of(steps, hyper)
    S, A = np.vstack([st.S for st in steps]), np.vstack([st.A for st in steps])
    gamma = np.vstack([p.gamma for p in rs.posteriors])
    # each node's ridge: ridge x its weight in EM's first E-step (from the start projected onto the floors)
    first_nodes = starhmm.project_onto_floor(start, _free(scored).free, scales, False)
    first = np.sum([p.gamma.sum(axis=0) for p in starhmm.e_step(first_nodes, _free(scored), steps)], axis=0)
    for i, nd in enumerate(rs.nodes):
        ref = dynamics.fit_policy(S, A, gamma[:, i], floor=scales.action_floor, ridge=hyper["ridge"],
                                  col_scale=scales.col_scale, ref_weight=first[i])
        np.testing.assert_allclose(nd.policy.K, ref.K, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nd.policy.k, ref.k, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nd.policy.Sigma, ref.Sigma, rtol=1e-10, atol=1e-14)
    # and they recover the chain's true policies: the mean action over each phase's own states
    ph = np.concatenate(phases)
    for i, (nd, tr) in enumerate(zip(rs.nodes, example_chain().nodes, strict=True)):
        np.testing.assert_allclose((S[ph == i] @ nd.policy.K.T + nd.policy.k).mean(axis=0), tr.policy.k, atol=0.003)


def test_frozen_nodes_keep_their_policies():
    demos, _ = example_demos(3, np.random.default_rng(4))
    model = _chain(score_policy=True)
    free = np.array([False, True, False])
    st = replace(starhmm.fsa_structure(model), free=free)
    res = starhmm.fit_em(model.nodes, st, starhmm.prepare(model, demos), starhmm.hyper_of(model))
    assert res.nodes[0].policy is model.nodes[0].policy and res.nodes[2].policy is model.nodes[2].policy
    assert res.nodes[1].policy is not model.nodes[1].policy


def test_a_node_too_light_for_a_policy_gets_the_pooled_one():
    demos, _ = example_demos(3, np.random.default_rng(5))
    model = _chain(score_policy=True)
    steps = starhmm.prepare(model, demos)
    hyper = starhmm.hyper_of(model)
    scales = starhmm.Scales.of(steps, hyper)
    posts = starhmm.e_step(model.nodes, _free(model), steps)
    for p in posts:  # node 2 gets (almost) no weight
        p.gamma[:, 2] = 0.0
    bare = tuple(replace(nd, policy=None) for nd in model.nodes)
    out = starhmm.action_policies(bare, np.ones(3, bool), steps, posts, hyper, scales, None)
    S, A = np.vstack([st.S for st in steps]), np.vstack([st.A for st in steps])
    pooled = scales.policy(S, A, np.ones(len(S)), hyper["ridge"])
    np.testing.assert_allclose(out[2].policy.K, pooled.K, rtol=1e-12)
    assert not np.allclose(out[0].policy.K, pooled.K)
    kept = starhmm.action_policies(model.nodes, np.ones(3, bool), steps, posts, hyper, scales, None)
    assert kept[2].policy is model.nodes[2].policy  # a node with a policy keeps it


def test_score_adds_exactly_the_policy_density_and_counts_it():
    rng = np.random.default_rng(7)
    states, actions = rng.normal(size=(30, 2)), rng.normal(size=(30, 2))
    demo = Demo("d", np.arange(30) * 0.1, states, actions)
    plain, scored = _chain(), _chain(score_policy=True)
    assert not scores_policy(plain.hyper) and scores_policy(scored.hyper)
    assert scores_policy({"likelihood": "joint"})
    (sd,), (ss,) = starhmm.prepare(scored, [demo]), starhmm.prepare(scored, [demo], scoring=True)
    assert not sd.joint and ss.joint
    emit_d, emit_s = starhmm.phase_inputs(scored.nodes, sd)[0], starhmm.phase_inputs(scored.nodes, ss)[0]
    for i, nd in enumerate(scored.nodes):
        pol = multivariate_normal(np.zeros(2), nd.policy.Sigma).logpdf(
            actions[:-1] - states[:-1] @ nd.policy.K.T - nd.policy.k)
        np.testing.assert_allclose(emit_s[:, i] - emit_d[:, i], pol, rtol=1e-10, atol=1e-10)
    ds = type("DS", (), {"demos": [demo], "state_names": scored.state_names, "action_names": scored.action_names,
                         "rate_hz": scored.rate_hz, "labels": None, "label_names": None})()
    sc_plain, sc_scored = score_model(plain, ds), score_model(scored, ds)
    allowed, pi = starhmm.fsa_structure(scored).kernel_args()
    want = kernels.log_likelihood(*starhmm.phase_inputs(scored.nodes, ss), allowed, pi)
    assert sc_scored.demos[0].loglik == pytest.approx(want, rel=1e-12)
    assert sc_scored.demos[0].loglik != pytest.approx(sc_plain.demos[0].loglik, rel=1e-6)
    # k: the example chain (n = m = 2) with its policies, 3 x (2 * 3 + 3) more
    assert policy_params(2, 2) == 9
    assert n_params(scored) == n_params(plain) + 3 * 9


def test_settings_are_checked(tmp_path):
    assert api.parse_hyper("score_policy=true") == {"score_policy": True}
    assert api.parse_hyper("new_init=time") == {"new_init": "time"}
    with pytest.raises(ItmcdError, match="new_init: expected one of gmm, time"):
        api.parse_hyper("new_init=kmeans")
    with pytest.raises(ItmcdError) as e:
        check_likelihood(_chain(new_init="kmeans"), "m.yaml")
    assert e.value.field == "$.hyper.new_init"
    bare = _chain(score_policy=True)
    bare = bare.with_(nodes=(replace(bare.nodes[0], policy=None), *bare.nodes[1:]))
    with pytest.raises(ItmcdError) as e:
        check_likelihood(bare, "m.yaml")
    assert e.value.field == "$.nodes[0].policy"


def test_controller_round_trips_and_is_what_execution_acts_with(tmp_path):
    from itmcd_cli.io.model_file import read_model, write_model

    model = _chain(score_policy=True)
    ctrl = Policy(np.array([[0.5, 0.0], [0.0, 0.5]]), np.array([0.1, -0.2]), 0.01 * np.eye(2))
    model = model.with_(nodes=(replace(model.nodes[0], controller=ctrl), *model.nodes[1:]))
    write_model(tmp_path / "m.yaml", model)
    back = read_model(tmp_path / "m.yaml")
    np.testing.assert_array_equal(back.nodes[0].controller.K, ctrl.K)
    np.testing.assert_array_equal(back.nodes[0].policy.K, model.nodes[0].policy.K)
    assert back.nodes[1].controller is None and back.nodes[1].acting is back.nodes[1].policy
    s = np.array([1.0, 2.0])
    np.testing.assert_allclose(execute.policy_action(back, 0, s, None), ctrl.K @ s + ctrl.k)
    np.testing.assert_allclose(execute.policy_action(back, 1, s, None),
                               back.nodes[1].policy.K @ s + back.nodes[1].policy.k)
