"""A demo is scored at its own pace (docs/choices.md 32): ``dynamics.pace``, ``pace_span``, ``pace_factor``,
``paced``; ``starhmm.prepare(scoring=True)`` and the model file's ``pace``; and the same-task decision it is
for (a slower operator's demos of the same task are not a new primitive)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from itmcd_cli.experiments import sametask
from itmcd_cli.io.model_file import model_from_dict, model_to_dict
from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.demos import Demo
from itmcd_cli.model.sample import example_chain
from itmcd_cli.model.task import Policy


def test_pace_is_the_quantile_of_the_moving_channels_speed():
    rng = np.random.default_rng(0)
    A = np.column_stack([rng.normal(size=200), rng.normal(size=200), rng.integers(0, 2, 200)]).astype(float)
    speeds = np.hypot(A[:, 0], A[:, 1])                      # the 0/1 gripper command is not movement
    assert dynamics.pace(A) == pytest.approx(np.sort(speeds)[int(0.9 * 199)], rel=0.05)
    assert dynamics.pace(A) == pytest.approx(np.quantile(speeds, dynamics.PACE_QUANTILE), rel=1e-12)
    assert dynamics.pace(2.5 * A * [1, 1, 0]) == pytest.approx(2.5 * dynamics.pace(A), rel=1e-12)
    assert dynamics.pace(np.ones((5, 1))) == 0.0             # only a command channel


def test_the_pace_factor_is_one_inside_the_span_and_the_ratio_to_its_nearer_end_outside():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(100, 2))
    span = dynamics.pace_span([base, 1.3 * base])
    assert span == pytest.approx((dynamics.pace(base), 1.3 * dynamics.pace(base)))
    assert dynamics.pace_factor(1.1 * base, span) == 1.0
    assert dynamics.pace_factor(0.4 * base, span) == pytest.approx(0.4, rel=1e-12)
    assert dynamics.pace_factor(2.6 * base, span) == pytest.approx(2.0, rel=1e-12)
    assert dynamics.pace_factor(0.4 * base, None) == 1.0 and dynamics.pace_factor(base, (0.0, 0.0)) == 1.0


def test_a_paced_policy_scales_the_mean_of_the_moving_channels_only():
    rng = np.random.default_rng(2)
    K, k, Sig = rng.normal(size=(3, 4)), rng.normal(size=3), np.diag([0.5, 0.7, 0.2])
    S, A = rng.normal(size=(20, 4)), rng.normal(size=(20, 3))
    got = dynamics.log_policy([dynamics.paced(Policy(K, k, Sig), 0.4, np.array([True, True, False]))], S, A)[:, 0]
    mean = (S @ K.T + k) * [0.4, 0.4, 1.0]
    want = [multivariate_normal(mean[t], Sig).logpdf(A[t]) for t in range(20)]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def _scored_chain():
    model = example_chain()
    return model.with_(hyper={**model.hyper, "score_policy": True})


def test_a_demo_outside_the_span_is_scored_with_paced_policies_and_only_when_scoring():
    rng = np.random.default_rng(3)
    states, actions = rng.normal(size=(40, 2)), rng.normal(size=(40, 2))
    fast = dynamics.pace(actions[:-1])
    model = _scored_chain().with_(pace=(2 * fast, 3 * fast))        # the demo moves at half the slowest pace
    demo = Demo("d", np.arange(40) * 0.1, states, actions)
    (st,) = starhmm.at_own_pace(model, starhmm.prepare(model, [demo], scoring=True))
    assert st.joint and st.pace == pytest.approx(0.5, rel=1e-12)
    (train,) = starhmm.at_own_pace(model, starhmm.prepare(model, [demo]))  # actions given, not scored: no pace
    assert train.pace == 1.0
    (plain,) = starhmm.at_own_pace(model.with_(pace=None), starhmm.prepare(model, [demo], scoring=True))
    assert plain.pace == 1.0 and starhmm.prepare(model, [demo], scoring=True)[0].pace == 1.0
    emit = starhmm.phase_inputs(model.nodes, st)[0]
    dyn = starhmm.phase_inputs(model.nodes, train)[0]
    for i, nd in enumerate(model.nodes):
        mean = 0.5 * (states[:-1] @ nd.policy.K.T + nd.policy.k)
        want = multivariate_normal(np.zeros(2), nd.policy.Sigma).logpdf(actions[:-1] - mean)
        np.testing.assert_allclose(emit[:, i] - dyn[:, i], want, rtol=1e-10, atol=1e-10)
    (inside,) = starhmm.at_own_pace(model.with_(pace=(0.5 * fast, 2 * fast)),
                                    starhmm.prepare(model, [demo], scoring=True))
    np.testing.assert_array_equal(starhmm.phase_inputs(model.nodes, inside)[0],
                                  starhmm.phase_inputs(model.with_(pace=None).nodes, plain)[0])


def test_the_model_file_keeps_the_pace_span_and_reads_a_file_without_one():
    model = _scored_chain().with_(pace=(0.25, 0.75))
    doc = json.loads(json.dumps(model_to_dict(model)))
    assert doc["pace"] == [0.25, 0.75]
    assert model_from_dict(doc, "m.yaml").pace == (0.25, 0.75)
    del doc["pace"]
    assert model_from_dict(doc, "m.yaml").pace is None


def test_init_records_the_span_of_its_demos_paces(tmp_path):
    from itmcd_cli.io.demoset import read_demoset
    from itmcd_cli.io.model_file import read_model

    sametask.run_case(1, tmp_path, kinds=(), gmm=False)
    model = read_model(tmp_path / "model_user" / "model.yaml")
    paces = [dynamics.pace(np.asarray(d.actions, float)[:-1]) for d in read_demoset(tmp_path / "demos" / "init").demos]
    assert model.pace == pytest.approx((min(paces), max(paces)), rel=1e-12)
    assert model.pace[1] > model.pace[0] > 0


def test_a_slower_operators_demos_of_the_same_task_are_not_a_new_primitive(tmp_path):
    """Case 208 of the pushing domain: carol (2.2 times slower than bob, with pauses) demonstrates bob's task.
    Scored at bob's pace, the policies took her speed for another primitive and `add1` was selected (the
    development cases 202-259 of bob -> carol: 16 of 20 grew, docs/results.md); at her own pace nothing is
    added. Her demos lie outside the span of bob's paces (factor about 0.45)."""
    case = sametask.run_case(208, tmp_path, kinds=("same",), gmm=False)
    assert (case["base_operator"], case["other_operator"]) == ("bob", "carol")
    assert case["same"]["nodes_added"] == 0
