"""Demo constants (docs/choices.md 40): state channels constant within every training demo, such as a block's
colour, are not regressors of any node's dynamics or policy. Detection by hand, the fits against a direct
least squares on the other regressors, k pinned by hand, the model file round trip, and the property the
rule is for: a node's prediction does not move with a constant's value, so a demo with a value no training
demo had is not an extrapolation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_mstep import _augmented_lstsq
from test_scoring import make_model

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.model_file import model_from_dict, model_to_dict
from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.sample import example_chain
from itmcd_cli.model.task import n_params


def test_demo_constants_by_hand():
    a = np.array([[0.0, 1.0, 5.0, 2.0], [1.0, 1.0, 5.0, 2.0], [2.0, 1.0, 5.0, 2.0]])
    b = np.array([[0.5, 3.0, 5.0, 2.0], [0.7, 3.0, 5.0, 2.0]])
    # channel 0 moves; 1 is constant within each demo and differs between them; 2 and 3 never change
    np.testing.assert_array_equal(dynamics.demo_constants([a, b]), [False, True, False, False])
    b2 = b.copy()
    b2[1, 1] = 3.5  # moves within one demo: not a constant
    np.testing.assert_array_equal(dynamics.demo_constants([a, b2]), [False, False, False, False])
    assert dynamics.demo_constants([a]).sum() == 0  # one demo: nothing differs between demos


@pytest.mark.parametrize("offset", [False, True])
def test_fits_with_constants_equal_least_squares_on_the_other_regressors(offset):
    rng = np.random.default_rng(5)
    N, n, m = 300, 4, 2
    S = rng.normal(size=(N, n)) * [1.0, 3.0, 0.5, 2.0]
    S[:, 2] = np.repeat(rng.normal(size=3), N // 3)  # a per-demo value
    A = rng.normal(size=(N, m))
    S1 = S + A @ rng.normal(size=(m, n)) * [1, 1, 0, 1] + 0.4 * S[:, 2:3] * [1, 0, 0, 0] \
        + 0.05 * rng.normal(size=(N, n)) * [1, 1, 0, 1]
    w = rng.uniform(0.2, 1.0, size=N)
    const = np.array([False, False, True, False])
    cs = dynamics.regressor_scale(S, A, offset)
    ridge, floor = 0.03, np.full(n, 1e-12)
    dyns, pols = dynamics.fit_dynamics_nodes(S, A, S1, w[:, None], floor=floor, ridge=ridge, offset=offset,
                                             col_scale=cs, action_floor=np.full(m, 1e-12), constants=const)
    dyn, pol = dyns[0], pols[0]
    keep = [0, 1, 3]
    X = np.hstack([S[:, keep], A] + ([np.ones((N, 1))] if offset else []))
    lam = ridge * w.sum()
    C = _augmented_lstsq(X, S1 - S, w, lam, np.r_[cs[keep], cs[n:n + m], [0.0] if offset else []])
    np.testing.assert_allclose(dyn.A[:, keep], np.eye(n)[:, keep] + C[:3].T, rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(dyn.A[:, 2], np.eye(n)[:, 2])  # the constant: not a regressor
    np.testing.assert_allclose(dyn.B, C[3:3 + m].T, rtol=1e-9, atol=1e-11)
    if offset:
        np.testing.assert_allclose(dyn.c, C[-1], rtol=1e-9, atol=1e-11)
    R = S1 - S - X @ C
    Cs = C[:3 + m] * np.r_[cs[keep], cs[n:n + m]][:, None]
    np.testing.assert_allclose(dyn.Sigma, ((R * w[:, None]).T @ R + lam * Cs.T @ Cs) / w.sum(), rtol=1e-9,
                               atol=2e-12)  # the constant's own row: 0, floored at 1e-12
    assert np.all(dyn.V[2] == 0) and np.all(dyn.V[:, 2] == 0)
    Xp = np.hstack([S[:, keep], np.ones((N, 1))])
    Cp = _augmented_lstsq(Xp, A, w, lam, np.r_[cs[keep], 0.0])
    np.testing.assert_allclose(pol.K[:, keep], Cp[:3].T, rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(pol.K[:, 2], 0.0)
    np.testing.assert_allclose(pol.k, Cp[3], rtol=1e-9, atol=1e-11)
    alone = dynamics.fit_policy(S, A, w, floor=np.full(m, 1e-12), ridge=ridge, col_scale=cs, constants=const)
    np.testing.assert_allclose(alone.K, pol.K, rtol=1e-9, atol=1e-12)
    # no constants (None or all False) is the plain fit
    plain = dynamics.fit_dynamics(S, A, S1, w, floor=floor, ridge=ridge, offset=offset, col_scale=cs)
    none = dynamics.fit_dynamics(S, A, S1, w, floor=floor, ridge=ridge, offset=offset, col_scale=cs,
                                 constants=np.zeros(n, bool))
    np.testing.assert_array_equal(plain.A, none.A)
    assert np.abs(plain.A[:, 2] - np.eye(n)[:, 2]).max() > 1e-3  # the plain fit does use the constant


def test_a_constants_value_does_not_move_the_prediction_or_the_leverage():
    """Trained on three demos whose constant lies in [0.9, 1.0], a plain fit uses it as a per-demo offset and
    mispredicts a demo at 0.1 (and its leverage flags it); with the constant left out neither moves."""
    rng = np.random.default_rng(2)
    T, n, m = 60, 3, 1
    S, A, S1 = [], [], []
    for colour in (0.9, 0.95, 1.0):
        s = np.zeros((T + 1, n))
        s[:, 2] = colour
        a = rng.normal(size=(T, m))
        for t in range(T):
            s[t + 1, :2] = s[t, :2] + [0.1 * a[t, 0], -0.05 * a[t, 0]] + 0.01 * rng.normal(size=2)
            s[t + 1, :2] += 0.02 * rng.normal()  # a per-step disturbance the constant can soak up per demo
        S.append(s[:-1]), A.append(a), S1.append(s[1:])
    S, A, S1 = map(np.vstack, (S, A, S1))
    const = dynamics.demo_constants([np.vstack([S[i * T:(i + 1) * T], S1[(i + 1) * T - 1:(i + 1) * T]])
                                     for i in range(3)])
    np.testing.assert_array_equal(const, [False, False, True])
    cs = dynamics.regressor_scale(S, A, False)
    fit = {c: dynamics.fit_dynamics(S, A, S1, np.ones(len(S)), floor=np.full(n, 1e-10), ridge=0.01, offset=False,
                                    col_scale=cs, constants=const if c else None) for c in (False, True)}
    blue = S[:T].copy()
    blue[:, 2] = 0.1
    for c, dyn in fit.items():
        moved = np.abs(dyn.mean(blue, A[:T]) - dyn.mean(S[:T], A[:T]))[:, :2].max()
        h = dyn.leverage(blue, A[:T])
        if c:
            assert moved == 0.0 and h.max() < 0.5
        else:
            assert moved > 1e-3 or h.max() > 1.0


def test_k_leaves_out_the_coefficients_on_the_constants():
    # n = 3, m = 1 chain of 3 nodes: k = 94 (tests/test_scoring.py); one constant: each node's A loses its
    # n = 3 coefficients on it, 94 - 3 * 3 = 85; with scored policies (m (n + 1) + m (m + 1) / 2 = 5 per node,
    # 94 + 15 = 109) each also loses m = 1: 109 - 3 * (3 + 1) = 97
    model = make_model(3, 1, [0, 1, 2], [(0, 1), (1, 2)], [0])
    assert n_params(model.with_(constants=("s2",))) == 85
    assert n_params(model.with_(constants=("s2",), hyper={"score_policy": True})) == 97
    assert n_params(model.with_(constants=("s1", "s2"))) == 94 - 2 * 9


def test_model_file_round_trip_and_a_bad_constant_name():
    model = example_chain().with_(constants=("y",))
    doc = model_to_dict(model)
    assert doc["constants"] == ["y"]
    assert model_from_dict(doc).constants == ("y",)
    assert "constants" not in model_to_dict(example_chain())
    with pytest.raises(ItmcdError, match=r"\$\.constants\[0\].*not one of the state names"):
        model_from_dict({**doc, "constants": ["colour"]}, "m.yaml")


def test_scales_detect_constants_only_when_asked_and_a_model_keeps_its_own():
    rng = np.random.default_rng(0)
    steps = []
    for v in (0.2, 0.4):
        s = np.c_[rng.normal(size=(11, 1)), np.full((11, 1), v)]
        steps.append(starhmm.Steps(s[:-1], rng.normal(size=(10, 1)), s[1:], np.zeros((10, 3))))
    hyper = dict(starhmm.DEFAULT_HYPER)
    assert starhmm.Scales.of(steps, hyper).constants is None
    np.testing.assert_array_equal(starhmm.Scales.of(steps, {**hyper, "skip_constants": True}).constants,
                                  [False, True])
    model = replace(example_chain(), hyper={"skip_constants": True})
    assert starhmm.model_scales(model, steps).constants is None  # the model recorded none
    assert starhmm.model_scales(model.with_(constants=("y",)), steps).constants.tolist() == [False, True]


def test_a_model_fitted_with_constants_round_trips_with_its_leverage_matrix():
    rng = np.random.default_rng(4)
    model = example_chain()
    S = np.c_[rng.normal(size=(80, 1)), np.repeat([0.2, 0.6], 40)[:, None]]
    A = rng.normal(size=(80, 2))
    S1 = S + A @ np.array([[0.1, 0.0], [0.05, 0.0]]) + 0.01 * rng.normal(size=(80, 2)) * [1, 0]
    const = np.array([False, True])
    dyn = dynamics.fit_dynamics(S, A, S1, np.ones(80), floor=np.full(2, 1e-8), ridge=0.01, offset=False,
                                constants=const)
    assert np.all(dyn.V[1] == 0)
    fitted = model.with_(constants=("y",), nodes=tuple(replace(nd, dynamics=dyn) for nd in model.nodes))
    back = model_from_dict(model_to_dict(fitted))
    np.testing.assert_array_equal(back.nodes[0].dynamics.V, dyn.V)
    with pytest.raises(ItmcdError, match=r"\$\.nodes\[0\]\.dynamics\.V: not positive definite"):
        model_from_dict(model_to_dict(fitted.with_(constants=())))  # the zero row is then an error
    doc = model_to_dict(fitted)
    doc["nodes"][0]["dynamics"]["V"][1][0] = doc["nodes"][0]["dynamics"]["V"][0][1] = 0.5
    with pytest.raises(ItmcdError, match=r"dynamics\.V: rows and columns of the model's constants must be 0"):
        model_from_dict(doc)


def test_init_with_the_option_records_the_blocks_colour_and_correct_keeps_it(tmp_path):
    """Block-sorting demos of two red blocks: the colour channels are constant within each demo and differ
    between them. ``init --hyper skip_constants=true`` records them and no node's A moves them or uses them;
    a correction's candidates keep the model's constants; without the option (either preset) there are none."""
    from itmcd_cli import api
    from itmcd_cli.io.model_file import read_model

    task = Path(__file__).resolve().parents[1] / "data" / "blocksort" / "tasks" / "R.yaml"
    rec = api.simulate("blocksort", "red", n=2, seed=4, out=tmp_path / "rec")
    api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=tmp_path / "demos")
    api.init(tmp_path / "demos", out=tmp_path / "on", name="R", task=task, hyper={"skip_constants": True})
    api.init(tmp_path / "demos", out=tmp_path / "off", name="R", task=task)
    on, off = read_model(tmp_path / "on" / "model.yaml"), read_model(tmp_path / "off" / "model.yaml")
    assert on.constants == ("r", "g", "b") and off.constants == ()
    ci = [on.state_names.index(c) for c in on.constants]
    for nd in on.nodes:
        np.testing.assert_array_equal(nd.dynamics.A[:, ci], np.eye(on.n)[:, ci])
        np.testing.assert_array_equal(nd.policy.K[:, ci], 0.0)
    assert n_params(off) - n_params(on) == on.kappa * 3 * (on.n + on.m)  # scored policies: n + m per channel
    api.correct(tmp_path / "on", prior=tmp_path / "demos", corrective=tmp_path / "demos", out=tmp_path / "c",
                max_new=0)
    cand = read_model(tmp_path / "c" / "mod" / "model.yaml")
    assert cand.constants == on.constants
    for nd in cand.nodes:
        np.testing.assert_array_equal(nd.dynamics.A[:, ci], np.eye(on.n)[:, ci])
