"""User-defined initial model (paper §IV-E-1): one node per step of a task spec, from labelled demos.

- Step data: time step t (s_t, a_t) -> s_{t+1} belongs to the step whose labels contain the demo's label
  at t. Labels the spec does not list are left out of every node's training data (positives and
  segments), so nested models built from one pool share identical primitives for common steps.
- Termination classifier: positive-unlabeled (Elkan & Noto 2008) with the step's goal states (the state
  each of its segments ends in) as positives and every state of the pool as unlabeled.
- Initiation classifier: positives are the goal states of the step's parents (the paper); with the
  hyper-parameter ``initiation_followed`` (recommended) only the parents' goals this step followed in a demo
  (so a sort_red after grasp learns from red-block grasps, not every grasp; a step no demo enters from a
  parent falls back to every parent goal); for a start node also the states within ``START_RADIUS``
  (standardised units) of the first state of each of its segments.
- Dynamics and policy: fitted on the step's segments.
- Then EM fine-tunes every node on the demos whose labels the spec covers entirely (unless no_refine).
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.files import read_validated
from itmcd_cli.model import classifiers, dynamics, fsa, starhmm
from itmcd_cli.model.task import Features, Model, Node

START_RADIUS = 0.5  # standardised-state distance to a segment's first state that counts as a start state


def read_task(path: Path) -> dict:
    """Read and check a task spec: unique step names; edges and start refer to steps."""
    doc = read_validated(path, "task")
    names = [s["name"] for s in doc["steps"]]
    where = str(path)
    for i, nm in enumerate(names):
        if names.index(nm) != i:
            raise ItmcdError(f"duplicate step name {nm!r}", where=where, field=f"$.steps[{i}].name")
    for j, e in enumerate(doc["edges"]):
        for x in e:
            if x not in names:
                raise ItmcdError(f"unknown step {x!r}", where=where, field=f"$.edges[{j}]")
    for j, s in enumerate(doc["start"]):
        if s not in names:
            raise ItmcdError(f"unknown step {s!r}", where=where, field=f"$.start[{j}]")
    labels = [lab for s in doc["steps"] for lab in s["labels"]]
    dup = {lab for lab in labels if labels.count(lab) > 1}
    if dup:
        raise ItmcdError(f"label {sorted(dup)[0]!r} belongs to two steps", where=where, field="$.steps")
    return doc


def step_of_time(ds, task: dict, where: str) -> tuple[list[np.ndarray], list[str]]:
    """Per demo, the step index of each time step (-1: label not in the spec); and the unlisted labels."""
    if ds.label_names is None or any(d.labels is None for d in ds.demos):
        raise ItmcdError("user-defined init needs step labels in every demo", where=where, field="$.label_names")
    lab_to_step = {lab: k for k, s in enumerate(task["steps"]) for lab in s["labels"]}
    lut = np.array([lab_to_step.get(nm, -1) for nm in ds.label_names] + [-1])
    unlisted = sorted({ds.label_names[i] for d in ds.demos for i in np.unique(d.labels) if i >= 0
                       and ds.label_names[i] not in lab_to_step})
    missing = [s["name"] for k, s in enumerate(task["steps"])
               if not any(np.any(lut[d.labels] == k) for d in ds.demos)]
    if missing:
        raise ItmcdError(f"no demo has a label of step {missing[0]!r}", where=where, field="$.label_names")
    return [lut[d.labels] for d in ds.demos], unlisted


def _segments(steps: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs (step, first t, last t) of a per-time step array (T,), over time steps 0..T-2, skipping -1."""
    out = []
    T = len(steps)
    t = 0
    while t < T - 1:
        k = steps[t]
        u = t
        while u + 1 < T - 1 and steps[u + 1] == k:
            u += 1
        if k >= 0:
            out.append((int(k), t, u))
        t = u + 1
    return out


