"""A change of units (metres -> millimetres on one state dimension) changes no decision.

The data and the initial model are transformed together (D = diag(1000, 1)): features mean/scale x D,
A' = D A D^-1, B' = D B, Sigma' = D Sigma D, c' = D c; classifier weights act on standardised
features and stay. EM must then give the same segmentation, log-likelihoods shifted by exactly
N log 1000 (the density of a millimetre coordinate is the metre one / 1000, per step), and the same
AIC ranking between models.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.sample import example_chain, example_demos
from itmcd_cli.model.task import n_params
from itmcd_cli.select.scoring import aic

F = 1000.0
D = np.diag([F, 1.0])
Dinv = np.diag([1 / F, 1.0])


def to_mm_model(model, nodes):
    feats = replace(model.features, mean=D @ model.features.mean, scale=D @ model.features.scale)
    new = tuple(replace(nd, dynamics=replace(
        nd.dynamics, A=D @ nd.dynamics.A @ Dinv, B=D @ nd.dynamics.B, Sigma=D @ nd.dynamics.Sigma @ D,
        c=None if nd.dynamics.c is None else D @ nd.dynamics.c)) for nd in nodes)
    return model.with_(features=feats, nodes=new), new


def to_mm_demos(demos):
    return [replace(d, states=d.states @ D) for d in demos]


@pytest.fixture(scope="module", params=[False, True], ids=["no-offset", "offset"])
def setting(request):
    offset = request.param
    truth = example_chain()
    structure = starhmm.fsa_structure(truth)
    rng = np.random.default_rng(11)
    demos, _ = example_demos(5, rng)
    prng = np.random.default_rng(12)
    start = tuple(replace(nd, init=0.3 * nd.init, term=0.3 * nd.term, dynamics=replace(
        nd.dynamics, B=nd.dynamics.B + prng.normal(0.0, 0.3, (2, 2)), Sigma=10.0 * nd.dynamics.Sigma,
        c=prng.normal(0.0, 0.01, 2) if offset else None)) for nd in truth.nodes)
    model = truth.with_(nodes=start, hyper={"offset": offset})
    hyper = starhmm.hyper_of(model)
    free = replace(structure, free=np.ones(3, bool))

    model_mm, start_mm = to_mm_model(model, start)
    demos_mm = to_mm_demos(demos)
    steps = starhmm.prepare(model, demos)
    steps_mm = starhmm.prepare(model_mm, demos_mm)
    res = starhmm.fit_em(start, free, steps, hyper)
    res_mm = starhmm.fit_em(start_mm, free, steps_mm, hyper)
    return dict(model=model, model_mm=model_mm, structure=structure, steps=steps, steps_mm=steps_mm,
                res=res, res_mm=res_mm, truth=truth, free=free, hyper=hyper, start=start, start_mm=start_mm)


def test_same_number_of_iterations(setting):
    assert setting["res"].n_iter == setting["res_mm"].n_iter
    assert setting["res"].n_iter >= 2


def test_viterbi_paths_identical(setting):
    s = setting
    vit = starhmm.viterbi(s["res"].nodes, s["structure"], s["steps"])
    vit_mm = starhmm.viterbi(s["res_mm"].nodes, s["structure"], s["steps_mm"])
    for (p, _), (q, _) in zip(vit, vit_mm, strict=True):
        np.testing.assert_array_equal(p, q)
    # and the Viterbi log-likelihoods shift like the marginal ones
    for st, (_, v), (_, v_mm) in zip(s["steps"], vit, vit_mm, strict=True):
        assert v - v_mm == pytest.approx(st.N * math.log(F), rel=1e-6)


def test_loglik_shift_is_n_log_1000(setting):
    s = setting
    ll = starhmm.log_likelihoods(s["res"].nodes, s["structure"], s["steps"])
    ll_mm = starhmm.log_likelihoods(s["res_mm"].nodes, s["structure"], s["steps_mm"])
    for st, a, b in zip(s["steps"], ll, ll_mm, strict=True):
        expected = st.N * math.log(F)
        assert a - b == pytest.approx(expected, rel=1e-6)
    total_n = sum(st.N for st in s["steps"])
    assert s["res"].loglik - s["res_mm"].loglik == pytest.approx(total_n * math.log(F), rel=1e-6)


def test_fitted_parameters_transform(setting):
    s = setting
    for a, b in zip(s["res"].nodes, s["res_mm"].nodes, strict=True):
        np.testing.assert_allclose(D @ a.dynamics.B, b.dynamics.B, rtol=1e-5, atol=1e-8 * F)
        np.testing.assert_allclose(D @ a.dynamics.Sigma @ D, b.dynamics.Sigma, rtol=1e-5,
                                   atol=1e-8 * np.abs(b.dynamics.Sigma).max())
        np.testing.assert_allclose(a.init, b.init, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(a.term, b.term, rtol=1e-5, atol=1e-6)


def test_aic_ranking_same_in_both_units(setting):
    s = setting
    fitted = s["model"].with_(nodes=s["res"].nodes)
    fitted_mm = s["model_mm"].with_(nodes=s["res_mm"].nodes)
    # a rival: the known chain with node 1's dynamics altered (B halved), in both unit systems
    truth = s["truth"]
    alt_nodes = list(truth.nodes)
    alt_nodes[1] = replace(alt_nodes[1], dynamics=replace(alt_nodes[1].dynamics, B=0.5 * alt_nodes[1].dynamics.B))
    rival = truth.with_(nodes=tuple(alt_nodes))
    rival_mm = to_mm_model(rival, rival.nodes)[0]

    def total_aic(model, steps):
        vit = starhmm.viterbi(model.nodes, s["structure"], steps)
        return aic(sum(v for _, v in vit), n_params(model))

    a_fit, a_rival = total_aic(fitted, s["steps"]), total_aic(rival, s["steps"])
    a_fit_mm, a_rival_mm = total_aic(fitted_mm, s["steps_mm"]), total_aic(rival_mm, s["steps_mm"])
    assert a_fit != a_rival
    assert (a_fit < a_rival) == (a_fit_mm < a_rival_mm)
    # the gap itself is unit-free
    assert a_fit - a_rival == pytest.approx(a_fit_mm - a_rival_mm, rel=1e-6, abs=1e-6)


def test_an_absolute_floor_would_break_the_invariance(monkeypatch):
    """With a floor fixed in raw units (1e-4 here), metres get floored and millimetres not: the
    fitted models then disagree beyond the N log 1000 shift. The relative floor exists for this."""
    truth = example_chain()
    structure = starhmm.fsa_structure(truth)
    rng = np.random.default_rng(5)
    demos, _ = example_demos(3, rng)
    model_mm, nodes_mm = to_mm_model(truth, truth.nodes)
    steps = starhmm.prepare(truth, demos)
    steps_mm = starhmm.prepare(model_mm, to_mm_demos(demos))
    free = replace(structure, free=np.ones(3, bool))
    hyper = {**starhmm.hyper_of(truth), "max_iter": 3}
    shift = sum(st.N for st in steps) * math.log(F)

    def gap():
        r = starhmm.fit_em(truth.nodes, free, steps, hyper)
        r_mm = starhmm.fit_em(nodes_mm, free, steps_mm, hyper)
        return r.loglik - r_mm.loglik - shift

    assert abs(gap()) < 1e-6 * shift  # the shipped, relative floor
    monkeypatch.setattr(dynamics, "increment_floor", lambda steps, fraction: np.full(2, 1e-4))
    assert abs(gap()) > 1.0  # an absolute floor: a different fit in different units


def test_a_channel_that_never_moved_gets_a_floor_far_below_every_moving_one():
    """Its unit cannot matter: the floor is relative to the other channels' increments, not 1."""
    from itmcd_cli.model import dynamics

    rng = np.random.default_rng(0)
    S = np.c_[rng.normal(size=60).cumsum(), 0.1 * rng.normal(size=60).cumsum(), np.zeros(60), np.full(60, 7.0)]
    steps = [(S[:-1], S[:-1, :0], S[1:])]
    f = dynamics.increment_floor(steps, 0.01)
    moving = 0.01 * np.diff(S, axis=0).var(axis=0)[:2]
    np.testing.assert_allclose(f[:2], moving)
    np.testing.assert_allclose(f[2:], dynamics.CONSTANT_RATIO * moving.min())
    # values constant within a demo but different across demos (a block's colour): their variance, as before
    T = [np.c_[S[:30, :1], np.full(30, c)] for c in (0.2, 0.9)]
    g = dynamics.increment_floor([(t[:-1], t[:-1, :0], t[1:]) for t in T], 0.01)
    assert g[1] == pytest.approx(0.01 * np.var(np.r_[np.full(29, 0.2), np.full(29, 0.9)]))
