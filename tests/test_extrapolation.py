"""Where a node's dynamics extrapolate: the fit's V against a direct hat matrix and against the predictive
variance it stands for, and the steps ``score`` and ``select`` flag with it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain, example_demos
from itmcd_cli.select import selection
from itmcd_cli.select.scoring import score_model


@pytest.mark.parametrize("offset", [False, True])
def test_leverage_is_the_penalised_hat_matrix_diagonal(offset):
    """h_t = x~_t^T (X~^T W X~ + lam I_pen)^-1 x~_t on the standardised regressors, computed directly; on the
    training steps sum_t w_t h_t is the fit's effective number of regressors (< p, as the ridge shrinks)."""
    rng = np.random.default_rng(5)
    N, n, m = 300, 3, 2
    S = rng.normal(size=(N, n)) * [1.0, 4.0, 0.3] + [0.5, -2.0, 1.0]
    A = rng.normal(size=(N, m)) * [2.0, 0.5]
    S1 = S + A @ rng.normal(size=(m, n)) + 0.05 * rng.normal(size=(N, n))
    w = rng.uniform(0.2, 1.0, size=N)
    ridge = 0.05
    cs = dynamics.regressor_scale(S, A, offset)
    dyn = dynamics.fit_dynamics(S, A, S1, w, floor=np.full(n, 1e-12), ridge=ridge, offset=offset, col_scale=cs)
    X = np.hstack([S, A] + ([np.ones((N, 1))] if offset else []))
    p = X.shape[1]
    Xs = X / cs[:p]
    pen = np.r_[np.ones(n + m), np.zeros(p - n - m)]
    G = Xs.T @ (Xs * w[:, None]) + ridge * w.sum() * np.diag(pen)
    h_direct = np.einsum("tp,pq,tq->t", Xs, np.linalg.inv(G), Xs)
    h = dyn.leverage(S, A)
    np.testing.assert_allclose(h, h_direct, rtol=1e-9)
    dof = float(w @ h)
    assert dof == pytest.approx(np.trace(np.linalg.solve(G, Xs.T @ (Xs * w[:, None]))), rel=1e-9)
    assert 0.5 * p < dof < p
    # far outside the data the leverage grows with the squared distance
    far = dyn.leverage(S[:1] + 50.0, A[:1])
    assert far[0] > 100 * h.max()


def test_leverage_is_the_predictive_variance_inflation():
    """Refitting on fresh noise many times: the prediction error at a step x has variance sigma^2 (1 + h(x)),
    inside the data (h small) and outside it (h > 1), with a negligible ridge."""
    rng = np.random.default_rng(11)
    N, sigma = 40, 0.1
    S = rng.uniform(0.0, 1.0, size=(N, 1))
    A = rng.uniform(-1.0, 1.0, size=(N, 1))
    x_in, x_out = (np.array([[0.5]]), np.array([[0.0]])), (np.array([[4.0]]), np.array([[3.0]]))
    errs = {"in": [], "out": []}
    hs = {}
    for _ in range(4000):
        S1 = S + 0.3 * A - 0.2 * S + 0.05 + sigma * rng.normal(size=(N, 1))
        dyn = dynamics.fit_dynamics(S, A, S1, np.ones(N), floor=np.full(1, 1e-12), ridge=1e-9, offset=True)
        for key, (s, a) in (("in", x_in), ("out", x_out)):
            truth = s + 0.3 * a - 0.2 * s + 0.05 + sigma * rng.normal(size=(1, 1))
            errs[key].append(float((truth - dyn.mean(s, a))[0, 0]))
            hs[key] = float(dyn.leverage(s, a)[0])
    assert hs["in"] < 0.1 < 1.0 < hs["out"]
    for key in ("in", "out"):
        want = sigma**2 * (1.0 + hs[key])
        assert np.var(errs[key]) == pytest.approx(want, rel=0.08), key


def _fitted_chain(seed: int = 2, name: str = "chain3"):
    """example_chain with each node's dynamics refitted on 6 sampled demos' own phases (so each has V)."""
    model = example_chain(name)
    demos, phases = example_demos(6, np.random.default_rng(seed))
    steps = starhmm.prepare(model, demos)
    S, A, S1 = starhmm.stacked(steps)
    ph = np.concatenate(phases)
    nodes = []
    for i, nd in enumerate(model.nodes):
        on = ph == i
        dyn = dynamics.fit_dynamics(S[on], A[on], S1[on], np.ones(on.sum()), floor=np.full(2, 1e-8), ridge=0.01,
                                    offset=False)
        nodes.append(replace(nd, dynamics=dyn))
    return model.with_(nodes=tuple(nodes))


def _demoset(model, demos) -> DemoSet:
    return DemoSet(model.state_names, model.action_names, 10.0, tuple(demos), sha256="x")