def segment_handovers(segs, demos, feats: Features, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand-overs segments show, as the initiation M-step takes them: ``(Phi (H, d), enter (H, K),
    rows (H, K+1))``, one row per segment ``(demo index, node, a, b)`` (steps a..b of ``demos``) entered
    straight from the one before it (``rows``: that parent) or beginning its demo (START), at its first state."""
    X, ent, src = [], [], []
    for j, (di, k, a, _b) in enumerate(segs):
        if a == 0:
            src.append(K)
        elif j and segs[j - 1][0] == di and segs[j - 1][3] + 1 == a:
            src.append(segs[j - 1][1])
        else:
            continue
        X.append(demos[di].states[a])
        ent.append(k)
    eye = np.eye(K + 1)
    return feats.phi(np.array(X).reshape(len(X), -1)), eye[ent, :K], eye[src]


CHOICE_LEVEL = 0.05
"""Level at which a feature's hand-over values must differ among a parent's children to enter their choice
(:func:`choice_features`; Bonferroni over the features)."""


def choice_features(X: np.ndarray, child: np.ndarray) -> np.ndarray:
    """``(d,)`` bool: the features (columns of ``X (H, d)``, column 0 the bias, always kept) whose values at the
    hand-overs differ among the children entered (``child (H,)``): a one-way analysis of variance across the
    children, significant at :data:`CHOICE_LEVEL` after a Bonferroni correction for the d - 1 features."""
    from scipy.stats import f as f_dist  # here: scipy.stats costs ~0.3 s at import

    d = X.shape[1]
    keep = np.zeros(d, bool)
    keep[0] = True
    groups = [X[child == c] for c in np.unique(child)]
    H, g = len(X), len(groups)
    if g < 2 or H <= g:
        return keep
    for f in range(1, d):
        mean = X[:, f].mean()
        between = sum(len(G) * (G[:, f].mean() - mean) ** 2 for G in groups) / (g - 1)
        within = sum(float(((G[:, f] - G[:, f].mean()) ** 2).sum()) for G in groups) / (H - g)
        p = 0.0 if within <= 0 < between else 1.0 if within <= 0 else float(f_dist.sf(between / within, g - 1, H - g))
        keep[f] = p * (d - 1) < CHOICE_LEVEL
    return keep


def handover_initiations(nodes: list[Node], allowed: np.ndarray, handovers: tuple, l2: float) -> list[Node]:
    """The initiations of the children of every parent with several (``allowed (K+1, K)``, the task's FSA),
    refitted on the labelled ``handovers`` (:func:`segment_handovers`; docs/choices.md 29, 31). The positive-unlabeled
    fit learns where a node begins against every step, where a sibling's beginnings (the same gripper state,
    another block colour) count as likely positives; which child follows a parent is a choice among the
    children, and only the parent's hand-overs, normalised over them, carry it. Per parent: the features its
    hand-overs tell the children apart by (:func:`choice_features`: a block's colour, not where 4 demos per
    colour happened to put the blocks) are refitted by the initiation M-step (:func:`classifiers.fit_initiation`)
    with the L2 prior centred at the positive-unlabeled weights; on every other feature the children share their
    mean weight, which cancels in the normalised choice."""
    K = len(nodes)
    Phi, enter, rows = handovers
    Wt = np.array([nd.init for nd in nodes])
    Wt0, free, W = Wt.copy(), np.zeros(K, bool), allowed.astype(float)
    for i in range(K):
        children = np.flatnonzero(allowed[i] & (np.arange(K) != i))
        on = rows[:, i] > 0
        if len(children) < 2 or not on.any():
            continue
        keep = choice_features(Phi[on], np.argmax(enter[on], axis=1))
        shared = np.ix_(children, np.flatnonzero(~keep))
        prior = Wt.copy()
        prior[shared] = Wt0[shared].mean(axis=0)
        mine = np.zeros(K, bool)
        mine[children] = True
        fit = classifiers.fit_initiation(prior, np.where(keep, Phi[on], 0.0), enter[on], rows[on],
                                         W, l2=l2, free=mine, prior=prior)
        Wt[children] = fit.Wt[children]
        free |= mine
    return [replace(nd, init=Wt[i]) if free[i] else nd for i, nd in enumerate(nodes)]


def init_user(ds, task: dict, name: str, *, rng: np.random.Generator, hyper: dict | None = None,
              refine: bool = True, where: str = "demos") -> tuple[Model, list[str], dict]:
    """Build the model; returns it, warnings, and an EM summary (empty without refinement)."""
    hyper = {**starhmm.DEFAULT_HYPER, **(hyper or {})}
    per_demo, unlisted = step_of_time(ds, task, where)
    notes = [f"labels not in the task spec, left out of every node's training data: {', '.join(unlisted)}"] \
        if unlisted else []
    all_states = np.vstack([d.states for d in ds.demos])
    feats = Features.fit(all_states)
    n = all_states.shape[1]
    pool = [starhmm.Steps(d.states[:-1], d.actions[:-1], d.states[1:], feats.phi(d.states[:-1])) for d in ds.demos]
    scales = starhmm.Scales.of(pool, hyper)
    Phi_all = feats.phi(all_states)
    names = [s["name"] for s in task["steps"]]
    K = len(names)
    segs = [(di, k, a, b) for di, st in enumerate(per_demo) for (k, a, b) in _segments(st)]
    goal = {k: [] for k in range(K)}
    first = {k: [] for k in range(K)}
    followed = {k: [] for k in range(K)}  # (parent, its goal) for each segment of k that follows one
    for j, (di, k, a, b) in enumerate(segs):
        goal[k].append(feats.phi(ds.demos[di].states[b + 1][None])[0])
        first[k].append(feats.phi(ds.demos[di].states[a][None])[0])
        if j and segs[j - 1][0] == di and segs[j - 1][3] + 1 == a:  # entered straight from that segment
            followed[k].append((segs[j - 1][1], goal[segs[j - 1][1]][-1]))
    parents = {k: [names.index(a) for a, b in task["edges"] if b == names[k]] for k in range(K)}
    start = [names.index(s) for s in task["start"]]
    S = np.vstack([p.S for p in pool])
    A = np.vstack([p.A for p in pool])
    S1 = np.vstack([p.S1 for p in pool])
    tstep = np.concatenate([st[:-1] for st in per_demo])
    nodes = []
    for k in range(K):
        w = (tstep == k).astype(float)
        dyn = dynamics.fit_dynamics(S, A, S1, w, floor=scales.floor, ridge=hyper["ridge"], offset=hyper["offset"],
                                    col_scale=scales.col_scale, constants=scales.constants)
        if dyn is None:
            raise ItmcdError(f"step {names[k]!r} has only {int(w.sum())} time steps; too few to fit its dynamics",
                             where=where)
        term = classifiers.fit_pu(np.array(goal[k]), Phi_all, l2=hyper["l2"], rng=rng)
        pos = [g for p, g in followed[k] if p in parents[k]] if hyper["initiation_followed"] else []
        pos = pos or [g for p in parents[k] for g in goal[p]]
        if k in start:
            F = np.array(first[k])
            near = np.min(np.linalg.norm(Phi_all[:, None, 1:] - F[None, :, 1:], axis=2), axis=1) <= START_RADIUS
            pos += list(Phi_all[near]) + list(F)
        init = classifiers.fit_pu(np.array(pos), Phi_all, l2=hyper["l2"], rng=rng) if pos else np.zeros(n + 1)
        nodes.append(Node(k, names[k], init, term, dyn, scales.policy(S, A, w, hyper["ridge"])))
    edges = tuple(sorted((names.index(a), names.index(b)) for a, b in task["edges"]))
    if hyper["initiation_followed"]:
        nodes = handover_initiations(nodes, fsa.allowed_fsa(list(range(K)), edges, start),
                                     segment_handovers(segs, ds.demos, feats, K), hyper["l2"])
    if not starhmm.is_joint(hyper):  # dynamics likelihood: the segments' controllers, as after EM
        fitted = starhmm.segment_policies(nodes, range(K), pool, [st[:-1] for st in per_demo], scales, hyper,
                                          headings=True)
        nodes = [fitted[k] for k in range(K)]
    model = Model(name=name, state_names=tuple(ds.state_names), action_names=tuple(ds.action_names),
                  features=feats, nodes=tuple(nodes),
                  edges=edges,
                  start=tuple(sorted(start)), trained_on=(ds.ref(),) if ds.path else (), rate_hz=float(ds.rate_hz),
                  pace=dynamics.pace_span(st.A for st in pool), hyper=dict(hyper),
                  constants=starhmm.constants_names(ds.state_names, scales))
    summary: dict = {}
    if refine:
        covered = [d for d, st in zip(ds.demos, per_demo, strict=True) if np.all(st >= 0)]
        if not covered:
            notes.append("no demo is covered entirely by the task spec: EM fine-tuning skipped")
        else:
            structure = starhmm.fsa_structure(model)
            structure = starhmm.Structure(structure.allowed, np.ones(K, bool))
            steps = starhmm.prepare(model, covered)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = starhmm.fit_em(model.nodes, structure, steps, hyper, scales=starhmm.model_scales(model, steps))
            notes += [str(c.message) for c in caught]
            # policies on the Viterbi segments after EM
            model = model.with_(nodes=starhmm.viterbi_policies(res.nodes, structure, steps, scales,
                                                                starhmm.hyper_of(model), headings=True))
            summary = {"demos": [d.id for d in covered], "iterations": res.n_iter, "converged": res.converged,
                       "loglik_trace": res.loglik_history}
    return model, notes, summary
