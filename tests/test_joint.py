"""The joint (dynamics + policy) likelihood: emission against brute force, the policy M-step against direct
weighted least squares, EM monotone and recovering the policies, k with policies pinned by hand, settings
checked in files and flags."""

from __future__ import annotations

import itertools
import warnings
from dataclasses import replace

import numpy as np
import pytest
from scipy.special import expit, logsumexp
from scipy.stats import multivariate_normal

from itmcd_cli.errors import ItmcdError
from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.demos import Demo
from itmcd_cli.model.sample import example_chain, example_demos
from itmcd_cli.model.task import Dynamics, Features, Model, Node, Policy, check_likelihood, n_params


def _spd(rng, q, scale):
    X = rng.normal(size=(q, q))
    return scale * (X @ X.T / q + 0.5 * np.eye(q))


def random_model(seed: int, kappa: int = 3, n: int = 2, m: int = 2, joint: bool = True) -> Model:
    """Random parameters on a loop 0 -> 1 -> ... -> 0 with two start nodes."""
    rng = np.random.default_rng(seed)
    nodes = tuple(Node(i, f"n{i}", rng.normal(size=n + 1), rng.normal(size=n + 1),
                       Dynamics(np.eye(n) + 0.2 * rng.normal(size=(n, n)), rng.normal(size=(n, m)), _spd(rng, n, 0.3)),
                       Policy(rng.normal(size=(m, n)), rng.normal(size=m), _spd(rng, m, 0.5)))
                  for i in range(kappa))
    edges = tuple((i, (i + 1) % kappa) for i in range(kappa))
    return Model("rand", tuple(f"s{i}" for i in range(n)), tuple(f"a{i}" for i in range(m)),
                 Features(rng.normal(size=n), rng.uniform(0.5, 2.0, size=n)), nodes, edges, (0, 1),
                 hyper={"likelihood": "joint" if joint else "dynamics"})


def brute_force(model: Model, states: np.ndarray, actions: np.ndarray) -> tuple[float, float, tuple]:
    """(log sum over phase paths, max, argmax path) of the joint probability, from the definitions."""
    idx = model.index()
    kappa = model.kappa
    allowed = np.zeros((kappa + 1, kappa), bool)
    for i in range(kappa):
        allowed[i, i] = True
    for a, b in model.edges:
        allowed[idx[a], idx[b]] = True
    for s in model.start:
        allowed[kappa, idx[s]] = True
    joint = model.hyper["likelihood"] == "joint"
    N = len(states) - 1

    def init_row(i, phi):
        sig = np.array([expit(nd.init @ phi) for nd in model.nodes]) * allowed[i]
        return sig / sig.sum()

    def emit(t, j):
        nd = model.nodes[j]
        s, a, s1 = states[t], actions[t], states[t + 1]
        out = multivariate_normal(nd.dynamics.A @ s + nd.dynamics.B @ a, nd.dynamics.Sigma).logpdf(s1)
        if joint:
            out += multivariate_normal(nd.policy.K @ s + nd.policy.k, nd.policy.Sigma).logpdf(a)
        return out

    phis = model.features.phi(states)
    logps, paths = [], []
    for path in itertools.product(range(kappa), repeat=N):
        with np.errstate(divide="ignore"):  # forbidden transitions: log 0
            lp = np.log(init_row(kappa, phis[0])[path[0]]) + emit(0, path[0])
            for t in range(1, N):
                i, j = path[t - 1], path[t]
                beta = expit(model.nodes[i].term @ phis[t])
                lp += np.log((1 - beta) * (i == j) + beta * init_row(i, phis[t])[j]) + emit(t, j)
        logps.append(lp)
        paths.append(path)
    logps = np.array(logps)
    best = int(np.argmax(logps))
    return float(logsumexp(logps)), float(logps[best]), paths[best]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("joint", [True, False])
