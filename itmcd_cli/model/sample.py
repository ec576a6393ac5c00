"""Sampling demonstrations from a STARHMM (for tests, fixtures and checks of recovery).

Per step t: a_t ~ policy of rho_t, s_{t+1} ~ dynamics of rho_t, eps_t ~ Bernoulli(beta_{rho_t}(s_{t+1}));
if eps_t = 1, rho_{t+1} ~ Init_{rho_t, .}(s_{t+1}) over T(rho_t). rho_1 ~ Init_{START, .}(s_1).
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from itmcd_cli.model.starhmm import Structure
from itmcd_cli.model.task import Model


def _draw_init(model: Model, W: np.ndarray, row: int, phi: np.ndarray, rng: np.random.Generator) -> int:
    sig = expit(np.array([nd.init for nd in model.nodes]) @ phi)
    p = W[row] * sig
    return int(rng.choice(len(p), p=p / p.sum()))


def sample_demo(
    model: Model, structure: Structure, s0: np.ndarray, T: int, rng: np.random.Generator,
    stop_at: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample ``T`` states from ``s0``. Returns ``states (T, n)``, ``actions (T, m)``, ``phases (T-1,)``.

    Every node needs a policy. If ``stop_at`` (a phase index) is given, the demo ends (shorter than T)
    once that phase has terminated.
    """
    W = structure.W
    kappa = model.kappa
    n, m = model.n, model.m
    states = np.zeros((T, n))
    actions = np.zeros((T, m))
    phases = np.zeros(T - 1, dtype=np.int64)
    states[0] = s0
    rho = _draw_init(model, W, kappa, model.features.phi(s0[None])[0], rng)
    for t in range(T - 1):
        nd = model.nodes[rho]
        s = states[t]
        pol = nd.policy
        a = pol.K @ s + pol.k + rng.multivariate_normal(np.zeros(m), pol.Sigma) if m else np.zeros(0)
        actions[t] = a
        mean = nd.dynamics.A @ s + nd.dynamics.B @ a + (nd.dynamics.c if nd.dynamics.c is not None else 0.0)
        states[t + 1] = rng.multivariate_normal(mean, nd.dynamics.Sigma)
        phases[t] = rho
        phi = model.features.phi(states[t + 1][None])[0]
        if rng.random() < expit(nd.term @ phi):
            if stop_at is not None and rho == stop_at:
                return states[: t + 2], actions[: t + 2], phases[: t + 1]
            rho = _draw_init(model, W, rho, phi, rng)
    return states, actions, phases


def example_chain(name: str = "chain3") -> Model:
    """A known 3-node chain on a 2-D point (state x, y; action vx, vy), for tests and the shipped example.

    right (B = I, a ~ (0.05, 0)) until x > 1 -> up (B = 2I, a ~ (0, 0.05)) until y > 1 ->
    left (B = I/2, a ~ (-0.1, 0)) until x < 0. Dynamics noise 0.005, policy noise 0.01.
    """
    from itmcd_cli.model.task import Dynamics, Features, Node, Policy

    feats = Features(np.array([0.5, 0.5]), np.array([0.5, 0.5]))

    def lin(wx: float, wy: float, c: float) -> np.ndarray:
        """Weights over phi for the raw-unit logit wx*x + wy*y + c."""
        return np.array([c + wx * feats.mean[0] + wy * feats.mean[1], wx * feats.scale[0], wy * feats.scale[1]])

    sd, sp = 0.005**2 * np.eye(2), 0.01**2 * np.eye(2)
    spec = [("right", np.eye(2), (0.05, 0.0), lin(0, 0, 3.0), lin(30, 0, -30)),
            ("up", 2 * np.eye(2), (0.0, 0.05), lin(30, 0, -30), lin(0, 30, -30)),
            ("left", 0.5 * np.eye(2), (-0.1, 0.0), lin(0, 30, -30), lin(-30, 0, 0))]
    nodes = tuple(
        Node(i, nm, init, term, Dynamics(np.eye(2), B, sd), Policy(np.zeros((2, 2)), np.array(k), sp))
        for i, (nm, B, k, init, term) in enumerate(spec))
    return Model(name=name, state_names=("x", "y"), action_names=("vx", "vy"), features=feats, nodes=nodes,
                 edges=((0, 1), (1, 2)), start=(0,), hyper={"offset": False})


def example_demos(n: int, rng: np.random.Generator, *, ids: str = "d{i}") -> tuple[list, list[np.ndarray]]:
    """``n`` demos of :func:`example_chain` (10 Hz, start N(0, 0.02^2) per axis, ended when `left`
    terminates, at most 400 states) and their sampled phases ``(T-1,)`` each."""
    from itmcd_cli.model.demos import Demo
    from itmcd_cli.model.starhmm import fsa_structure

    model = example_chain()
    structure = fsa_structure(model)
    demos, phases = [], []
    for i in range(n):
        s, a, ph = sample_demo(model, structure, rng.normal(0.0, 0.02, size=2), 400, rng, stop_at=2)
        demos.append(Demo(ids.format(i=i), np.arange(len(s)) / 10.0, s, a))
        phases.append(ph)
    return demos, phases
