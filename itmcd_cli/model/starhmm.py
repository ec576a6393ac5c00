"""The STARHMM of a task model, and EM over a chosen set of free parameters.

Phases index the model's nodes. For step t (s_t, a_t) -> s_{t+1} of a demo (N = T - 1 steps):

    emission      log N(s_{t+1}; A_i s_t + B_i a_t (+ c_i), Sigma_i)
                  (+ log N(a_t; K_i s_t + k_i, Sigma^pi_i) with the joint likelihood)
    termination   beta_i(s_t) = sigmoid(w_i^term . phi(s_t))
    initiation    Init_ij(s_t) = [j in T(i)] sigmoid(w_j^init . phi(s_t)) pi_ij / sum_k (same for k)
    transition    M_t[i, j] = (1 - beta_i) [i = j] + beta_i Init_ij          (t >= 1)
    first phase   Init_{START, j}(s_1)

The allowed-transition function T and the transition weights pi are a :class:`Structure`; which nodes' parameters
EM may move is its ``free`` mask. P(s_1) is common to every model and left out, and so is P(a_t) with the
paper's dynamics-only likelihood (``likelihood: dynamics``); ``likelihood: joint`` models the actions too,
with each node's policy (learned in the M-step like the dynamics).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from itmcd_cli.model import classifiers, dynamics, kernels
from itmcd_cli.model.fsa import allowed_fsa
from itmcd_cli.model.task import Dynamics, Model, Node, Policy, likelihood_of, scores_heading, scores_policy

DEFAULT_HYPER = {
    "l2": 1.0,          # L2 penalty on standardised classifier weights (biases: none, initiation 1e-4)
    "ridge": 1e-6,      # ridge on standardised dynamics coefficients, times the number of steps
    "cov_floor": 0.01,  # Sigma_i >= cov_floor * diag(var of one-step increments)
    "offset": False,    # dynamics offset c_i (eq. 6 has none); counted in k when used
    "tol": 1e-5,        # EM stops when the objective changes by less than tol nats per step
    "max_iter": 50,
    "min_phase": 0.0,   # seconds: Viterbi paths that build an FSA keep every phase this long (0: the paper)
    "anomaly_margin": 0.0,  # nats: new-node points score this far below the training points' 1% quantile
    "anomaly_heldout": False,  # that quantile of held-out prior steps (leave one demo out), not in-sample
    "likelihood": "dynamics",  # "dynamics": the paper's emission; "joint": + each node's policy density
    "drop_variants": False,  # correct: a new node starting and ending where an existing one does is not new
    "initiation_followed": False,  # user init: initiation positives are the parents' goals this node followed
    "merge_primitives": False,  # GMM init: merge segment types one node's emission explains (BIC)
    "score_policy": False,  # score (select) demos' actions too, under policies fitted on EM's last posteriors
    "score_heading": False,  # with score_policy: score where the moving actions head too, and segment by it
    # (measured, not the default: docs/choices.md 38)
    "new_init": "gmm",  # correct: new nodes start from a GMM over the anomalous (s, a), or "time": in time order
    "initiation_gained": False,  # correct: a fixed node given a new parent refits its initiation, a node given a
    # new child the choice among its children
    "prune_learned": False,  # correct: a transition the corrective demos learn must pay for itself
    "prior_keeps_fsa": False,  # correct: in an edge candidate's EM the prior demos keep the model's transitions
    "skip_constants": False,  # init: no node regresses on the channels constant within every demo (choice 40)
}


NEGLIGIBLE = 1e-12  # posterior weight below which a step is left out of a classifier's M-step


def hyper_of(model: Model) -> dict:
    return {**DEFAULT_HYPER, **{k: v for k, v in model.hyper.items() if k in DEFAULT_HYPER}}


def is_joint(hyper: dict) -> bool:
    """Whether the hyper-parameters ask for the joint (dynamics + policy) likelihood."""
    return likelihood_of(hyper) == "joint"


@dataclass(frozen=True)
class Steps:
    """One demo prepared for inference: ``S (N, n)``, ``A (N, m)``, ``S1 (N, n)``, ``Phi (N, d)``; ``joint``:
    the actions are emitted (each node's policy density is part of the emission) rather than given; ``pace``:
    how fast the demo moves relative to the model's training demos (the policies' means of the moving
    channels are scaled by it, :func:`dynamics.paced`; docs/choices.md 32); ``heading``: the direction of the
    moving actions is scored under each node's heading (:func:`dynamics.log_heading`; docs/choices.md 38);
    ``allowed (kappa+1, kappa)``: the transitions this demo may take when they are not the structure's (a prior
    demo in an edge candidate's EM keeps the model's own, docs/choices.md 39; None: the structure's)."""

    S: np.ndarray
    A: np.ndarray
    S1: np.ndarray
    Phi: np.ndarray
    joint: bool = False
    pace: float = 1.0
    heading: bool = False
    allowed: np.ndarray | None = None

    @property
    def N(self) -> int:
        return self.S.shape[0]