def test_emission_against_brute_force(seed, joint):
    model = random_model(seed, joint=joint)
    rng = np.random.default_rng(100 + seed)
    states, actions = rng.normal(size=(6, 2)), rng.normal(size=(6, 2))
    steps = starhmm.prepare(model, [Demo("d", np.arange(6) * 0.1, states, actions)])
    assert steps[0].joint is joint
    ref_ll, ref_max, ref_path = brute_force(model, states, actions)
    st = starhmm.fsa_structure(model)
    ll = starhmm.log_likelihoods(model.nodes, st, steps)[0]
    (ll2, path, vll), = starhmm.score(model.nodes, st, steps)
    np.testing.assert_allclose([ll, ll2, vll], [ref_ll, ref_ll, ref_max], rtol=1e-10, atol=1e-10)
    assert tuple(path) == ref_path


def test_joint_adds_exactly_the_policy_density():
    model = random_model(3)
    rng = np.random.default_rng(7)
    states, actions = rng.normal(size=(30, 2)), rng.normal(size=(30, 2))
    demo = Demo("d", np.arange(30) * 0.1, states, actions)
    (sj,) = starhmm.prepare(model, [demo])
    (sd,) = starhmm.prepare(model.with_(hyper={"likelihood": "dynamics"}), [demo])
    ej, ed = starhmm.phase_inputs(model.nodes, sj)[0], starhmm.phase_inputs(model.nodes, sd)[0]
    for i, nd in enumerate(model.nodes):
        pol = multivariate_normal(np.zeros(2), nd.policy.Sigma).logpdf(actions[:-1] - states[:-1] @ nd.policy.K.T
                                                                        - nd.policy.k)
        np.testing.assert_allclose(ej[:, i] - ed[:, i], pol, rtol=1e-10, atol=1e-10)


def _wls(X, Y, w, lam_std, col_scale, n_pen):
    """Direct penalised weighted least squares by an augmented lstsq: rows sqrt(w) [X | Y], plus sqrt(lam)
    rows on the standardised penalised coefficients."""
    p = X.shape[1]
    Xa = np.vstack([X * np.sqrt(w)[:, None], np.sqrt(lam_std) * np.diag(np.r_[col_scale[:n_pen], np.zeros(p - n_pen)])])
    Ya = np.vstack([Y * np.sqrt(w)[:, None], np.zeros((p, Y.shape[1]))])
    return np.linalg.lstsq(Xa, Ya, rcond=None)[0]


