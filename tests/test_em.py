"""EM on data sampled from a known 3-node STARHMM, and the classifier fits it relies on."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from reference_fits import assert_initiation_reaches_reference
from scipy.special import expit

from itmcd_cli.model import classifiers, starhmm
from itmcd_cli.model.sample import example_chain, example_demos


def sampled(seed: int = 0, n_demos: int = 6):
    model = example_chain()
    structure = starhmm.fsa_structure(model)
    demos, phases = example_demos(n_demos, np.random.default_rng(seed))
    return model, structure, demos, phases


def perturbed(nodes, seed: int = 1):
    """B + N(0, 0.3^2) noise, classifier weights x 0.3, Sigma x 10."""
    rng = np.random.default_rng(seed)
    return tuple(replace(nd, init=0.3 * nd.init, term=0.3 * nd.term,
                         dynamics=replace(nd.dynamics, B=nd.dynamics.B + rng.normal(0.0, 0.3, nd.dynamics.B.shape),
                                          Sigma=10.0 * nd.dynamics.Sigma))
                 for nd in nodes)


@pytest.fixture(scope="module")
def em_run():
    model, structure, demos, phases = sampled()
    steps = starhmm.prepare(model, demos)
    start = perturbed(model.nodes)
    free = replace(structure, free=np.ones(model.kappa, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a likelihood drop warning fails the test
        res = starhmm.fit_em(start, free, steps, starhmm.hyper_of(model))
    return model, structure, steps, phases, start, res


def test_sampled_data_visits_every_phase_in_order(em_run):
    _, _, _, phases, _, _ = em_run
    for ph in phases:
        # the chain 0 -> 1 -> 2, each phase used, never going back
        assert list(dict.fromkeys(ph.tolist())) == [0, 1, 2]
        assert np.all(np.diff(ph) >= 0)


def test_em_never_lowers_objective(em_run):
    *_, res = em_run
    h = np.array(res.history)
    assert len(h) >= 3
    assert np.all(np.isfinite(h))
    drops = h[:-1] - h[1:]
    assert np.all(drops <= 1e-6 * np.abs(h[:-1])), drops
    # EM did work: the perturbed start is far worse than the end
    assert h[-1] > h[0] + 10.0
    assert len(res.loglik_history) == len(h)
    assert res.loglik == pytest.approx(res.loglik_history[-1])


def test_em_final_loglik_matches_fresh_e_step(em_run):
    model, structure, steps, _, _, res = em_run
    free = replace(structure, free=np.ones(model.kappa, bool))
    lls = starhmm.log_likelihoods(res.nodes, free, steps)
    assert float(lls.sum()) == pytest.approx(res.loglik, rel=1e-9)


def test_em_recovers_dynamics(em_run):
    model, _, _, _, start, res = em_run
    for fit, truth, st in zip(res.nodes, model.nodes, start, strict=True):
        assert np.abs(st.dynamics.B - truth.dynamics.B).max() > 0.1  # the start really was off
        assert np.abs(fit.dynamics.B - truth.dynamics.B).max() < 0.1
        assert np.abs(fit.dynamics.A - truth.dynamics.A).max() < 0.1
        # noise variance back near 0.005^2 from 10x that
        assert np.all(np.diag(fit.dynamics.Sigma) < 3 * np.diag(truth.dynamics.Sigma))


def test_em_recovers_segmentation(em_run):
    _, structure, steps, phases, start, res = em_run
    vit = starhmm.viterbi(res.nodes, structure, steps)
    correct = np.concatenate([path == ph for (path, _), ph in zip(vit, phases, strict=True)])
    assert correct.size == sum(st.N for st in steps)
    assert correct.mean() >= 0.95


def test_fixed_nodes_stay_bit_identical():
    model, structure, demos, _ = sampled(seed=2, n_demos=4)
    steps = starhmm.prepare(model, demos)
    start = perturbed(model.nodes, seed=3)
    free_mask = np.array([True, False, True])
    res = starhmm.fit_em(start, replace(structure, free=free_mask), steps, starhmm.hyper_of(model))
    assert res.n_iter >= 1
    fixed, moved = res.nodes[1], res.nodes[0]
    for a, b in ((fixed.init, start[1].init), (fixed.term, start[1].term), (fixed.dynamics.A, start[1].dynamics.A),
                 (fixed.dynamics.B, start[1].dynamics.B), (fixed.dynamics.Sigma, start[1].dynamics.Sigma)):
        assert a.tobytes() == b.tobytes()
    assert fixed.dynamics.c is None and fixed.policy is start[1].policy
    # the free ones did move
    assert not np.array_equal(moved.dynamics.B, start[0].dynamics.B)
    assert not np.array_equal(moved.init, start[0].init)


def below_floor_start(seed: int = 5):
    """The true model under a covariance floor (cov_floor 1: the increments' variance) far above its
    Sigma: how ``correct`` refits a node on data whose increments vary more than its training data's."""
    model, structure, demos, _ = sampled(seed=seed, n_demos=4)
    steps = starhmm.prepare(model, demos)
    hyper = {**starhmm.hyper_of(model), "cov_floor": 1.0}
    scales = starhmm.Scales.of(steps, hyper)
    return structure, steps, hyper, scales, tuple(model.nodes)


def test_project_onto_floor_moves_only_free_nodes_below_it():
    structure, steps, hyper, scales, start = below_floor_start()
    from itmcd_cli.model import dynamics
    floor = scales.floor
    assert not any(dynamics.above_floor(nd.dynamics.Sigma, floor) for nd in start)
    out = starhmm.project_onto_floor(start, np.array([True, True, False]), scales, False)
    assert dynamics.above_floor(out[0].dynamics.Sigma, floor) and dynamics.above_floor(out[1].dynamics.Sigma, floor)
    # a diagonal Sigma below the floor in every direction lands on the floor
    assert np.allclose(np.diag(np.diag(start[1].dynamics.Sigma)), start[1].dynamics.Sigma)
    np.testing.assert_allclose(np.diag(out[1].dynamics.Sigma), floor, rtol=1e-9)
    assert out[2] is start[2]  # fixed nodes are never touched
    same = starhmm.project_onto_floor(out, np.ones(3, bool), scales, False)
    assert same[0] is out[0]  # already feasible: the very same node


def test_em_from_below_the_floor_never_lowers_objective():
    structure, steps, hyper, _, start = below_floor_start()
    free = replace(structure, free=np.ones(3, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = starhmm.fit_em(start, free, steps, hyper)
    h = np.array(res.history)
    assert res.n_iter >= 1 and np.all(h[:-1] - h[1:] <= 1e-6 * np.abs(h[:-1])), h


def _own_transitions(seed: int = 6, n_demos: int = 4):
    """The 3-node chain's demos under a fully connected structure, the first half keeping the chain's own
    transitions (``Steps.allowed``), as a prior demo does in an edge candidate's EM."""
    model, chain, demos, _ = sampled(seed=seed, n_demos=n_demos)
    steps = starhmm.prepare(model, demos)
    full = starhmm.Structure(np.ones_like(chain.allowed), np.ones(model.kappa, bool))
    half = n_demos // 2
    own = [replace(st, allowed=chain.allowed) for st in steps[:half]] + steps[half:]
    return model, chain, full, steps, own, half


def test_a_demo_with_its_own_transitions_is_inferred_under_them():
    model, chain, full, steps, own, half = _own_transitions()
    start = perturbed(model.nodes, seed=7)
    got = starhmm.e_step(start, full, own)
    under_chain = starhmm.e_step(start, chain, steps[:half])
    under_full = starhmm.e_step(start, full, steps[half:])
    for p, q in zip(got, under_chain + under_full, strict=True):
        assert np.array_equal(p.gamma, q.gamma) and p.loglik == q.loglik
    # and the chain does constrain: the same demo under the full structure has another posterior
    assert not np.allclose(starhmm.e_step(start, full, steps[:1])[0].gamma, got[0].gamma)
    paths = starhmm.viterbi(start, full, own)
    for p, _ in paths[:half]:
        assert np.all(np.diff(p) >= 0)  # the chain never goes back


def test_initiations_normalise_each_demo_over_its_own_transitions():
    model, chain, full, steps, own, half = _own_transitions()
    start = perturbed(model.nodes, seed=7)
    hyper = starhmm.hyper_of(model)
    # every demo keeping the chain: exactly the fit under the chain's structure
    every = [replace(st, allowed=chain.allowed) for st in steps]
    posts = starhmm.e_step(start, chain, steps)
    free_chain = replace(chain, free=np.ones(model.kappa, bool))
    a = starhmm.fit_initiations(start, full, every, posts, hyper)
    b = starhmm.fit_initiations(start, free_chain, steps, posts, hyper)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x.init, y.init, rtol=1e-9, atol=1e-12)
    # a mix: the fit is a stationary point of the sum of the two groups' objectives, each with its own W
    posts = starhmm.e_step(start, full, own)
    fit = starhmm.fit_initiations(start, full, own, posts, hyper)
    Wt = np.array([nd.init for nd in fit])
    grad = np.zeros_like(Wt)
    for group, W, l2 in ((slice(0, half), chain.W, hyper["l2"]), (slice(half, None), full.W, None)):
        sts, ps = own[group], posts[group]
        rows = np.zeros((sum(st.N for st in sts), model.kappa + 1))
        rows[:, :model.kappa] = np.vstack([p.term_post for p in ps])
        rows[np.cumsum([0] + [st.N for st in sts[:-1]]), model.kappa] = 1.0
        _, g = classifiers.initiation_objective(Wt, np.vstack([st.Phi for st in sts]),
                                                np.vstack([p.enter_post for p in ps]), rows, W, l2 or 0.0,
                                                np.ones(model.kappa, bool))
        grad += g
        if l2 is None:  # the penalty counted once: take the bias term back out of this group's gradient
            grad[:, 0] += classifiers.INIT_BIAS_L2 * Wt[:, 0]
    assert np.abs(grad).max() < 1e-6 * (1 + sum(st.N for st in own)), np.abs(grad).max()
    # and it is not the fit that normalises every demo over the full structure's children
    other = starhmm.fit_initiations(start, full, steps, posts, hyper)
    assert not np.allclose(np.array([nd.init for nd in other]), Wt, atol=1e-4)


def test_em_with_demos_keeping_their_own_transitions_never_lowers_its_objective():
    model, chain, full, steps, own, half = _own_transitions()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a likelihood drop warning fails the test
        res = starhmm.fit_em(perturbed(model.nodes, seed=8), full, own, starhmm.hyper_of(model))
    h = np.array(res.history)
    assert res.n_iter >= 2 and np.all(h[1:] >= h[:-1] - 1e-6 * np.abs(h[:-1]))
    assert float(starhmm.log_likelihoods(res.nodes, full, own).sum()) == pytest.approx(res.loglik, rel=1e-9)


def test_nothing_free_means_no_iterations():
    model, structure, demos, _ = sampled(seed=4, n_demos=2)
    steps = starhmm.prepare(model, demos)
    res = starhmm.fit_em(model.nodes, structure, steps, starhmm.hyper_of(model))
    assert res.n_iter == 0 and res.converged
    assert res.nodes == tuple(model.nodes)


# ---------------------------------------------------------------- initiation objective


def init_problem(seed: int = 0):
    rng = np.random.default_rng(seed)
    N, kappa, d = 40, 3, 3
    Phi = np.hstack([np.ones((N, 1)), rng.normal(size=(N, d - 1))])
    Wt = rng.normal(size=(kappa, d))
    allowed = np.array([[1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 0]], dtype=bool)
    pi = rng.uniform(0.5, 2.0, size=allowed.shape)
    W = allowed * pi
    # expected initiations from i (rows) and entries into j consistent with them
    rows = rng.uniform(0.0, 1.0, size=(N, kappa + 1)) * (rng.random((N, kappa + 1)) < 0.6)
    enter = np.zeros((N, kappa))
    for t in range(N):
        for i in range(kappa + 1):
            if rows[t, i] > 0:
                split = rng.dirichlet(np.ones(kappa)) * W[i]
                enter[t] += rows[t, i] * split / split.sum()
    return Wt, Phi, enter, rows, W


def brute_objective(Wt, Phi, enter, rows, W, l2, free):
    """J written out term by term with plain loops (the bias of a free row has the tiny INIT_BIAS_L2)."""
    J = 0.0
    N, kappa = enter.shape
    for t in range(N):
        s = [1.0 / (1.0 + np.exp(-Wt[j] @ Phi[t])) for j in range(kappa)]
        for j in range(kappa):
            J += enter[t, j] * np.log(s[j])
        for i in range(kappa + 1):
            if rows[t, i] > 0:
                J -= rows[t, i] * np.log(sum(W[i, k] * s[k] for k in range(kappa)))
    for j in range(kappa):
        if free[j]:
            J -= 0.5 * l2 * float(Wt[j, 1:] @ Wt[j, 1:]) + 0.5 * classifiers.INIT_BIAS_L2 * Wt[j, 0] ** 2
    return J


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_initiation_objective_value_and_gradient(seed):
    Wt, Phi, enter, rows, W = init_problem(seed)
    free = np.array([True, False, True])
    l2 = 0.7
    J, grad = classifiers.initiation_objective(Wt, Phi, enter, rows, W, l2, free)
    assert J == pytest.approx(brute_objective(Wt, Phi, enter, rows, W, l2, free), rel=1e-10)
    assert grad.shape == Wt.shape
    assert np.all(grad[1] == 0.0)
    h = 1e-6
    for j in np.flatnonzero(free):
        for c in range(Wt.shape[1]):
            Wp, Wm = Wt.copy(), Wt.copy()
            Wp[j, c] += h
            Wm[j, c] -= h
            fd = (classifiers.initiation_objective(Wp, Phi, enter, rows, W, l2, free)[0]
                  - classifiers.initiation_objective(Wm, Phi, enter, rows, W, l2, free)[0]) / (2 * h)
            assert grad[j, c] == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_initiation_gradient_with_large_logits():
    # saturated sigmoids (|logit| ~ 40) must not break the value or the gradient
    Wt, Phi, enter, rows, W = init_problem(5)
    Wt = Wt * 15.0
    free = np.ones(3, bool)
    J, grad = classifiers.initiation_objective(Wt, Phi, enter, rows, W, 0.1, free)
    assert np.isfinite(J) and np.all(np.isfinite(grad))
    h = 1e-5
    Wp, Wm = Wt.copy(), Wt.copy()
    Wp[0, 1] += h
    Wm[0, 1] -= h
    fd = (classifiers.initiation_objective(Wp, Phi, enter, rows, W, 0.1, free)[0]
          - classifiers.initiation_objective(Wm, Phi, enter, rows, W, 0.1, free)[0]) / (2 * h)
    assert grad[0, 1] == pytest.approx(fd, rel=1e-4, abs=1e-5)


def test_initiation_objective_refuses_a_point_whose_arithmetic_overflows():
    """One step from START, where only node 0 may begin, with node 0's logit -720 and node 1's 0: node 0's
    scaled sigmoid is a denormal (~e^-720), 1 / it overflows, and the gradient is not finite. The value is
    -inf there (no Newton step accepts the point) and no RuntimeWarning escapes; 30 nats less extreme, both
    are finite."""
    import warnings

    Phi, enter = np.ones((1, 1)), np.array([[1.0, 0.0]])
    rows, W = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    free = np.ones(2, bool)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        J, _g = classifiers.initiation_objective(np.array([[-720.0], [0.0]]), Phi, enter, rows, W, 1.0, free)
        assert J == -np.inf
        J, g = classifiers.initiation_objective(np.array([[-690.0], [0.0]]), Phi, enter, rows, W, 1.0, free)
        assert np.isfinite(J) and np.all(np.isfinite(g))


def test_fit_initiation_improves_and_keeps_fixed_rows():
    Wt, Phi, enter, rows, W = init_problem(3)
    free = np.array([False, True, True])
    fit = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=0.5, free=free)
    out = fit.Wt
    J0 = classifiers.initiation_objective(Wt, Phi, enter, rows, W, 0.5, free)[0]
    J1, g1 = classifiers.initiation_objective(out, Phi, enter, rows, W, 0.5, free)
    assert J1 > J0 and fit.converged
    assert out[0].tobytes() == Wt[0].tobytes()
    assert np.abs(g1[free]).max() < 1e-5  # a stationary point in the free rows


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_initiation_hessian_equals_finite_differences(seed):
    Wt, Phi, enter, rows, W = init_problem(seed)
    free = np.array([True, False, True]) if seed % 2 else np.ones(3, bool)
    H = classifiers.initiation_hessian(Wt, Phi, enter, rows, W, 0.7, free)
    fi = np.flatnonzero(free)
    d = Wt.shape[1]
    assert H.shape == (len(fi) * d, len(fi) * d)
    h = 1e-6
    for a, j in enumerate(fi):
        for c in range(d):
            Wp, Wm = Wt.copy(), Wt.copy()
            Wp[j, c] += h
            Wm[j, c] -= h
            gp = classifiers.initiation_objective(Wp, Phi, enter, rows, W, 0.7, free)[1][fi].ravel()
            gm = classifiers.initiation_objective(Wm, Phi, enter, rows, W, 0.7, free)[1][fi].ravel()
            np.testing.assert_allclose(H[:, a * d + c], (gp - gm) / (2 * h), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_newton_initiation_reaches_a_tightly_converged_reference(seed):
    """From the same start, the Newton fit and scipy's BFGS run to a tight tolerance end at the same
    optimum (to 1e-6 in the objective)."""
    Wt, Phi, enter, rows, W = init_problem(seed)
    assert_initiation_reaches_reference(Wt, Phi, enter, rows, W, l2=0.3, free=np.array([True, True, seed % 3 != 0]))


def test_initiation_fit_reports_non_convergence():
    Wt, Phi, enter, rows, W = init_problem(4)
    free = np.ones(3, bool)
    fit = classifiers.fit_initiation(Wt * 5.0, Phi, enter, rows, W, l2=0.3, free=free, max_iter=1)
    assert not fit.converged and fit.iterations == 1 and fit.grad_max > 0
    full = classifiers.fit_initiation(Wt * 5.0, Phi, enter, rows, W, l2=0.3, free=free)
    assert full.converged and full.iterations > 1


def test_initiation_objective_is_well_posed_where_a_node_has_no_entry_mass():
    """Node 2 is never entered: without the bias penalty its bias would run to -inf; with it, the fit
    converges to a finite bias."""
    Wt, Phi, enter, rows, W = init_problem(2)
    enter = enter.copy()
    enter[:, 0] += enter[:, 2]
    enter[:, 2] = 0.0
    free = np.ones(3, bool)
    fit = classifiers.fit_initiation(Wt, Phi, enter, rows, W, l2=0.3, free=free)
    assert fit.converged and np.all(np.isfinite(fit.Wt)) and fit.Wt[2, 0] < 0
    # strictly concave at the optimum (a unique maximiser): every eigenvalue of the Hessian is below
    # -INIT_BIAS_L2 / 2; without the bias penalty node 2's bias direction is flat (eigenvalue ~ 0)
    H = classifiers.initiation_hessian(fit.Wt, Phi, enter, rows, W, 0.3, free)
    assert np.linalg.eigvalsh(H).max() < -5e-5  # INIT_BIAS_L2 = 1e-4


# ---------------------------------------------------------------- logistic regression


def test_fit_logistic_beats_perturbations():
    rng = np.random.default_rng(0)
    N = 300
    X = np.hstack([np.ones((N, 1)), rng.normal(size=(N, 3))])
    p = expit(X @ np.array([0.3, 2.0, -1.0, 0.5]))
    pos = p * rng.uniform(0.5, 1.5, N)
    neg = (1 - p) * rng.uniform(0.5, 1.5, N)
    l2 = 0.5
    w = classifiers.fit_logistic(X, pos, neg, l2=l2)
    best = classifiers.logistic_objective(X, pos, neg, w, l2)
    for scale in (1e-3, 1e-2, 1e-1, 1.0):
        for _ in range(25):
            other = w + rng.normal(0.0, scale, w.shape)
            assert classifiers.logistic_objective(X, pos, neg, other, l2) <= best + 1e-9
    # the gradient (written out independently) vanishes at the optimum
    s = expit(X @ w)
    grad = X.T @ (pos * (1 - s) - neg * s) - l2 * np.r_[0.0, w[1:]]
    assert np.abs(grad).max() < 1e-4


def test_fit_logistic_bias_unpenalised():
    # only positives -> the bias should run far positive (no penalty holds it back), slope stays ~0
    rng = np.random.default_rng(1)
    X = np.hstack([np.ones((50, 1)), rng.normal(size=(50, 1))])
    w = classifiers.fit_logistic(X, np.ones(50), np.zeros(50), l2=1.0)
    assert w[0] > 5.0
    assert abs(w[1]) < 0.5


def test_pu_learning_beats_unlabeled_as_negative():
    rng = np.random.default_rng(0)

    def draw(n):
        x = rng.uniform(-1.0, 1.0, size=(n, 2))
        y = rng.random(n) < expit(12.0 * (x[:, 0] + 0.3 * x[:, 1] - 0.1))  # a known positive region
        return np.hstack([np.ones((n, 1)), x]), y

    X, y = draw(2000)
    labelled = y & (rng.random(len(y)) < 0.3)  # SCAR: 30% of the positives are labelled
    X_pos, X_unl = X[labelled], X[~labelled]
    w_pu = classifiers.fit_pu(X_pos, X_unl, l2=0.1, rng=np.random.default_rng(1))
    lab = labelled.astype(float)
    w_plain = classifiers.fit_logistic(X, lab, 1 - lab, l2=0.1)

    X_test, y_test = draw(4000)
    acc_pu = np.mean((X_test @ w_pu > 0) == y_test)
    acc_plain = np.mean((X_test @ w_plain > 0) == y_test)
    assert acc_pu >= 0.9
    assert acc_pu > acc_plain + 0.2
    # and the PU model's probabilities are calibrated-ish: mean predicted positive rate near the truth
    assert abs(expit(X_test @ w_pu).mean() - y_test.mean()) < 0.1