def test_score_flags_the_steps_of_a_demo_outside_the_training_region():
    model = _fitted_chain()
    (own,), _ = example_demos(1, np.random.default_rng(40), ids="own{i}")
    moved = Demo("moved", own.t, own.states + [6.0, -4.0], own.actions)
    sc = score_model(model, _demoset(model, [own, moved]))
    inside, outside = sc.demos
    assert inside.extrapolated is not None and inside.extrapolated_steps <= 0.05 * len(inside.path)
    assert outside.extrapolated_steps >= 0.9 * len(outside.path)
    js = sc.to_json()["demos"]
    assert js[1]["extrapolated"]["share"] >= 0.9
    assert set(js[1]["extrapolated"]["nodes"]) <= {"right", "up", "left"}
    assert "extrapolates on" in sc.to_text()
    # a model whose dynamics carry no V (hand-built) says nothing either way
    bare = score_model(example_chain(), _demoset(model, [moved]))
    assert bare.demos[0].extrapolated is None and "extrapolated" not in bare.to_json()["demos"][0]


def test_select_reports_and_warns_when_the_chosen_model_extrapolates():
    model = _fitted_chain()
    (own,), _ = example_demos(1, np.random.default_rng(41), ids="own{i}")
    moved = Demo("moved", own.t, own.states + [6.0, -4.0], own.actions)
    models = [model, _fitted_chain(3, "other")]
    near = selection.score_table(models, _demoset(model, [own]), "demos")
    assert not near.extrapolating(near.decision("aic")[0])
    assert not any("extrapolat" in line for line in selection.decision_lines(near, "aic", models))
    far = selection.score_table(models, _demoset(model, [moved]), "demos")
    chosen = far.decision("aic")[0]
    (demo, ext), = far.extrapolating(chosen)
    assert demo == "moved" and ext["share"] >= selection.EXTRAPOLATION_SHARE
    lines = selection.decision_lines(far, "aic", models)
    assert any(line.strip().startswith(f"{chosen} on moved: extrapolates on") for line in lines)
    rep = selection.report(far, "aic", models)
    assert rep["extrapolated"][chosen]["moved"] == ext and rep["extrapolating"][chosen] == ["moved"]
    assert "extrapolating" not in selection.report(near, "aic", models) or not selection.report(
        near, "aic", models)["extrapolating"].get(near.decision("aic")[0])


def test_the_select_command_warns_on_stderr_and_writes_it_to_the_report(tmp_path):
    import json

    from cli_helpers import itmcd, write_set

    from itmcd_cli.io.model_file import write_model

    a, b = _fitted_chain(), _fitted_chain(3, "other")
    for m in (a, b):
        write_model(tmp_path / f"{m.name}.yaml", m)
    (own,), _ = example_demos(1, np.random.default_rng(41), ids="own{i}")
    moved = Demo("moved", own.t, own.states + [6.0, -4.0], own.actions)
    for name, demo in (("near", own), ("far", moved)):
        write_set(tmp_path / name, _demoset(a, [demo]))
        r = itmcd("select", "--demos", tmp_path / name, "--model", tmp_path / "chain3.yaml",
                  "--model", tmp_path / "other.yaml", "--out", tmp_path / f"sel_{name}")
        assert r.returncode == 0, r.stderr
        warned = [line for line in r.stderr.splitlines() if "extrapolates on" in line]
        rep = json.loads((tmp_path / f"sel_{name}" / "report.json").read_text())
        if name == "near":
            assert not warned and not rep.get("extrapolated", {}).get(rep["selected"])
        else:
            assert len(warned) == 1 and warned[0].startswith(f"itmcd: warning: {rep['selected']} on moved:")
            assert rep["extrapolated"][rep["selected"]]["moved"]["share"] >= 0.9


def test_track_marks_the_steps_whose_phase_extrapolates(tmp_path):
    from cli_helpers import write_set

    from itmcd_cli import api

    model = _fitted_chain()
    (own,), _ = example_demos(1, np.random.default_rng(42), ids="own{i}")
    moved = Demo("moved", own.t, own.states + [6.0, -4.0], own.actions)
    write_set(tmp_path / "demos", _demoset(model, [own, moved]))
    res = api.track(model, tmp_path / "demos")
    rows = list(res.rows())
    lev = {d: np.array([r["leverage"] for r in rows if r["demo"] == d and r["leverage"] is not None])
           for d in ("own0", "moved")}
    assert np.mean(lev["own0"] > 1.0) <= 0.05 and np.mean(lev["moved"] > 1.0) >= 0.9
    # the leverage a row reports is the one of its own phase's node at that step
    r = next(r for r in rows if r["demo"] == "moved" and r["phase"] is not None)
    nd = next(nd for nd in model.nodes if nd.id == r["phase"])
    assert r["leverage"] == pytest.approx(nd.dynamics.leverage(moved.states[:1], moved.actions[:1])[0], rel=1e-12)
    summary = [line for line in res.lines() if line.startswith("moved:")]
    assert len(summary) == 1 and "extrapolates (leverage > 1) on" in summary[0]
    assert any(line.startswith("moved ") and line.endswith("extrapolating") for line in res.lines())
    assert all(row["leverage"] is None for row in api.track(example_chain(), tmp_path / "demos").rows())