@pytest.mark.parametrize("ridge", [0.0, 0.05])
def test_policy_fit_is_weighted_least_squares(ridge):
    rng = np.random.default_rng(4)
    N, n, m = 200, 3, 2
    S = rng.normal(size=(N, n)) * [1.0, 3.0, 0.2] + [0.5, -1.0, 2.0]
    K, k = rng.normal(size=(m, n)), rng.normal(size=m)
    A = S @ K.T + k + 0.1 * rng.normal(size=(N, m))
    w = rng.uniform(0, 1, size=N)
    col = S.std(axis=0)
    pol = dynamics.fit_policy(S, A, w, floor=np.full(m, 1e-12), ridge=ridge, col_scale=col)
    X = np.hstack([S, np.ones((N, 1))])
    coef = _wls(X, A, w, ridge * w.sum(), np.r_[col, 1.0], n)
    np.testing.assert_allclose(pol.K, coef[:n].T, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(pol.k, coef[n], rtol=1e-8, atol=1e-10)
    R = A - X @ coef
    Kstd = coef[:n] * col[:, None]
    Sig = ((R * w[:, None]).T @ R + ridge * w.sum() * Kstd.T @ Kstd) / w.sum()
    np.testing.assert_allclose(pol.Sigma, Sig, rtol=1e-8, atol=1e-12)
    if ridge == 0.0:  # plain WLS recovers the truth
        np.testing.assert_allclose(pol.K, K, atol=0.05)


def test_policy_covariance_floor_and_too_little_weight():
    rng = np.random.default_rng(5)
    S = rng.normal(size=(50, 2))
    A = np.c_[np.ones(50), S[:, 0]]  # a constant action channel: zero residual
    floor = np.array([0.01, 0.02])
    pol = dynamics.fit_policy(S, A, np.ones(50), floor=floor, ridge=0.0)
    assert dynamics.above_floor(pol.Sigma, floor)
    assert pol.Sigma[0, 0] == pytest.approx(0.01, rel=1e-9)
    assert dynamics.fit_policy(S, A, np.r_[np.ones(3), np.zeros(47)], floor=floor, ridge=0.0) is None
    np.testing.assert_allclose(dynamics.action_floor(A, 0.5), [0.5, 0.5 * A[:, 1].var()])


def _joint_chain():
    model = example_chain()
    return model.with_(hyper={**model.hyper, "likelihood": "joint"})


def test_m_step_learns_the_policies_by_weighted_regression():
    model = _joint_chain()
    demos, phases = example_demos(4, np.random.default_rng(0))
    steps = starhmm.prepare(model, demos)
    hyper = starhmm.hyper_of(model)
    scales = starhmm.Scales.of(steps, hyper)
    st = starhmm.fsa_structure(model)
    free = replace(st, free=np.ones(3, bool))
    posts = starhmm.e_step(model.nodes, free, steps)
    new = starhmm.m_step(model.nodes, free, steps, posts, hyper, scales)
    S, A = np.vstack([s.S for s in steps]), np.vstack([s.A for s in steps])
    gamma = np.vstack([p.gamma for p in posts])
    for i, nd in enumerate(new):
        ref = dynamics.fit_policy(S, A, gamma[:, i], floor=scales.action_floor, ridge=hyper["ridge"],
                                  col_scale=scales.col_scale)
        np.testing.assert_allclose(nd.policy.K, ref.K, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(nd.policy.Sigma, ref.Sigma, rtol=1e-12, atol=1e-14)
    # the dynamics likelihood leaves the policies alone
    plain = model.with_(hyper={"offset": False})
    psteps = starhmm.prepare(plain, demos)
    same = starhmm.m_step(plain.nodes, free, psteps, starhmm.e_step(plain.nodes, free, psteps),
                          starhmm.hyper_of(plain), starhmm.Scales.of(psteps, starhmm.hyper_of(plain)))
    assert all(a.policy is b.policy for a, b in zip(same, plain.nodes, strict=True))


def test_steps_and_hyper_must_agree():
    model = _joint_chain()
    demos, _ = example_demos(1, np.random.default_rng(0))
    steps = starhmm.prepare(model.with_(hyper={}), demos)
    with pytest.raises(ValueError, match="another likelihood"):
        starhmm.fit_em(model.nodes, starhmm.fsa_structure(model), steps, starhmm.hyper_of(model))


def test_joint_em_is_monotone_and_recovers_policies():
    model = _joint_chain()
    demos, phases = example_demos(6, np.random.default_rng(1))
    steps = starhmm.prepare(model, demos)
    rng = np.random.default_rng(2)
    start = tuple(replace(nd, init=0.3 * nd.init, term=0.3 * nd.term,
                          dynamics=replace(nd.dynamics, Sigma=10 * nd.dynamics.Sigma),
                          policy=Policy(rng.normal(0, 0.05, (2, 2)), np.zeros(2), 0.01 * np.eye(2)))
                  for nd in model.nodes)
    free = replace(starhmm.fsa_structure(model), free=np.ones(3, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = starhmm.fit_em(start, free, steps, starhmm.hyper_of(model))
    h = np.array(res.history)
    assert np.all(h[:-1] - h[1:] <= 1e-6 * np.abs(h[:-1])), h
    assert h[-1] > h[0] + 100
    S, ph = np.vstack([st.S for st in steps]), np.concatenate(phases)
    for i, (nd, true) in enumerate(zip(res.nodes, model.nodes, strict=True)):
        mean = (S[ph == i] @ nd.policy.K.T + nd.policy.k).mean(axis=0)  # over the phase's own states
        np.testing.assert_allclose(mean, true.policy.k, atol=0.003)
        np.testing.assert_allclose(np.sqrt(np.diag(nd.policy.Sigma)), 0.01, rtol=0.25)


def _with_fsa(model: Model, edges, start, joint: bool) -> Model:
    return model.with_(edges=tuple(edges), start=tuple(start),
                       hyper={**model.hyper, "likelihood": "joint" if joint else "dynamics"})


def test_k_with_policies_pinned_by_hand():
    # example chain: n = m = 2, d = 3; dynamics 4 + 4 + 3 = 11, policy 2*3 + 3 = 9, classifiers 2d = 6 per eta
    chain = example_chain()
    # 0 -> 1 -> 2 from START: eta = 2, 2, 1
    assert n_params(_with_fsa(chain, [(0, 1), (1, 2)], [0], False)) == 5 * 6 + 3 * 11 == 63
    assert n_params(_with_fsa(chain, [(0, 1), (1, 2)], [0], True)) == 63 + 3 * 9 == 90
    # with 2 -> 0: eta = 3, 2, 2
    assert n_params(_with_fsa(chain, [(0, 1), (1, 2), (2, 0)], [0], True)) == 7 * 6 + 3 * 11 + 3 * 9 == 102
    # one node, n = 11, m = 3 (block sorting): eta 1; 2*12 + 121 + 33 + 66 = 244; policy 3*12 + 6 = 42
    rng = np.random.default_rng(0)
    one = Model("one", tuple(f"s{i}" for i in range(11)), ("a", "b", "c"), Features(np.zeros(11), np.ones(11)),
                (Node(0, "only", np.zeros(12), np.zeros(12),
                      Dynamics(np.eye(11), rng.normal(size=(11, 3)), np.eye(11)),
                      Policy(np.zeros((3, 11)), np.zeros(3), np.eye(3))),), (), (0,), hyper={"likelihood": "joint"})
    assert n_params(one) == 244 + 42
    assert n_params(one.with_(hyper={})) == 244


def test_settings_are_checked(tmp_path):
    from itmcd_cli import api
    from itmcd_cli.io.model_file import read_model, write_model

    assert api.parse_hyper("likelihood=joint") == {"likelihood": "joint"}
    assert api.parse_hyper('{"likelihood": "dynamics"}') == {"likelihood": "dynamics"}
    with pytest.raises(ItmcdError, match="expected one of dynamics, joint"):
        api.parse_hyper("likelihood=both")
    model = _joint_chain()
    write_model(tmp_path / "m.yaml", model)
    back = read_model(tmp_path / "m.yaml")
    assert back.hyper["likelihood"] == "joint" and n_params(back) == n_params(model)
    bare = model.with_(nodes=(replace(model.nodes[0], policy=None), *model.nodes[1:]))
    with pytest.raises(ItmcdError) as e:
        check_likelihood(bare, "m.yaml")
    assert e.value.field == "$.nodes[0].policy"
    with pytest.raises(ItmcdError) as e:
        check_likelihood(model.with_(hyper={"likelihood": "both"}), "m.yaml")
    assert e.value.field == "$.hyper.likelihood"


def test_select_refuses_models_of_different_likelihoods():
    from itmcd_cli.model.demos import DemoSet
    from itmcd_cli.select.selection import score_table

    chain = example_chain()
    demos, _ = example_demos(1, np.random.default_rng(0))
    ds = DemoSet(chain.state_names, chain.action_names, 10.0, tuple(demos))
    same = score_table([chain.with_(name="a"), chain.with_(name="b")], ds, "demos")
    assert set(same.models) == {"a", "b"}
    with pytest.raises(ItmcdError) as e:
        score_table([chain.with_(name="a"), _joint_chain().with_(name="b")], ds, "demos")
    assert e.value.field == "$.hyper.likelihood" and "different likelihoods" in str(e.value)
