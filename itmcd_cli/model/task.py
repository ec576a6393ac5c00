"""The task model: an FSA of motion primitives, as frozen data, and its parameter count k.

A node (primitive) i has initiation and termination logistic classifiers over the feature map
phi(s) = [1, (s - mean) / scale] (d = n + 1), linear-Gaussian dynamics
s_{t+1} ~ N(A_i s_t + B_i a_t (+ c_i), Sigma_i) and optionally a linear-Gaussian policy
a_t ~ N(K_i s_t + k_i, Sigma^pi_i), a controller execution acts with, and a heading (:class:`Heading`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.model.fsa import etas

LIKELIHOODS = ("dynamics", "joint")  # the emission: dynamics only (the paper), or dynamics + policy
# hyper-parameters that take one of a few words, the paper's first
CHOICES = {"likelihood": LIKELIHOODS, "new_init": ("gmm", "time")}


def likelihood_of(hyper: dict) -> str:
    """The likelihood setting of hyper-parameters (absent: ``dynamics``, the paper's)."""
    return hyper.get("likelihood", LIKELIHOODS[0])


def scores_policy(hyper: dict) -> bool:
    """Whether demos are scored with each node's policy density as well as its dynamics: under the joint
    likelihood, or with ``score_policy`` (segmentation by the dynamics alone, docs/choices.md 24)."""
    return likelihood_of(hyper) == "joint" or bool(hyper.get("score_policy", False))


def scores_heading(hyper: dict) -> bool:
    """Whether demos are scored with each node's heading too (``score_heading`` beside ``score_policy``, under
    the dynamics likelihood: docs/choices.md 38)."""
    return scores_policy(hyper) and likelihood_of(hyper) != "joint" and bool(hyper.get("score_heading", False))


def bad_choice(hyper: dict) -> tuple[str, str] | None:
    """(key, why) for the first word-valued hyper-parameter (``likelihood``, ``new_init``) that is not a known
    setting; None when each is, or is absent."""
    for key, words in CHOICES.items():
        if key in hyper and hyper[key] not in words:
            return key, f"{key}: expected one of {', '.join(words)}, got {hyper[key]!r}"
    return None


@dataclass(frozen=True)
class Features:
    """Standardisation of the state: ``mean (n,)``, ``scale (n,)`` (> 0)."""

    mean: np.ndarray
    scale: np.ndarray

    def phi(self, states: np.ndarray) -> np.ndarray:
        """``states (T, n)`` -> ``(T, d)`` with a leading bias column."""
        z = (np.asarray(states, float) - self.mean) / self.scale
        return np.hstack([np.ones((z.shape[0], 1)), z])

    @staticmethod
    def fit(states: np.ndarray) -> Features:
        """Mean and standard deviation of ``states (T, n)``; constant columns get scale 1."""
        return Features(*column_scale(states))


def column_scale(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of the columns of ``X (N, p)``; a column whose spread is round-off
    (<= 1e-12 of its magnitude: numpy's std of a constant column need not be 0) gets scale 1."""
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    return mean, np.where(scale > 1e-12 * np.maximum(1.0, np.abs(mean)), scale, 1.0)


@dataclass(frozen=True)
class Dynamics:
    """``s' ~ N(A s + B a + c, Sigma)``: ``A (n, n)``, ``B (n, m)``, ``Sigma (n, n)``, ``c (n,)`` or None.

    ``V (q, q)`` (q = n + m, + 1 with ``c``), when the dynamics were fitted: the inverse of the fit's penalised
    weighted Gram matrix of the raw regressors [s, a (, 1)], so that the mean's uncertainty at a step x is
    Sigma (x^T V x) (the ridge's matrix-normal posterior). A diagnostic only: no likelihood uses it.
    """

    A: np.ndarray
    B: np.ndarray
    Sigma: np.ndarray
    c: np.ndarray | None = None
    V: np.ndarray | None = None

    def mean(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Predicted next states ``(N, n)`` from ``states (N, n)``, ``actions (N, m)``."""
        out = states @ self.A.T + actions @ self.B.T
        return out + self.c if self.c is not None else out

    def leverage(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray | None:
        """``h_t = x_t^T V x_t (N,)``, x_t = [s_t, a_t (, 1)]: how far each step lies from the data the dynamics
        were fitted on, in units of the noise (the predictive covariance is Sigma (1 + h_t)). On the training
        steps h is about p / N (regressors / the fit's steps); h > 1: the mean's uncertainty there exceeds the
        noise, the node extrapolates. None without ``V``."""
        if self.V is None:
            return None
        X = np.hstack([states, actions] + ([np.ones((len(states), 1))] if self.c is not None else []))
        return ((X @ self.V) * X).sum(axis=1)

    @property
    def n_params(self) -> int:
        n, m = self.B.shape
        return n * n + n * m + n * (n + 1) // 2 + (n if self.c is not None else 0)


@dataclass(frozen=True)
class Policy:
    """``a ~ N(K s + k, Sigma)``: ``K (m, n)``, ``k (m,)``, ``Sigma (m, m)``. Counted in k only where demos are
    scored with it (:func:`scores_policy`)."""

    K: np.ndarray
    k: np.ndarray
    Sigma: np.ndarray


@dataclass(frozen=True)
class Heading:
    """Where a node's moving actions head (docs/choices.md 38): the direction of ``K s + k`` (``K (j, n)``,
    ``k (j,)``) over the action channels ``channels`` (j of them, the non-binary ones), and ``spread`` s2 > 0
    (the actions' units squared): at step t the direction of a_t[channels] is von Mises-Fisher about it with
    concentration |a_t[channels]|^2 / s2 (at a scored demo's own pace: :func:`dynamics.log_heading`), as for a
    displacement moving at that speed with isotropic noise of variance s2. Fitted with the node's first
    controller (where its segments end); a modification keeps it."""

    channels: tuple[int, ...]
    K: np.ndarray
    k: np.ndarray
    spread: float

    @property
    def n_params(self) -> int:
        """The direction's non-zero coefficients and the spread."""
        return int(np.count_nonzero(self.K) + np.count_nonzero(self.k)) + 1


def policy_params(n: int, m: int) -> int:
    """Free parameters of a policy over n states and m actions: K, k and Sigma, m(n + 1) + m(m + 1)/2."""
    return m * (n + 1) + m * (m + 1) // 2


@dataclass(frozen=True)
class Node:
    id: int
    name: str
    init: np.ndarray  # (d,) initiation weights, bias first
    term: np.ndarray  # (d,) termination weights, bias first
    dynamics: Dynamics
    policy: Policy | None = None  # the action density (scored under scores_policy)
    controller: Policy | None = None  # what execution acts with, when it is not the policy
    heading: Heading | None = None  # where its moving actions head (scored under scores_heading)

    @property
    def acting(self) -> Policy | None:
        """The controller execution uses: ``controller``, else ``policy``."""
        return self.controller if self.controller is not None else self.policy


@dataclass(frozen=True)
class GMM:
    """Mixture over standardised (s, a): ``weights (C,)``, ``means (C, n+m)``, ``covariances (C, n+m, n+m)``.

    ``center``/``scale`` (n+m,) standardise x = [s, a] as (x - center) / scale (a file without them
    gets the model's state features and unscaled actions).
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    center: np.ndarray
    scale: np.ndarray


@dataclass(frozen=True)
class Model:
    """A task model. ``edges`` and ``start`` refer to node ids; node order is the phase order."""

    name: str
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    features: Features
    nodes: tuple[Node, ...]
    edges: tuple[tuple[int, int], ...]
    start: tuple[int, ...]
    gmm: GMM | None = None
    trained_on: tuple[dict, ...] = ()
    rate_hz: float | None = None  # sampling rate of the demos it was trained on (None: a file from before)
    # the span (slowest, fastest) of its training demos' paces (dynamics.pace; None: a file from before)
    pace: tuple[float, float] | None = None
    hyper: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    # {"demos": {path, sha256}, "share": {node id: float}, "new": [node id]}: what ``correct`` learned from them
    refit: dict = field(default_factory=dict)
    # state channels constant within every training demo that no node regresses on (docs/choices.md 40)
    constants: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.action_names)

    @property
    def kappa(self) -> int:
        return len(self.nodes)

    def index(self) -> dict[int, int]:
        """Node id -> phase index."""
        return {node.id: i for i, node in enumerate(self.nodes)}

    def with_(self, **changes) -> Model:
        return replace(self, **changes)


def check_likelihood(model: Model, where: str) -> None:
    """The model's word-valued settings are known, and where it scores its policies (:func:`scores_policy`)
    every node has one."""
    if (bad := bad_choice(model.hyper)) is not None:
        raise ItmcdError(bad[1], where=where, field=f"$.hyper.{bad[0]}")
    if scores_policy(model.hyper):
        for i, nd in enumerate(model.nodes):
            if nd.policy is None:
                raise ItmcdError(f"node {nd.name!r} has no policy; scoring actions needs one", where=where,
                                 field=f"$.nodes[{i}].policy")


def check_demos(model: Model, ds, where: str) -> None:
    """A demo set must use the model's state and action names, in order, and (when the model records one)
    its sampling rate: dynamics fitted at one rate do not describe demos at another."""
    if tuple(ds.state_names) != model.state_names:
        raise ItmcdError(f"state names {list(ds.state_names)} differ from the model's {list(model.state_names)}",
                         where=where, field="$.state_names")
    if tuple(ds.action_names) != model.action_names:
        raise ItmcdError(f"action names {list(ds.action_names)} differ from the model's {list(model.action_names)}",
                         where=where, field="$.action_names")
    if model.rate_hz is not None and not math.isclose(float(ds.rate_hz), float(model.rate_hz), rel_tol=1e-9):
        raise ItmcdError(f"demos at {float(ds.rate_hz):g} Hz, the model was trained at {float(model.rate_hz):g} Hz",
                         where=where, field="$.rate_hz")


def node_params(model: Model) -> dict[int, int]:
    """Each node's term of eq. 12: eta_i (|w_init| + |w_term|) + |A_i| + |B_i| + |Sigma_i| (+ |c_i|), and where
    demos are scored with the policies (:func:`scores_policy`) its policy's m(n + 1) + m(m + 1)/2, and with the
    headings (:func:`scores_heading`) its heading's (:attr:`Heading.n_params`); the coefficients on the
    model's :attr:`Model.constants` (n, and m in a scored policy, per channel) are not estimated, so not counted.

    eta_i = |parent(i)| + 1(|children(i)| >= 1) (eq. 13), START a parent of the start nodes.
    """
    eta = etas([nd.id for nd in model.nodes], model.edges, model.start)
    d = model.n + 1
    scored = scores_policy(model.hyper)
    pol = policy_params(model.n, model.m) if scored else 0
    fixed = len(model.constants) * (model.n + (model.m if scored else 0))
    head = scores_heading(model.hyper)
    return {nd.id: eta[nd.id] * 2 * d + nd.dynamics.n_params - fixed + pol
            + (nd.heading.n_params if head and nd.heading is not None else 0) for nd in model.nodes}


def n_params(model: Model) -> int:
    """k of eqs. 12-13 for the model's FSA."""
    return sum(node_params(model).values())
