"""Online phase tracking: the STARHMM's forward pass, one step at a time (pure math, no file formats).

Step t of a demo is (s_t, a_t) -> s_{t+1}; its emission needs s_{t+1}, its transition M_t (from the phase of
step t-1) needs s_t. So two distributions over the K phases exist for step t:

    predictive  P(rho_t = j | s_0..s_t, a_0..a_{t-1})      known at s_t, BEFORE a_t is chosen: what an
                                                            executor acts on
    filtered    P(rho_t = j | s_0..s_{t+1}, a_0..a_t)      known once s_{t+1} is seen: exactly the forward
                                                            pass's normalised message alpha_t / sum alpha_t

(predictive of step 0: Init_{START, .}(s_0)). Each is a (K,) array over the model's nodes in node order.
Both are causal: nothing after s_{t+1} enters step t. A model with ``min_phase > 0`` is tracked over the
paths its Viterbi segmentation keeps (every phase before the current one at least that long): the forward
pass over (phase, age) states, :func:`itmcd_cli.model.kernels.online_filter` with ``min_steps``
(docs/choices.md 23).

:class:`PhaseFilter` runs on the per-step inputs of :mod:`itmcd_cli.model.kernels` (log emission and
classifier logits of one step); :class:`Tracker` gets those inputs from a model through
:func:`itmcd_cli.model.starhmm.phase_inputs` (the one emission of the project, whichever likelihood
the model uses) and adds the termination probabilities beta_i(s_t).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from scipy.special import expit

from itmcd_cli.model import kernels, starhmm
from itmcd_cli.model.task import Model


class PhaseFilter:
    """The forward pass of the STARHMM with allowed transitions ``allowed (K+1, K)`` and weights ``pi``,
    advanced one step at a time (compiled: :func:`itmcd_cli.model.kernels._online_step`). With
    ``min_steps = d > 1`` it runs over the paths whose every segment but the current one lasts at least d
    steps, the paths a model's Viterbi segmentation keeps (hyper ``min_phase``; state: phase and age,
    :func:`itmcd_cli.model.kernels._online_min_step`)."""

    def __init__(self, allowed: np.ndarray, pi: np.ndarray | None = None, min_steps: int = 1):
        allowed = np.asarray(allowed, bool)
        self.K = allowed.shape[1]
        if int(min_steps) < 1:
            raise ValueError(f"min_steps must be >= 1, got {min_steps}")
        self.d = int(min_steps)
        self.W, self.logW = kernels.transition_weights(allowed, np.ones(allowed.shape) if pi is None else pi, self.K)
        self._ptr, self._idx = kernels.predecessors(self.W)
        self._work = np.empty((9, self.K))
        self._ex = np.empty(self.K, dtype=np.bool_)
        self._lp = np.empty((1, self.K) if self.d == 1 else (self.K, self.d))
        self._x = np.empty(self.K)
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next step is step 0 (its phase drawn from START)."""
        self.t = 0
        self._la = np.zeros(self._lp.shape)  # filtered log alpha of the last step, max-normalised
        self._lse = 0.0               # log sum exp of it
        self.loglik = 0.0             # log p(steps 0..t-1)
        self.lost = False             # a step had probability 0 under every phase: the filter has stopped

    def _predict(self, il: np.ndarray, tl: np.ndarray) -> bool:
        if self.d == 1:
            return kernels._online_predict(self.t, self._la, il, tl, self.W, self.logW, self._ptr, self._idx,
                                           self._work, self._ex, self._lp[0])
        return kernels._online_min_predict(self.t, self._la, il, tl, self.W, self.logW, self._ptr, self._idx,
                                           self._work, self._lp)

    def _phase(self, x: np.ndarray, out: np.ndarray) -> float:
        """Normalised phase probabilities ``out (K,)`` of log alpha ``x`` (summed over ages); log sum exp."""
        if self.d == 1:
            return kernels._normalise_log(x[0], out)
        kernels._phase_log(x, self._x)
        return kernels._normalise_log(self._x, out)

    def predict(self, init_logit: np.ndarray, term_logit: np.ndarray) -> np.ndarray:
        """Predictive ``(K,)`` for the next step from its logits at s_t (``(K,)`` each); the state is unchanged.
        All NaN when no phase is reachable."""
        il = np.ascontiguousarray(init_logit, float).reshape(1, self.K)
        tl = np.ascontiguousarray(term_logit, float).reshape(1, self.K)
        if self.lost or not self._predict(il, tl):
            return np.full(self.K, np.nan)
        out = np.empty(self.K)
        self._phase(self._lp, out)
        return out

    def step(self, log_emit: np.ndarray, init_logit: np.ndarray, term_logit: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, float]:
        """Advance by one step: ``(predictive (K,), filtered (K,), log p(step | past))``. Once a step is
        impossible under every phase (``-inf``) the filter is ``lost``: NaN arrays until :meth:`reset`."""
        le = np.ascontiguousarray(log_emit, float)
        il = np.ascontiguousarray(init_logit, float).reshape(1, self.K)
        tl = np.ascontiguousarray(term_logit, float).reshape(1, self.K)
        pred, filt = np.empty(self.K), np.empty(self.K)
        la = np.empty(self._lp.shape)
        if self.lost:
            m = -np.inf
        elif self.d == 1:
            m = kernels._online_step(self.t, self._la, le, il, tl, self.W, self.logW, self._ptr, self._idx,
                                     self._work, self._ex, self._lp[0], la)
        else:
            m = kernels._online_min_step(self.t, self._la, le, il, tl, self.W, self.logW, self._ptr, self._idx,
                                         self._work, self._lp, la)
        if m == -np.inf:
            self.lost = True
            self.t += 1
            return np.full(self.K, np.nan), np.full(self.K, np.nan), -np.inf
        self._phase(self._lp, pred)
        lse = self._phase(la, filt)
        inc = m + lse - (self._lse if self.t > 0 else 0.0)
        self._la, self._lse = la, lse
        self.loglik += inc
        self.t += 1
        return pred, filt, float(inc)


