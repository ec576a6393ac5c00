"""Closed-loop execution of a task model in an environment (pure math; the environment is any object with
``reset(scenario, seed) -> state``, ``step(action) -> state``, ``success``, ``timeout``, ``max_steps``).

Per step t, at state s_t:

1. the acting node: at s_0 the argmax of the tracker's predictive distribution P(rho_0 | s_0)
   (:mod:`itmcd_cli.model.tracking`). It keeps acting until it has *converged* at s_t (:func:`converged`: the state
   change its action commands, B a, is within one noise std of its dynamics), then hands over to :func:`successor`:
   among the children of the FSA that have something to do at s_t (not converged there; all of them when none has:
   docs/choices.md 41), the j maximising W_ij sigma_j(s_t), the model's own probability of entering j from here
   (docs/choices.md 35). A primitive ends when its controller stops (docs/choices.md 19: the termination classifiers
   reach 0.5 several cm before the goal, so they do not time the switch). It is also left, for the predictive's
   argmax, when it does not explain the step it just took: its own log emission of it below ``lost_threshold``
   (docs/choices.md 36). That another node explains the step better is no reason to leave it: the nodes' linear
   dynamics of the distance channels fit only the regions they were trained in, and the tracker rules out a node
   whose own controller is acting (probability 0 by underflow) while its emission stays above any threshold;
2. the acting node's controller (its policy unless it has one of its own) gives a_t = K s_t + k
   (``stochastic``: a draw from N(K s_t + k, Sigma_pi)), then
   :class:`ActionLimits` (when given): slowed to the demonstrator's top speed and change (and, k steps into a
   movement, to the fastest the demonstrator moved k steps after standing still: :attr:`ActionLimits.ramp`),
   each channel clipped to the range of the training demos' actions, and
   each binary channel (one whose training values are only 0 and 1, e.g. a gripper command) thresholded
   at 0.5 -- a linear-Gaussian policy's mean of a 0/1 command is a frequency, not a command;
3. the environment returns s_{t+1}; the tracker takes the step (s_t, a_t, s_{t+1}) with the action as
   executed.

The episode ends with ``success`` (the environment's test), ``timeout`` (its time limit), or ``lost``: no node
explains the observed transitions of :data:`LOST_STEPS` consecutive steps, i.e. the largest per-node log
emission of each, max_i log p(s_{t+1} | s_t, a_t, rho_t = i), is below ``lost_threshold`` (nats; the caller
derives it from the training demos, :func:`lost_calibration`, minus a margin), or the step is impossible under
every phase the FSA allows (the forward pass's probability 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from itmcd_cli.model import dynamics, starhmm
from itmcd_cli.model.task import Model, column_scale
from itmcd_cli.model.tracking import Tracker

ENDS = ("success", "timeout", "lost")
LOST_STEPS = 2
"""Consecutive unexplained steps that make an episode ``lost``: one can be a discrete event the linear dynamics
do not model (a released block snapping into its bin, docs/choices.md 19); two in a row is the model losing
track."""
LOST_MARGIN = 500.0
"""Nats below :func:`lost_calibration` at which a step is unexplained (the default of ``rollout``). The model's
own executions are explained worse than its demos (the executor moves at the demonstrator's top speed, and
the linear dynamics of distance channels extrapolate): with the stop switched off, successful episodes of the
Fig. 6 models went down to 483 nats below the calibration, and a 50-nat margin stopped 233 of 5,902 of them
(docs/choices.md 27)."""


@dataclass
class Episode:
    """One rollout: ``states (T, n)``, ``actions (T, m)`` (last row repeats the last action), ``phase (T-1,)``
    (the acting phase index of each step), ``filtered (T-1,)`` (argmax of the filtered distribution),
    ``max_log_emit (T-1,)``; ``end`` one of :data:`ENDS`."""

    seed: int
    end: str
    states: np.ndarray
    actions: np.ndarray
    phase: np.ndarray
    filtered: np.ndarray
    max_log_emit: np.ndarray
    lost_at: int | None = None
    notes: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.phase.shape[0])

    @property
    def success(self) -> bool:
        return self.end == "success"


@dataclass(frozen=True)
class ActionLimits:
    """What an executed action may be, from the training demos: ``low (m,)``, ``high (m,)`` the range of each
    action channel, ``binary (m,)`` the channels whose values are only 0 and 1; ``speed``: the largest norm
    of the other channels, each divided by its std ``scale (m,)``, on any training step (a controller far from
    its goal is slowed to the demonstrator's top speed, in its direction, rather than clipped per channel);
    ``change``: the largest such norm of the difference of two consecutive training actions (an action changes
    no faster than the demonstrator's did: it accelerates as the demonstrator did); ``ramp (L,)`` (given the
    model): ``ramp[k]`` the largest such norm of any training action taken k steps after the demonstrator last
    stood still (an action that moves the state by at most one noise std in some node's dynamics,
    :func:`move_norm`), at most ``speed``; a movement k < L steps old is slowed to it.

    Why the ramp: the demonstrator starts every stroke slowly (minimum-jerk, speed ~0 at both ends), and the
    nodes' linear dynamics of the distance channels were fitted on those slow starts; the executor reached
    the demonstrator's top speed within 3 steps of a hand-over, where the dynamics are off by 10-15 noise
    stds (node modification, left model on red-right: 10 of dev episodes 0-19 `lost` at grasp step 2 or 3;
    with the ramp 6, at steps 5-8, and 31 instead of 25 of episodes 20-59 succeed)."""

    low: np.ndarray
    high: np.ndarray
    binary: np.ndarray
    scale: np.ndarray | None = None
    speed: float = np.inf
    change: float = np.inf
    ramp: np.ndarray | None = None

    @staticmethod
    def of(actions, model: Model | None = None) -> ActionLimits:
        """From the actions ``(T, m)`` of each training demo (an iterable of arrays); given the ``model`` (whose
        dynamics tell standing still from moving), also the :attr:`ramp`."""
        actions = [np.asarray(a, float) for a in actions]
        A = np.vstack(actions)
        if A.shape[0] == 0:
            raise ValueError("no training actions to derive action limits from")
        binary = dynamics.binary_channels(A)
        scale = column_scale(A)[1]
        speed = float(np.linalg.norm(np.where(binary, 0.0, A / scale), axis=1).max())
        D = np.vstack([np.diff(a, axis=0) for a in actions])
        change = float(np.linalg.norm(np.where(binary, 0.0, D / scale), axis=1).max()) if len(D) else np.inf
        ramp = None
        if model is not None:
            top: list[float] = []
            for a in actions:
                sp = np.linalg.norm(np.where(binary, 0.0, a / scale), axis=1)
                still = np.min([move_norm(model, i, a, binary) for i in range(model.kappa)], axis=0) <= 1.0
                age = 0
                for t in range(len(a)):
                    if age == len(top):
                        top.append(0.0)
                    top[age] = max(top[age], float(sp[t]))
                    age = 0 if still[t] else age + 1
            ramp = np.minimum(np.array(top), speed)
        return ActionLimits(A.min(axis=0), A.max(axis=0), binary, scale, speed, change, ramp)

    def _norm(self, a: np.ndarray) -> float:
        return float(np.linalg.norm(np.where(self.binary, 0.0, a / self.scale)))

    def apply(self, a: np.ndarray, previous: np.ndarray | None = None, age: int = -1) -> np.ndarray:
        """``a (m,)`` limited: speed (``age`` steps into a movement: :attr:`ramp`), then (given the ``previous``
        executed action) change, then range."""
        a = np.asarray(a, float)
        if self.scale is not None:
            norm = self._norm(a)
            top = self.speed
            if self.ramp is not None and 0 <= age < len(self.ramp):
                top = float(self.ramp[age])
            if norm > top:
                a = np.where(self.binary, a, a * (top / norm))
            if previous is not None:
                step = self._norm(a - previous)
                if step > self.change:
                    a = np.where(self.binary, a, previous + (a - previous) * (self.change / step))
        out = np.clip(a, self.low, self.high)
        return np.where(self.binary, (out >= 0.5).astype(float), out)

    def to_dict(self, names) -> dict:
        return {nm: {"low": float(lo), "high": float(hi), "binary": bool(b)}
                for nm, lo, hi, b in zip(names, self.low, self.high, self.binary, strict=True)}


def policy_action(model: Model, i: int, s: np.ndarray, rng: np.random.Generator | None,
                  limits: ActionLimits | None = None, previous: np.ndarray | None = None, age: int = -1
                  ) -> np.ndarray:
    """Node ``i``'s action at ``s``: its policy's mean (``rng``: a draw), through ``limits`` when given
    (``previous``: the last executed action, for the change limit; ``age``: the steps the movement has lasted,
    for the ramp)."""
    pol = model.nodes[i].acting
    a = pol.K @ s + pol.k
    if rng is not None:
        a = rng.multivariate_normal(a, pol.Sigma)
    return a if limits is None else limits.apply(a, previous, age)


def move_norm(model: Model, i: int, a: np.ndarray, binary: np.ndarray | None = None) -> np.ndarray:
    """How far actions ``a (..., m)`` move the state under node ``i``'s dynamics, in its noise metric:
    sqrt((B a)^T Sigma^-1 (B a)), ``(...)``; the ``binary`` channels (commands, not displacements) left out."""
    a = np.asarray(a, float)
    return dynamics.move_norm(model.nodes[i].dynamics, a if binary is None else np.where(binary, 0.0, a))


def converged(model: Model, i: int, s: np.ndarray, a: np.ndarray, limits: ActionLimits | None = None) -> bool:
    """Whether node ``i``'s action ``a (m,)`` at ``s (n,)`` commands no state change beyond one noise std of
    its dynamics: (B a)^T Sigma^-1 (B a) <= 1, the binary channels of ``limits`` (commands such as a gripper's,
    not displacements) left out."""
    return bool(move_norm(model, i, a, None if limits is None else limits.binary) <= 1.0)


def successor(model: Model, W: np.ndarray, i: int, s: np.ndarray, limits: ActionLimits | None = None) -> int:
    """The node that follows node ``i`` once it has converged at ``s (n,)``: among its children j in the FSA
    (``W (K+1, K)``, the tracker's transition weights) that have something to do at ``s`` -- j's controller,
    through ``limits``, commands a movement there (not :func:`converged`) -- or, when none has, among all of
    them, the one the model most probably enters from here, argmax_j W_ij sigma_j(s) (its initiation;
    docs/choices.md 35). A child with nothing to do would hand over again at once: a corrected model's
    wander edge (``sort_red -> grasp`` at the bin, where the released block lies under the gripper) then
    cycles between two converged nodes until the time limit (docs/choices.md 41). ``i`` itself when it has
    no children."""
    kids = [j for j in np.flatnonzero(W[i] > 0) if j != i]
    if not kids:
        return i
    busy = [j for j in kids if not converged(model, j, s, policy_action(model, j, s, None, limits), limits)]
    kids = busy or kids
    logit = np.array([model.nodes[j].init for j in kids]) @ model.features.phi(s[None])[0]
    return int(kids[int(np.argmax(np.log(W[i, kids]) - np.logaddexp(0.0, -logit)))])


def lowest_best_emission(model: Model, demos) -> float:
    """min over the steps of ``demos`` of max_i log emission: the worst step the model explains in training."""
    return min((float(starhmm.phase_inputs(model.nodes, st)[0].max(axis=1).min())
                for st in starhmm.prepare(model, demos)), default=np.inf)


def heldout_lowest_best_emission(model: Model, demos) -> float:
    """min over ``demos`` (objects with ``states (T, n)``, ``actions (T, m)``; at least 2) of the worst step of
    demo d under the model's nodes refitted without d: max_i log emission, each node's dynamics (and, under the
    joint likelihood, policy) re-estimated as in EM's M-step on the steps of the other demos that the model's
    Viterbi path gives it (a node no other demo uses keeps its own). The worst step of a demo the model did not
    see: an in-sample minimum flags new demos of the demonstrator's own as unexplained (nats)."""
    hyper = starhmm.hyper_of(model)
    steps = starhmm.prepare(model, demos)
    paths = [p for p, _ in starhmm.viterbi(model.nodes, starhmm.fsa_structure(model), steps)]
    scales = starhmm.model_scales(model, steps)
    S, A, S1 = starhmm.stacked(steps)
    onehot = np.zeros((len(S), model.kappa))
    onehot[np.arange(len(S)), np.concatenate(paths)] = 1.0
    demo_of = np.repeat(np.arange(len(steps)), [st.N for st in steps])
    joint = starhmm.is_joint(hyper)
    worst = np.inf
    for d, st in enumerate(steps):
        dyns, pols = dynamics.fit_dynamics_nodes(
            S, A, S1, onehot * (demo_of != d)[:, None], floor=scales.floor, ridge=hyper["ridge"],
            offset=hyper["offset"], col_scale=scales.col_scale, action_floor=scales.action_floor if joint else None,
            constants=scales.constants)
        dyns = [f if f is not None else nd.dynamics for f, nd in zip(dyns, model.nodes, strict=True)]
        pols = [f if f is not None else nd.policy for f, nd in zip(pols, model.nodes, strict=True)] if joint else None
        worst = min(worst, float(starhmm.log_emissions(dyns, pols, st.S, st.A, st.S1).max(axis=1).min()))
    return worst


def lost_calibration(model: Model, demos) -> float:
    """The worst step the model explains in its training demos, in sample or held out: the smaller of
    :func:`lowest_best_emission` and :func:`heldout_lowest_best_emission` (nats). Minus a 50-nat margin, the
    in-sample minimum alone flagged 12 of 220 new demonstrator demos as lost (2 consecutive steps below it;
    the selected models of `make reproduce-rollouts`), this 5; a model corrected from one demo gained most:
    leaving that demo out shows how little of it the other demos explain (docs/choices.md 19 d). The
    executor's margin is :data:`LOST_MARGIN`."""
    return min(lowest_best_emission(model, demos), heldout_lowest_best_emission(model, demos))


def run_episode(model: Model, env, scenario: str, seed: int, *, stochastic: bool = False,
                lost_threshold: float = -np.inf, tracker: Tracker | None = None,
                limits: ActionLimits | None = None) -> Episode:
    """One episode of ``scenario`` from ``env.reset(scenario, seed)`` (see the module docstring).
    ``lost_threshold`` (nats; -inf: never lost) also decides when the acting node is left unexplained."""
    tracker = tracker or Tracker(model, demonstrated=False)
    tracker.reset()
    rng = np.random.default_rng([seed, 1]) if stochastic else None
    s = np.asarray(env.reset(scenario, seed), float)
    states, actions, phases, filt, best = [s], [], [], [], []
    end, lost_at = "timeout", None
    i, age, own = -1, 0, np.inf
    for _t in range(env.max_steps):
        pred = tracker.predict(s)
        if not np.isfinite(pred).all():
            end, lost_at = "lost", len(phases)
            break
        was = i
        if i < 0 or own < lost_threshold:
            i = int(np.argmax(pred))
        elif converged(model, i, s, policy_action(model, i, s, None, limits), limits):
            i = successor(model, tracker.filter.W, i, s, limits)
        # a movement's age: 0 at a hand-over or after a step that stood still (as the ramp counts it)
        if i != was or (actions and move_norm(model, i, actions[-1], limits.binary if limits else None) <= 1.0):
            age = 0
        else:
            age += 1
        a = policy_action(model, i, s, rng, limits, actions[-1] if actions else np.zeros(model.m), age)
        s1 = np.asarray(env.step(a), float)
        step = tracker.update(s, a, s1)
        phases.append(i)
        actions.append(a)
        states.append(s1)
        filt.append(step.phase)
        best.append(float(np.max(step.log_emit)))
        own = float(step.log_emit[i])
        s = s1
        if not np.isfinite(step.loglik):
            end, lost_at = "lost", len(phases) - 1
            break
        if len(best) >= LOST_STEPS and max(best[-LOST_STEPS:]) < lost_threshold:
            end, lost_at = "lost", len(phases) - LOST_STEPS
            break
        if env.success:
            end = "success"
            break
    m = model.m
    acts = np.array(actions).reshape(-1, m)
    acts = np.vstack([acts, acts[-1:] if len(acts) else np.zeros((1, m))])
    return Episode(seed, end, np.array(states), acts, np.array(phases, dtype=np.int64),
                   np.array(filt, dtype=np.int64), np.array(best), lost_at)


def execute(model: Model, env, scenario: str, seeds, *, stochastic: bool = False,
            lost_threshold: float = -np.inf, limits: ActionLimits | None = None) -> list[Episode]:
    """One :func:`run_episode` per seed. Every node needs a policy; ``limits`` (None: the raw policy output)
    clip and threshold every executed action."""
    missing = [nd.name for nd in model.nodes if nd.acting is None]
    if missing:
        raise ValueError(f"nodes without a policy cannot act: {', '.join(missing)}")
    tracker = Tracker(model, demonstrated=False)
    return [run_episode(model, env, scenario, int(sd), stochastic=stochastic, lost_threshold=lost_threshold,
                        tracker=tracker, limits=limits) for sd in seeds]