def stacked(steps: Sequence[Steps]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every demo's steps one after another: ``S (N, n)``, ``A (N, m)``, ``S1 (N, n)``."""
    return tuple(np.vstack([getattr(st, f) for st in steps]) for f in ("S", "A", "S1"))


def prepare(model: Model, demos, *, scoring: bool = False, segmenting: bool = False) -> list[Steps]:
    """Steps of each demo (objects with ``states (T, n)`` and ``actions (T, m)``), T >= 2, under the model's
    likelihood setting; ``scoring``: for a score, which includes the actions under ``score_policy`` too (at
    the model's pace: :func:`at_own_pace` sets a whole demo's own); ``scoring`` or ``segmenting`` (the FSA
    update's paths): with the headings under ``score_heading``."""
    hyper = hyper_of(model)
    joint = is_joint(hyper) or (scoring and scores_policy(hyper))
    heading = (scoring or segmenting) and scores_heading(hyper)
    out = []
    for d in demos:
        s, a = np.asarray(d.states, float), np.asarray(d.actions, float)
        out.append(Steps(s[:-1], a[:-1], s[1:], model.features.phi(s[:-1]), joint, heading=heading))
    return out


def at_own_pace(model: Model, steps: Sequence[Steps]) -> list[Steps]:
    """Whole demos' ``steps`` each at its own pace where their actions are scored (``joint``):
    :func:`dynamics.pace_factor` against the span of the model's training demos' paces (``model.pace``)."""
    return [replace(st, pace=dynamics.pace_factor(st.A, model.pace)) if st.joint else st for st in steps]


@dataclass(frozen=True)
class Structure:
    """Allowed transitions ``allowed (kappa+1, kappa)`` (last row START), transition weights ``pi`` (None:
    uniform), ``free (kappa,)``."""

    allowed: np.ndarray
    free: np.ndarray
    pi: np.ndarray | None = None

    @property
    def W(self) -> np.ndarray:
        p = np.ones(self.allowed.shape) if self.pi is None else self.pi
        return self.allowed * p

    def kernel_args(self, st: Steps | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(allowed, pi) for the kernels; with a demo ``st``, the transitions it may take: its own
        (:attr:`Steps.allowed`, docs/choices.md 39) or the structure's."""
        allowed = self.allowed if st is None or st.allowed is None else st.allowed
        return allowed, (np.ones(self.allowed.shape) if self.pi is None else self.pi)


def fsa_structure(model: Model) -> Structure:
    """T(i) = {i} ∪ children(i) (eq. 10), nothing free: how a model is scored."""
    allowed = allowed_fsa([nd.id for nd in model.nodes], model.edges, model.start)
    return Structure(allowed, np.zeros(model.kappa, bool))


def log_emissions(dyns: Sequence[Dynamics], pols: Sequence[Policy] | None, S: np.ndarray, A: np.ndarray,
                  S1: np.ndarray) -> np.ndarray:
    """Each step's log emission under each node, (N, K): log N(s_{t+1}; A_i s_t + B_i a_t (+ c_i), Sigma_i),
    plus log N(a_t; K_i s_t + k_i, Sigma^pi_i) when the policies ``pols`` are given (the joint likelihood)."""
    out = dynamics.log_emission(list(dyns), S, A, S1)
    return out if pols is None else out + dynamics.log_policy(list(pols), S, A)


def phase_inputs(nodes: Sequence[Node], st: Steps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log_emit, init_logit, term_logit), each (N, kappa), for one demo."""
    if st.joint:
        missing = [nd.name for nd in nodes if nd.policy is None]
        if missing:
            raise ValueError(f"the joint likelihood needs every node's policy; {missing[0]!r} has none")
    pols = None
    if st.joint:
        pols = [nd.policy for nd in nodes]
        if st.pace != 1.0:
            move = ~dynamics.binary_channels(st.A)
            pols = [dynamics.paced(p, st.pace, move) for p in pols]
    log_emit = log_emissions([nd.dynamics for nd in nodes], pols, st.S, st.A, st.S1)
    if st.heading:
        log_emit = log_emit + dynamics.log_heading([nd.heading for nd in nodes], st.S, st.A, st.pace)
    init_logit = st.Phi @ np.array([nd.init for nd in nodes]).T
    term_logit = st.Phi @ np.array([nd.term for nd in nodes]).T
    return log_emit, init_logit, term_logit


def e_step(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps]) -> list[kernels.Posterior]:
    return [kernels.forward_backward(*phase_inputs(nodes, st), *structure.kernel_args(st)) for st in steps]


def log_likelihoods(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps]) -> np.ndarray:
    """Marginal log-likelihood of each demo: (D,)."""
    return np.array([kernels.log_likelihood(*phase_inputs(nodes, st), *structure.kernel_args(st)) for st in steps])


def score(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps]) -> list[tuple[float, np.ndarray, float]]:
    """Per demo, from one set of emissions and transition pieces: (marginal log-likelihood, Viterbi path
    (N,) of phase indices, its joint log-probability)."""
    return [kernels.log_likelihood_and_viterbi(*phase_inputs(nodes, st), *structure.kernel_args(st)) for st in steps]


def path_leverage(nodes: Sequence[Node], S: np.ndarray, A: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each step's :meth:`Dynamics.leverage` under its phase on ``path (N,)`` (phase indices; -1: none), for the
    steps ``S (N, n)``, ``A (N, m)``: (N,), NaN where the phase is -1 or its dynamics carry no ``V``."""
    h = np.full(len(path), np.nan)
    for i in np.unique(path[path >= 0]):
        on = path == i
        v = nodes[i].dynamics.leverage(S[on], A[on])
        if v is not None:
            h[on] = v
    return h


def extrapolated(nodes: Sequence[Node], st: Steps, path: np.ndarray) -> dict[int, int] | None:
    """Steps of the phase ``path (N,)`` on which the phase's dynamics extrapolate (:func:`path_leverage` > 1),
    per phase index with any; None when no phase on the path has ``V``."""
    h = path_leverage(nodes, st.S, st.A, path)
    if np.isnan(h).all():
        return None
    far = h > 1.0
    return {int(i): int(np.count_nonzero(far & (path == i))) for i in np.unique(path[far])}


def viterbi(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps],
            min_steps: Sequence[int] | None = None) -> list[tuple[np.ndarray, float]]:
    """Most probable phase path (N,) (phase indices) and its joint log-probability, per demo.

    ``min_steps (D,)``: the shortest segment each demo's path may have (None: 1, any path).
    """
    mins = [1] * len(steps) if min_steps is None else list(min_steps)
    return [kernels.viterbi(*phase_inputs(nodes, st), *structure.kernel_args(st), d)
            for st, d in zip(steps, mins, strict=True)]


def _steps(seconds: float, dt: float | None) -> int:
    """The number of steps of ``dt`` seconds lasting ``seconds`` (at least 1; 1 when either is unset)."""
    return max(1, int(round(seconds / dt))) if seconds > 0 and dt else 1


def phase_steps(demos, seconds: float) -> list[int]:
    """Per demo (with times ``t (T,)`` in seconds), the number of steps lasting ``seconds`` (at least 1)."""
    out = []
    for d in demos:
        dt = np.diff(np.asarray(d.t, float))
        out.append(_steps(seconds, float(np.median(dt)) if dt.size else None))
    return out


def model_min_steps(model: Model) -> int:
    """The steps of the model's ``min_phase`` (seconds) at the rate it was trained at (1 when either is
    unset): :func:`phase_steps` of a demo at that rate."""
    return _steps(float(hyper_of(model)["min_phase"]), 1.0 / float(model.rate_hz) if model.rate_hz else None)


def penalty(nodes: Sequence[Node], l2: float, scales: Scales | None = None, lams: np.ndarray | None = None,
            joint: bool = False) -> float:
    """What EM's M-step subtracts from the log-likelihood: the classifiers' L2 penalty and, given the
    scales and each node's ridge ``lams (kappa,)``, the dynamics' ridge penalty (dynamics.ridge_penalty)
    and, with the ``joint`` likelihood, the policies' (dynamics.policy_ridge_penalty)."""
    out = sum(classifiers.initiation_penalty(nd.init, l2) + 0.5 * l2 * float(nd.term[1:] @ nd.term[1:])
              for nd in nodes)
    if scales is not None and lams is not None:
        out += sum(dynamics.ridge_penalty(nd.dynamics, scales.col_scale, lam)
                   for nd, lam in zip(nodes, lams, strict=True))
        if joint:
            out += sum(dynamics.policy_ridge_penalty(nd.policy, scales.col_scale, lam)
                       for nd, lam in zip(nodes, lams, strict=True))
    return out


@dataclass(frozen=True)
class Scales:
    """Data-derived scales fixed for one EM run: dynamics covariance floor (n,), regressor std (n+m(+1),),
    policy covariance floor (m,); ``constants (n,)`` bool: the state channels no node regresses on (the
    model's :attr:`Model.constants`, docs/choices.md 40)."""

    floor: np.ndarray
    col_scale: np.ndarray
    action_floor: np.ndarray
    constants: np.ndarray | None = None

    @staticmethod
    def of(steps: Sequence[Steps], hyper: dict, constants: np.ndarray | None = None) -> Scales:
        """The scales of these demos' ``steps``; ``constants``: the model's (None: the channels constant within
        every one of them under the hyper-parameter ``skip_constants``, :func:`dynamics.demo_constants`)."""
        S, A, _ = stacked(steps)
        floor = dynamics.increment_floor([(st.S, st.A, st.S1) for st in steps], hyper["cov_floor"])
        if constants is None and hyper["skip_constants"]:
            constants = dynamics.demo_constants(np.vstack([st.S, st.S1[-1:]]) for st in steps)
        return Scales(floor, dynamics.regressor_scale(S, A, hyper["offset"]),
                      dynamics.action_floor(A, hyper["cov_floor"]),
                      None if constants is None or not np.any(constants) else np.asarray(constants, bool))

    def policy(self, S: np.ndarray, A: np.ndarray, w: np.ndarray, ridge: float,
               ref_weight: float | None = None):
        """:func:`dynamics.fit_policy` on ``S (N, n)``, ``A (N, m)``, weights ``w (N,)`` with these scales."""
        return dynamics.fit_policy(S, A, w, floor=self.action_floor, ridge=ridge, col_scale=self.col_scale,
                                   ref_weight=ref_weight, constants=self.constants)


def constants_names(state_names: Sequence[str], scales: Scales) -> tuple[str, ...]:
    """The names of ``scales``' constant channels (:attr:`Model.constants`)."""
    return () if scales.constants is None else tuple(np.asarray(state_names)[scales.constants].tolist())


def model_scales(model: Model, steps: Sequence[Steps]) -> Scales:
    """:meth:`Scales.of` the ``steps`` with the model's own :attr:`Model.constants`."""
    mask = np.isin(model.state_names, model.constants)
    return Scales.of(steps, hyper_of(model), constants=mask)


def m_step(
    nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps], posts: Sequence[kernels.Posterior],
    hyper: dict, scales: Scales, ref_weight: np.ndarray | None = None,
) -> tuple[Node, ...]:
    """Maximise the expected complete-data log-likelihood (minus penalties) over the free nodes.

    ``ref_weight (kappa,)`` fixes each node's ridge at ``ridge × ref_weight`` (EM passes the weights of
    its first E-step, so the objective stays the same through a run); None uses the current weights.
    """
    free = np.asarray(structure.free, bool)
    joint = _joint(steps, hyper)
    S, A, S1 = stacked(steps)
    gamma = np.vstack([p.gamma for p in posts])
    # termination pairs: features phi(s_t), t >= 1, label eps_{t-1} for phase rho_{t-1}
    tX = np.vstack([st.Phi[1:] for st in steps])
    tpos = np.vstack([p.term_post[1:] for p in posts])
    tall = np.vstack([p.gamma[:-1] for p in posts])

    new = list(nodes)
    fi = np.flatnonzero(free)
    if fi.size:
        dyns, pols = dynamics.fit_dynamics_nodes(
            S, A, S1, gamma[:, fi], floor=scales.floor, ridge=hyper["ridge"], offset=hyper["offset"],
            col_scale=scales.col_scale, ref_weight=None if ref_weight is None else np.asarray(ref_weight)[fi],
            constants=scales.constants,
            action_floor=scales.action_floor if joint else None)
        on = tall[:, fi] > NEGLIGIBLE  # steps where node i may be active: the others weigh nothing
        terms = classifiers.fit_logistic_nodes(
            tX, np.where(on, tpos[:, fi], 0.0), np.where(on, tall[:, fi] - tpos[:, fi], 0.0), l2=hyper["l2"],
            W0=np.array([nodes[i].term for i in fi]))
        for j, i in enumerate(fi):
            nd = nodes[i]
            new[i] = replace(nd, dynamics=dyns[j] if dyns[j] is not None else nd.dynamics, term=terms[j],
                             policy=pols[j] if pols[j] is not None else nd.policy)
    return fit_initiations(new, structure, steps, posts, hyper)