@dataclass(frozen=True)
class TrackStep:
    """What the tracker knows about step t (arrays over the model's nodes, node order).

    ``predicted (K,)``: P(rho_t | .. s_t), before a_t; ``filtered (K,)``: P(rho_t | .. s_{t+1});
    ``phase``: argmax of ``filtered`` (phase index); ``term (K,)``: beta_i(s_t), the probability that node
    i, had it been the phase of step t-1, terminated at s_t (its termination classifier); ``log_emit (K,)``:
    log p(step t | rho_t = i); ``loglik``: log p(step t | the past) (the forward pass's increment; with a
    minimum phase, of the restricted path set, so they sum to log P(data, such a path)).
    """

    t: int
    predicted: np.ndarray
    filtered: np.ndarray
    phase: int
    term: np.ndarray
    log_emit: np.ndarray
    loglik: float


@dataclass(frozen=True)
class Track:
    """A whole replay: ``predicted, filtered, term, log_emit (N, K)``, ``phase (N,)``, ``loglik (N,)``."""

    predicted: np.ndarray
    filtered: np.ndarray
    phase: np.ndarray
    term: np.ndarray
    log_emit: np.ndarray
    loglik: np.ndarray


def step_inputs(model: Model, s: np.ndarray, a: np.ndarray, s_next: np.ndarray, *, demonstrated: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log_emit, init_logit, term_logit), each (K,), of the step ``s (n,)``, ``a (m,)`` -> ``s_next (n,)``,
    through :func:`starhmm.prepare` and :func:`starhmm.phase_inputs` (the model's own emission; ``demonstrated``:
    as the model scores a demo, :class:`Tracker`)."""
    a = np.asarray(a, float)
    demo = SimpleNamespace(states=np.vstack([s, s_next]).astype(float), actions=np.vstack([a, a]))
    le, il, tl = starhmm.phase_inputs(model.nodes, starhmm.prepare(model, [demo], scoring=demonstrated)[0])
    return le[0], il[0], tl[0]


class Tracker:
    """Online phase tracking for a model (its FSA: T(i) = {i} ∪ children(i), as it is scored; the paths its
    segmentation keeps: every phase but the current one at least ``min_phase`` long,
    :func:`starhmm.model_min_steps`).

    ``predict(s)`` -> predictive (K,) at the current state; ``update(s, a, s_next)`` -> :class:`TrackStep`;
    ``replay(states, actions)`` -> :class:`Track` of a recorded demo (the same steps, computed in one go).

    ``demonstrated``: the actions are a demonstrator's, and each step's emission is the one the model scores
    demos with (:func:`starhmm.prepare` with ``scoring``: under ``score_policy`` the policy density too, so
    what the demonstrator does tells the phase, as in ``score``'s paths); False for an executor's own
    actions, which its acting phase chose: conditioned on, as the dynamics likelihood does (docs/choices.md 25).
    """

    def __init__(self, model: Model, structure: starhmm.Structure | None = None, *, demonstrated: bool = True):
        self.model = model
        self.demonstrated = demonstrated
        structure = structure if structure is not None else starhmm.fsa_structure(model)
        self.filter = PhaseFilter(*structure.kernel_args(), starhmm.model_min_steps(model))
        self.K = model.kappa
        self._init = np.array([nd.init for nd in model.nodes])
        self._term = np.array([nd.term for nd in model.nodes])

    def reset(self) -> None:
        self.filter.reset()

    @property
    def t(self) -> int:
        return self.filter.t

    @property
    def lost(self) -> bool:
        return self.filter.lost

    def logits(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initiation and termination logits ``(K,)`` each at state ``s (n,)``: w . phi(s), the rows
        :func:`starhmm.phase_inputs` gives a step starting at s (a test checks they agree), without the
        emission, which needs the step's action and next state."""
        phi = self.model.features.phi(np.asarray(s, float)[None])[0]
        return self._init @ phi, self._term @ phi

    def predict(self, s: np.ndarray) -> np.ndarray:
        """P(rho_t | s_0..s_t, a_0..a_{t-1}), ``(K,)``, at the current state ``s = s_t``, before a_t."""
        return self.filter.predict(*self.logits(s))

    def update(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> TrackStep:
        """Step t = (s_t, a_t) -> s_{t+1}."""
        le, il, tl = step_inputs(self.model, s, a, s_next, demonstrated=self.demonstrated)
        t = self.filter.t
        pred, filt, inc = self.filter.step(le, il, tl)
        phase = int(np.argmax(filt)) if np.isfinite(inc) else -1
        return TrackStep(t, pred, filt, phase, expit(tl), le, inc)

    def replay(self, states: np.ndarray, actions: np.ndarray) -> Track:
        """The tracker over a recorded demo, ``states (T, n)``, ``actions (T, m)``: N = T - 1 steps (from
        a reset; the tracker's own state is left unchanged)."""
        states, actions = np.asarray(states, float), np.asarray(actions, float)
        st = starhmm.prepare(self.model, [SimpleNamespace(states=states, actions=actions)],
                             scoring=self.demonstrated)[0]
        le, il, tl = starhmm.phase_inputs(self.model.nodes, st)
        allowed = self.filter.W > 0
        pred, filt, inc = kernels.online_filter(le, il, tl, allowed, self.filter.W, self.filter.d)
        phase = np.where(np.isfinite(filt).all(axis=1), np.argmax(np.nan_to_num(filt, nan=-1.0), axis=1), -1)
        return Track(pred, filt, phase, expit(tl), le, inc)