def fit_initiations(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps],
                    posts: Sequence[kernels.Posterior], hyper: dict) -> tuple[Node, ...]:
    """The initiation part of the M-step: the free nodes' initiations (``structure.free (kappa,)``) maximising
    the expected log-probability of the transitions the posteriors ``posts`` (one per demo) make under
    ``structure``, each transition's target normalised over its source's allowed children (a demo's own,
    :meth:`Structure.kernel_args`: each distinct set of allowed transitions is a block of sources of its own)."""
    free = np.asarray(structure.free, bool)
    kappa = len(nodes)
    Phi = np.vstack([st.Phi for st in steps])
    enter = np.vstack([p.enter_post for p in posts])
    rows = np.zeros((len(Phi), kappa + 1))
    rows[:, :kappa] = np.vstack([p.term_post for p in posts])
    rows[np.cumsum([0] + [st.N for st in steps[:-1]]), kappa] = 1.0  # each demo's first step: from START
    on = (enter.sum(axis=1) + rows.sum(axis=1)) > NEGLIGIBLE  # steps where an initiation may happen
    masks, block = [structure.allowed], []  # the distinct sets of allowed transitions; each demo's index into them
    for st in steps:
        a = structure.kernel_args(st)[0]
        j = next((j for j, b in enumerate(masks) if b is a or np.array_equal(b, a)), len(masks))
        if j == len(masks):
            masks.append(a)
        block.append(j)
    W = structure.W
    if len(masks) > 1:  # each set its own block of sources: a demo's rows go to its block's columns
        W = np.vstack([a * structure.kernel_args()[1] for a in masks])
        wide = np.zeros((len(rows), len(masks) * (kappa + 1)))
        ends = np.cumsum([st.N for st in steps])
        for j, lo, hi in zip(block, np.r_[0, ends[:-1]], ends, strict=True):
            wide[lo:hi, j * (kappa + 1):(j + 1) * (kappa + 1)] = rows[lo:hi]
        rows = wide
    fit = classifiers.fit_initiation(np.array([nd.init for nd in nodes]), Phi[on], enter[on], rows[on], W,
                                     l2=hyper["l2"], free=free)
    if not fit.converged:
        warnings.warn(f"EM M-step: the initiation fit stopped after {fit.iterations} Newton steps with "
                      f"max |gradient| {fit.grad_max:.3g} (not converged)", stacklevel=2)
    return tuple(replace(nd, init=fit.Wt[i]) if free[i] else nd for i, nd in enumerate(nodes))


def segment_policies(nodes: Sequence[Node], phases: Sequence[int], steps: Sequence[Steps],
                     paths: Sequence[np.ndarray], scales: Scales, hyper: dict, *, headings: bool = False
                     ) -> dict[int, Node]:
    """``{q: nodes[q]}`` for each phase q in ``phases``, with its policy fitted on the steps the Viterbi
    ``paths`` (N,) assign to q, as the paper does after EM (dynamics likelihood: EM does not learn
    policies): :func:`dynamics.fit_goal_policy`, a controller towards where q's segments end, each action
    driving the state channel it moves most in every node (``nodes``: all of the model's; ``hyper``: the
    ridge). Where the policies are scored (``score_policy``: the policy is the action density EM's
    posteriors gave) the fit is the node's ``controller`` and its policy is kept. Under the joint likelihood EM
    learned the policies with everything else, and the nodes are returned unchanged; so is a node with too
    few steps. ``headings``: the node is new (``init``, or added by ``correct``), and where demos are scored
    with headings (``score_heading``) its heading is fitted with this controller (:func:`dynamics.fit_heading`;
    a modified node keeps the one it had: docs/choices.md 38)."""
    if any(st.joint for st in steps):
        return {q: nodes[q] for q in phases}
    ridge, controller, fit_heads = hyper["ridge"], scores_policy(hyper), headings and scores_heading(hyper)
    S, A = np.vstack([st.S for st in steps]), np.vstack([st.A for st in steps])
    flat = np.concatenate(paths)
    moves = np.min([dynamics.action_effect(nd.dynamics) for nd in nodes], axis=0)
    # the model's goal regressions: one per node and non-binary action channel (a family-wise level)
    family = max(1, len(nodes) * int(np.sum(~dynamics.binary_channels(A))))
    out = {}
    for q in phases:
        decel, starts, ends = _segment_targets(nodes[q], steps, paths, q)
        w = (flat == q).astype(float)
        pol = dynamics.fit_goal_policy(S, A, w, decel, starts, ends, nodes[q].dynamics,
                                       moves, floor=scales.action_floor, ridge=ridge, col_scale=scales.col_scale,
                                       family=family, constants=scales.constants)
        if controller:
            out[q] = replace(nodes[q], controller=pol) if pol is not None else nodes[q]
        else:
            out[q] = replace(nodes[q], policy=pol if pol is not None else nodes[q].policy)
        if fit_heads and pol is not None:
            out[q] = replace(out[q], heading=dynamics.fit_heading(pol, S, A, w))
    return out


def viterbi_policies(nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps], scales: Scales,
                     hyper: dict, min_steps: Sequence[int] | None = None, *, headings: bool = False
                     ) -> tuple[Node, ...]:
    """Every node with its policy refitted (:func:`segment_policies`, ``headings`` as there) on its segments of
    the Viterbi paths of ``steps`` under ``structure`` (``min_steps``: as :func:`viterbi`); a demo given zero
    likelihood is left out."""
    paths = [p for p, _ in viterbi(nodes, structure, steps, min_steps)]
    ok = [d for d, p in enumerate(paths) if p.size and p[0] >= 0]
    fitted = segment_policies(nodes, range(len(nodes)), [steps[d] for d in ok], [paths[d] for d in ok], scales,
                              hyper, headings=headings)
    return tuple(fitted[i] for i in range(len(nodes)))


def _segment_targets(node: Node, steps: Sequence[Steps], paths: Sequence[np.ndarray], q: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The phase-q segments of the Viterbi ``paths``: ``decel (N_total,)`` (all demos' steps stacked) 1 on each
    segment's steps from its fastest on (speed: the state change its action commands, |B a| in the node's
    noise metric), and each segment's first and last state, ``starts, ends (N_seg, n)`` (the last: s_{b+1})."""
    decel, starts, ends = [], [], []
    for st, p in zip(steps, paths, strict=True):
        f = np.zeros(st.N)
        speed = dynamics.move_norm(node.dynamics, st.A)
        on = np.flatnonzero(np.asarray(p) == q)
        for seg in np.split(on, np.flatnonzero(np.diff(on) > 1) + 1) if on.size else []:
            f[seg[int(np.argmax(speed[seg])):]] = 1.0
            starts.append(st.S[seg[0]])
            ends.append(st.S1[seg[-1]])
        decel.append(f)
    n = steps[0].S.shape[1]
    return np.concatenate(decel), np.array(starts).reshape(-1, n), np.array(ends).reshape(-1, n)


def _joint(steps: Sequence[Steps], hyper: dict) -> bool:
    joint = is_joint(hyper)
    if any(st.joint != joint for st in steps):
        raise ValueError("steps prepared for another likelihood than the hyper-parameters' "
                         f"{hyper.get('likelihood')!r}")
    return joint


@dataclass(frozen=True)
class EMResult:
    nodes: tuple[Node, ...]
    loglik: float                 # summed marginal log-likelihood of the final nodes
    history: list[float]          # objective (loglik - penalty) after each E-step
    loglik_history: list[float]
    n_iter: int
    converged: bool
    posteriors: list = field(default_factory=list, repr=False)


def objective_drop(before: float, after: float) -> float:
    """How much EM's objective fell from ``before`` to ``after`` (nats), 0 within the optimiser's tolerance
    (1e-6 relative): what EM warns about."""
    drop = before - after
    return float(drop) if drop > 1e-6 * max(1.0, abs(before)) else 0.0


def project_onto_floor(nodes: Sequence[Node], free: np.ndarray, scales: Scales, joint: bool) -> tuple[Node, ...]:
    """Free nodes' Sigma (and, with the ``joint`` likelihood, their policies' Sigma) moved onto
    {Sigma >= diag(floor)} (the M-step's feasible set), others unchanged.

    The floors come from this run's scales, so a node fitted earlier under other scales can start below
    them; without this, the first M-step would make that move and EM's objective could drop at iteration 1.
    """
    def lifted(Sigma: np.ndarray, floor: np.ndarray) -> np.ndarray | None:
        return None if dynamics.above_floor(Sigma, floor) else dynamics.floor_covariance(Sigma, floor)

    out = []
    for nd, f in zip(nodes, np.asarray(free, bool), strict=True):
        if f and (Sig := lifted(nd.dynamics.Sigma, scales.floor)) is not None:
            nd = replace(nd, dynamics=replace(nd.dynamics, Sigma=Sig))
        if f and joint and nd.policy is not None and (Sig := lifted(nd.policy.Sigma, scales.action_floor)) is not None:
            nd = replace(nd, policy=replace(nd.policy, Sigma=Sig))
        out.append(nd)
    return tuple(out)


def fit_em(
    nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps], hyper: dict, *,
    callback: Callable[[int, float], None] | None = None, scales: Scales | None = None,
) -> EMResult:
    """EM (see :func:`_fit_em`) with one BLAS thread: its matrices are small, and threads only add overhead
    (and make results depend on the thread count). ``scales``: the floors and regressor scales to fit under
    (default: :meth:`Scales.of` these steps; ``correct`` passes the prior demos', docs/choices.md 22)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _fit_em(nodes, structure, steps, hyper, callback=callback, scales=scales)


def _fit_em(
    nodes: Sequence[Node], structure: Structure, steps: Sequence[Steps], hyper: dict, *,
    callback: Callable[[int, float], None] | None = None, scales: Scales | None = None,
) -> EMResult:
    """EM for the free nodes of ``structure``. Monitors loglik - penalty; a final E-step is included.

    Stops when the objective changes by less than ``hyper['tol']`` per step (nats per step: unlike a
    change relative to the objective, this does not depend on the units of the states) or after
    ``max_iter`` M-steps; warns if the objective drops by more than the optimiser's tolerance.
    """
    scales = scales or Scales.of(steps, hyper)
    joint = _joint(steps, hyper)
    n_steps = max(1, sum(st.N for st in steps))
    nodes = project_onto_floor(nodes, structure.free, scales, joint)
    posts = e_step(nodes, structure, steps)
    ll = float(sum(p.loglik for p in posts))
    # each node's ridge is fixed for the run at ridge x its weight in the first E-step
    ref_weight = np.sum([p.gamma.sum(axis=0) for p in posts], axis=0) if np.isfinite(ll) else None
    lams = None if ref_weight is None else hyper["ridge"] * ref_weight


    def objective(nodes_, ll_):
        return ll_ - penalty(nodes_, hyper["l2"], scales, lams, joint)

    obj = objective(nodes, ll)
    history, ll_hist = [obj], [ll]
    converged = not np.any(structure.free)
    it = 0
    while not converged and it < int(hyper["max_iter"]) and np.isfinite(obj):
        it += 1
        cand = m_step(nodes, structure, steps, posts, hyper, scales, ref_weight)
        cposts = e_step(cand, structure, steps)
        cll = float(sum(p.loglik for p in cposts))
        cobj = objective(cand, cll)
        if not np.isfinite(cobj):
            warnings.warn("EM: M-step gave a non-finite likelihood; keeping the previous parameters",
                          stacklevel=2)
            break
        drop = objective_drop(obj, cobj)
        if drop:
            warnings.warn(f"EM: objective dropped by {drop:.3g} at iteration {it}", stacklevel=2)
        nodes, posts, ll = cand, cposts, cll
        history.append(cobj)
        ll_hist.append(cll)
        if callback is not None:
            callback(it, cll)
        converged = abs(cobj - obj) <= hyper["tol"] * n_steps
        obj = cobj
    if not joint and scores_policy(hyper) and np.isfinite(ll):
        nodes = action_policies(nodes, structure.free, steps, posts, hyper, scales, ref_weight)
    return EMResult(nodes, ll, history, ll_hist, it, bool(converged), posts)


def action_policies(nodes: Sequence[Node], free: np.ndarray, steps: Sequence[Steps],
                    posts: Sequence[kernels.Posterior], hyper: dict, scales: Scales,
                    ref_weight: np.ndarray | None) -> tuple[Node, ...]:
    """``score_policy`` under the dynamics likelihood: each free node's policy a ~ N(K s + k, Sigma) fitted on
    the posteriors ``posts`` (the joint M-step's closed form: weighted ridge regression with the same ridges
    and action floor), the segmentation left to the dynamics. A node too light to fit keeps its policy, or,
    without one, gets the policy of all the steps (it must have one to be scored)."""
    fi = np.flatnonzero(np.asarray(free, bool))
    if not fi.size:
        return tuple(nodes)
    S, A, S1 = stacked(steps)
    gamma = np.vstack([p.gamma for p in posts])
    _, pols = dynamics.fit_dynamics_nodes(
        S, A, S1, gamma[:, fi], floor=scales.floor, ridge=hyper["ridge"], offset=hyper["offset"],
        col_scale=scales.col_scale, ref_weight=None if ref_weight is None else np.asarray(ref_weight)[fi],
        action_floor=scales.action_floor, constants=scales.constants)
    out = list(nodes)
    pooled = None
    for j, i in enumerate(fi):
        if pols[j] is None and out[i].policy is None:
            if pooled is None:
                pooled = scales.policy(S, A, np.ones(len(S)), hyper["ridge"])
            pols[j] = pooled
        if pols[j] is not None:
            out[i] = replace(out[i], policy=pols[j])
    return tuple(out)
