"""Automated initial model (paper §IV-E-2; DESIGN §6): a GMM over (s, a) segments the demos.

1. GMM over the standardised step pairs x_t = [s_t, a_t] of all demos (:mod:`itmcd_cli.model.mixture`):
   ``components`` given, or (``"auto"``) chosen by BIC over ``AUTO_COMPONENTS`` (2..12); when the choice
   is the range's upper end the range is widened (doubled, up to ``AUTO_MAX_COMPONENTS``) and searched
   again, and a note warns when the final choice is still at an end of the range searched. (Choosing by
   the held-out likelihood of each demo left out was measured and not taken: on 4 pushing demos it fell
   from -9 nats per point at 2 components to -1130 at 12, dominated by a few held-out points in the
   near-degenerate directions of (s, a), so it chose 2 components for 3 phases.)
2. Per-step labels: the most responsible component of each step.
3. Smoothing into a segmentation: a run of one label shorter than ``min_steps`` steps is absorbed by a
   neighbouring run (the shortest run first; it joins the neighbour whose component gives its points
   the higher summed log-density), repeated until every run is at least ``min_steps`` long (or a demo
   is a single run). ``min_steps`` defaults to ``MIN_DURATION_S`` seconds at the demo set's rate.
   Components left with too few steps to fit dynamics (``n + m + 1``) are then absorbed the same way.
3b. Merging (hyper-parameter ``merge_primitives``, off in both presets): a GMM over (s, a) cuts a
   movement into pieces along its path, so 4 demos of a 3-phase pushing task gave 6-14 nodes.
   :func:`merge_primitives` merges segment types whose emissions one linear-Gaussian node explains,
   pair by pair, by BIC (see there); a merge that would make a demo use a primitive twice (reach and
   retract share their free-motion dynamics) is not considered. On the pushing task it leaves 3 nodes;
   on the pouring task it merges 7-9 nodes into 3-4 (short phases such as a grasp share the dynamics of
   their neighbours and carry few steps against a node's ~200 parameters), and the corrections there
   need the finer primitives (docs/choices.md 21), so it is not on by default.
4. Initial node parameters: one node per remaining component, from an M-step over the hard segmentation
   (gamma = the labels, a termination where a run ends, an entry where one starts): dynamics by least
   squares on the node's steps, termination and initiation classifiers as in EM's M-step.
5. EM with every transition allowed (every node may follow every node and START), then Viterbi on each
   demo, collapse, merge into an FSA (:func:`itmcd_cli.model.fsa.merge` with no prior nodes). Nodes no
   sequence uses are dropped; node ids are renumbered 0.. in order of first use; policies are fitted on
   the Viterbi segments.
6. The GMM is stored in the model, for new-primitive initialisation in ``correct`` (§IV-F).

Seeded: the same demos, options and seed give the same model.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.model import dynamics, fsa, kernels, mixture, starhmm
from itmcd_cli.model.task import Dynamics, Features, Model, Node, policy_params

AUTO_COMPONENTS = range(2, 13)  # component counts tried by BIC with ``components="auto"``
AUTO_MAX_COMPONENTS = 48        # the range is widened up to this when the choice is at its upper end
MIN_DURATION_S = 0.3            # default minimum segment duration (seconds)


# ---------------------------------------------------------------- labels and smoothing


def smooth_labels(lab: np.ndarray, logp: np.ndarray, min_steps: int, banned: set[int] = frozenset()) -> np.ndarray:
    """Absorb runs shorter than ``min_steps`` (and runs of ``banned`` labels) into a neighbouring run.

    ``lab (N,)`` labels, ``logp (N, C)`` per-step component log-densities. The shortest offending run
    goes first; it takes the label of the neighbour (previous or next run) under whose component its
    points have the higher summed log-density. Returns the new labels (N,).
    """
    lab = np.asarray(lab, int).copy()
    while True:  # every pass merges two runs, so this ends
        runs = fsa.runs(lab)
        bad = [q for q, r in enumerate(runs) if r[2] - r[1] < min_steps or r[0] in banned]
        if len(runs) <= 1 or not bad:
            return lab
        k = min(bad, key=lambda q: (runs[q][0] not in banned, runs[q][2] - runs[q][1], runs[q][1]))
        _, a, b = runs[k]
        options = [runs[q][0] for q in (k - 1, k + 1) if 0 <= q < len(runs)]
        ok = [c for c in options if c not in banned] or options
        best = max(ok, key=lambda c: float(logp[a:b, c].sum()))
        lab[a:b] = best


def _absorb_rare(labs, logps, min_steps: int, min_count: int, n_labels: int) -> list[np.ndarray]:
    """Labels with fewer than ``min_count`` steps in all demos are absorbed by their neighbours."""
    while True:
        counts = np.bincount(np.concatenate(labs), minlength=n_labels)
        banned = {int(c) for c in np.flatnonzero((counts > 0) & (counts < min_count))}
        if not banned or len(banned) == int(np.sum(counts > 0)):
            return labs
        new = [smooth_labels(lab, lp, min_steps, banned) for lab, lp in zip(labs, logps, strict=True)]
        if all(np.array_equal(a, b) for a, b in zip(new, labs, strict=True)):
            return labs
        labs = new


def unroll(labs: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
    """Label the k-th run of component c in a demo as its own segment type (c, k).

    Returns the new labels and, per new label, its component (so a primitive a demo repeats, e.g.
    carrying the pitcher up and back, becomes one node per occurrence instead of a loop).
    """
    pairs: dict[tuple[int, int], int] = {}
    out = []
    for lab in labs:
        seen: dict[int, int] = {}
        new = np.empty_like(lab)
        for c, a, b in fsa.runs(lab):
            k = seen.get(c, 0)
            seen[c] = k + 1
            new[a:b] = pairs.setdefault((c, k), len(pairs))
        out.append(new)
    comp = np.array([c for (c, _k), _ in sorted(pairs.items(), key=lambda kv: kv[1])], dtype=np.int64)
    return out, comp


def segmentation(demos, gmm, min_steps: int, min_count: int, *, unrolled: bool = False) -> list[np.ndarray]:
    """Smoothed per-step labels of each demo (N_d,), relabelled 0..K-1 by mean relative first use."""
    logps = [mixture.component_logpdf(gmm, mixture.points([d])) for d in demos]
    labs = [smooth_labels(np.argmax(lp, axis=1), lp, min_steps) for lp in logps]
    labs = _absorb_rare(labs, logps, min_steps, min_count, len(gmm.weights))
    if unrolled:
        labs, comp = unroll(labs)
        logps = [lp[:, comp] for lp in logps]
        labs = _absorb_rare(labs, logps, min_steps, min_count, len(comp))
    order = _order_of_use(labs)
    remap = {c: i for i, c in enumerate(order)}
    return [np.array([remap[int(c)] for c in lab], dtype=np.int64) for lab in labs]


# ---------------------------------------------------------------- initial nodes from a segmentation


def hard_posteriors(labels: list[np.ndarray], K: int) -> list[kernels.Posterior]:
    """Posteriors of a hard segmentation: gamma = one-hot labels, terminations/entries at label changes."""
    out = []
    for lab in labels:
        N = len(lab)
        gamma = np.zeros((N, K))
        gamma[np.arange(N), lab] = 1.0
        change = np.r_[False, lab[1:] != lab[:-1]]
        term = np.zeros((N, K))
        enter = np.zeros((N, K))
        idx = np.flatnonzero(change)
        term[idx, lab[idx - 1]] = 1.0
        enter[idx, lab[idx]] = 1.0
        enter[0] = gamma[0]
        trans = np.zeros((K + 1, K))
        np.add.at(trans, (lab[idx - 1], lab[idx]), 1.0)
        trans[K] = gamma[0]
        out.append(kernels.Posterior(np.nan, gamma, term, enter, trans))
    return out


def _placeholder(i: int, n: int, m: int) -> Node:
    return Node(i, f"p{i}", np.zeros(n + 1), np.zeros(n + 1), Dynamics(np.eye(n), np.zeros((n, m)), np.eye(n)))


def all_transitions(K: int) -> starhmm.Structure:
    """Every node may follow every node and START; every node free."""
    return starhmm.Structure(np.ones((K + 1, K), bool), np.ones(K, bool))


def forward_transitions(K: int) -> starhmm.Structure:
    """Left to right: node i may be followed by any node j >= i (in order of first use); START by any."""
    allowed = np.ones((K + 1, K), bool)
    allowed[:K] = np.triu(np.ones((K, K), bool))
    return starhmm.Structure(allowed, np.ones(K, bool))


STRUCTURES = ("all", "forward")


def choose_components(X: np.ndarray, rng: np.random.Generator) -> tuple[object, list[int]]:
    """The BIC-best GMM over ``AUTO_COMPONENTS``, the range doubled (up to ``AUTO_MAX_COMPONENTS``) while the
    choice is its upper end; returns the GMM and the range finally searched [lo, hi]."""
    lo, hi = AUTO_COMPONENTS[0], AUTO_COMPONENTS[-1]
    cap = max(hi, min(AUTO_MAX_COMPONENTS, len(X)))
    while True:
        gmm = mixture.fit_gmm_bic(X, range(lo, hi + 1), rng)
        chosen = len(gmm.weights)
        if chosen < hi or hi >= cap:
            return gmm, [lo, min(hi, len(X))]
        hi = min(2 * hi, cap)


# ---------------------------------------------------------------- merging segment types (step 3b)


def _runs_of(lab: np.ndarray, c: int) -> int:
    return sum(1 for r in fsa.runs(lab) if r[0] == c)


def _first_use_labels(labels: list[np.ndarray]) -> tuple[list[np.ndarray], int]:
    """Labels renumbered 0..K-1 in order of first use (the order :func:`forward_transitions` assumes)."""
    remap = {c: i for i, c in enumerate(_order_of_use(labels))}
    return [np.array([remap[int(c)] for c in lab], dtype=np.int64) for lab in labels], len(remap)


def merge_gains(labels: list[np.ndarray], steps, scales: starhmm.Scales, hyper: dict) -> list[tuple[float, int, int]]:
    """BIC gains of merging two segment types, ``[(gain, a, b)]`` with gain > 0, best first.

    For each type, and for each pair (a, b), one node's emission (the dynamics, and under the joint
    likelihood the policy) is fitted to its steps as in EM's M-step (same ridge and covariance floor) and
    its log-likelihood L summed over them. gain = k/2 ln N - (L_a + L_b - L_ab): the parameters one node
    fewer saves (k: one node's dynamics (+ policy) parameters; N: all steps) against the log-likelihood the
    merged fit loses. Pairs whose merge would give some demo more runs of the merged type than it has of
    a or of b (a new revisit) are left out. ``labels``: per demo (N_d,) over the steps of ``steps``.
    """
    S, A, S1 = starhmm.stacked(steps)
    lab = np.concatenate(labels)
    joint = starhmm.is_joint(hyper)
    types = sorted({int(c) for c in lab})
    pairs = [(a, b) for i, a in enumerate(types) for b in types[i + 1:]
             if all(_runs_of(np.where(x == b, a, x), a) <= max(_runs_of(x, a), _runs_of(x, b)) for x in labels)]
    if not pairs:
        return []
    masks = [lab == c for c in types] + [(lab == a) | (lab == b) for a, b in pairs]
    W = np.column_stack(masks).astype(float)
    dyns, pols = dynamics.fit_dynamics_nodes(S, A, S1, W, floor=scales.floor, ridge=hyper["ridge"],
                                             offset=hyper["offset"], col_scale=scales.col_scale,
                                             action_floor=scales.action_floor if joint else None,
                                             constants=scales.constants)
    ok = np.array([d is not None and (not joint or p is not None) for d, p in zip(dyns, pols, strict=True)])
    if not ok.any():
        return []
    fitted = [j for j in range(len(masks)) if ok[j]]
    ll = starhmm.log_emissions([dyns[j] for j in fitted], [pols[j] for j in fitted] if joint else None, S, A, S1)
    L = np.full(len(masks), np.nan)
    L[fitted] = (ll * W[:, fitted]).sum(axis=0)
    single = dict(zip(types, L[:len(types)], strict=True))
    n, m = S.shape[1], A.shape[1]
    k = dyns[fitted[0]].n_params + (policy_params(n, m) if joint else 0)
    half_pen = 0.5 * k * np.log(len(S))
    gains = [(float(half_pen - (single[a] + single[b] - L[len(types) + j])), a, b) for j, (a, b) in enumerate(pairs)]
    # a type (or pair) too few steps to fit (Viterbi may leave one a few steps) has no gain: NaN drops out
    return sorted((g for g in gains if g[0] > 0), key=lambda g: (-g[0], g[1], g[2]))


def merge_primitives(base: Model, labels: list[np.ndarray], steps, scales: starhmm.Scales, hyper: dict,
                     mins: list[int]) -> tuple[list[np.ndarray], list[list[int]]]:
    """Step 3b: fit the segmentation by a left-to-right EM, re-segment by Viterbi, merge the pair of types
    with the best :func:`merge_gains` gain; repeat until no pair gains. The left-to-right structure
    keeps EM from re-using one type for two phases between merges. Returns the final segmentation
    (per demo (N_d,), types 0..K-1 in order of first use) and the merges made ([a, b], in the numbering
    of their round)."""
    n, m = base.n, base.m
    merges: list[list[int]] = []
    while True:
        labels, K = _first_use_labels(labels)
        structure = forward_transitions(K)
        placeholders = tuple(_placeholder(i, n, m) for i in range(K))
        nodes0 = starhmm.m_step(placeholders, structure, steps, hard_posteriors(labels, K), hyper, scales)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the final EM reports its own warnings
            res = starhmm.fit_em(nodes0, structure, steps, hyper, scales=scales)
        labels, K = _first_use_labels([p for p, _ in starhmm.viterbi(res.nodes, structure, steps, mins)])
        gains = merge_gains(labels, steps, scales, hyper)
        if not gains:
            return labels, merges
        _, a, b = gains[0]
        merges.append([a, b])
        labels = [np.where(lab == b, a, lab) for lab in labels]


# ---------------------------------------------------------------- the method


def min_steps_of(rate_hz: float, min_duration: float | None) -> int:
    dur = MIN_DURATION_S if min_duration is None else float(min_duration)
    return max(1, int(round(dur * float(rate_hz))))


def init_gmm(ds, name: str, *, rng: np.random.Generator, components: int | str = "auto",
             min_duration: float | None = None, hyper: dict | None = None, structure: str = "all",
             unrolled: bool = False, where: str = "demos") -> tuple[Model, list[str], dict]:
    """Build the initial model from the demos of ``ds``; returns it, notes, and a summary for provenance.

    ``structure="all"`` (the paper) lets EM use every transition; ``"forward"`` only left-to-right
    ones (node order = first use in the segmentation), so the merged FSA has no loop. ``unrolled``
    makes each occurrence of a component within a demo its own segment type (see :func:`unroll`).
    """
    if structure not in STRUCTURES:
        raise ItmcdError(f"expected one of {', '.join(STRUCTURES)}, got {structure!r}", where="--structure")
    hyper = {**starhmm.DEFAULT_HYPER, **(hyper or {})}
    demos = [d for d in ds.demos if d.steps >= 2]
    if not demos:
        raise ItmcdError("no demo with at least 2 samples", where=where, field="$.demos")
    n, m = len(ds.state_names), len(ds.action_names)
    X = mixture.points(demos)
    searched = None
    if components == "auto":
        gmm, searched = choose_components(X, rng)
    else:
        C = int(components)
        if C < 1:
            raise ItmcdError(f"must be >= 1 or 'auto', got {components}", where="--components")
        if C > len(X):
            raise ItmcdError(f"{C} components for only {len(X)} steps", where="--components")
        gmm = mixture.fit_gmm(X, C, rng)
    min_steps = min_steps_of(ds.rate_hz, min_duration)
    labels = segmentation(demos, gmm, min_steps, n + m + 2, unrolled=unrolled)

    feats = Features.fit(np.vstack([d.states for d in demos]))
    base = Model(name=name, state_names=tuple(ds.state_names), action_names=tuple(ds.action_names),
                 features=feats, nodes=(), edges=(), start=(),
                 gmm=gmm, trained_on=(ds.ref(),) if ds.path else (), rate_hz=float(ds.rate_hz),
                 pace=dynamics.pace_span(d.actions[:-1] for d in demos), hyper=dict(hyper))
    steps = starhmm.prepare(base, demos)
    scales = starhmm.Scales.of(steps, hyper)
    base = base.with_(constants=starhmm.constants_names(ds.state_names, scales))
    mins = starhmm.phase_steps(demos, hyper["min_phase"])
    segment_types = int(max(int(lab.max()) for lab in labels)) + 1
    merges: list[list[int]] = []
    if hyper["merge_primitives"]:
        labels, merges = merge_primitives(base, labels, steps, scales, hyper, mins)
    K = int(max(int(lab.max()) for lab in labels)) + 1
    base = base.with_(nodes=tuple(_placeholder(i, n, m) for i in range(K)))
    structure = all_transitions(K) if structure == "all" else forward_transitions(K)
    nodes0 = starhmm.m_step(base.nodes, structure, steps, hard_posteriors(labels, K), hyper, scales)
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = starhmm.fit_em(nodes0, structure, steps, hyper, scales=scales)
    notes += [str(c.message) for c in caught]
    paths = [p for p, _ in starhmm.viterbi(res.nodes, structure, steps, mins)]
    if any(p.size and p[0] < 0 for p in paths):
        raise ItmcdError("a demo has zero likelihood under the fitted STARHMM", where=where)
    model = fsa_from_paths(base, res.nodes, steps, paths, scales)
    seqs = model_sequences(paths)
    summary = {"components": int(len(gmm.weights)), "segment_types": segment_types, "merges": merges,
               "segments_nodes": K, "min_steps": min_steps,
               "nodes": model.kappa, "iterations": res.n_iter, "converged": res.converged,
               "loglik_trace": res.loglik_history,
               "sequences": {d.id: seq for d, seq in zip(demos, seqs, strict=True)}}
    if components == "auto":
        lo, hi = searched
        summary["components_range"] = [lo, hi]
        if summary["components"] in (lo, hi):
            notes.append(f"--components auto chose {summary['components']}, the edge of the range searched "
                         f"({lo}..{hi}): the best count may lie outside it; give --components N")
    return model, notes, summary


def _order_of_use(paths: list[np.ndarray]) -> list[int]:
    """Phases in order of (mean relative) first use over the demos."""
    first: dict[int, list[float]] = {}
    for p in paths:
        N = max(1, len(p))
        seen = set()
        for t, q in enumerate(p):
            q = int(q)
            if q not in seen:
                seen.add(q)
                first.setdefault(q, []).append(t / N)
    return sorted(first, key=lambda q: (float(np.mean(first[q])), q))


def fsa_from_paths(base: Model, nodes, steps, paths, scales: starhmm.Scales) -> Model:
    """Merge the collapsed Viterbi paths into an FSA with no prior nodes; unused nodes dropped; policies
    on the Viterbi segments (:func:`starhmm.segment_policies`)."""
    order = _order_of_use(paths)
    new_id = {q: i for i, q in enumerate(order)}
    ids, edges, start = fsa.merge([], [], [], model_sequences(paths))
    fitted = starhmm.segment_policies(nodes, order, steps, paths, scales, starhmm.hyper_of(base), headings=True)
    kept = [replace(fitted[q], id=new_id[q], name=f"p{new_id[q]}") for q in order]
    assert ids == [nd.id for nd in kept]
    return base.with_(nodes=tuple(kept), edges=tuple(map(tuple, edges)), start=tuple(start))


def model_sequences(paths) -> list[list[int]]:
    """The collapsed node-id sequence of each path (same numbering as :func:`fsa_from_paths`)."""
    new_id = {q: i for i, q in enumerate(_order_of_use(paths))}
    return [[new_id[int(q)] for q in fsa.collapse(p)] for p in paths]


def per_step_nodes(model: Model, demos) -> list[np.ndarray]:
    """Node ids of each step of each demo by Viterbi under the model's FSA."""
    st = starhmm.fsa_structure(model)
    ids = np.array([nd.id for nd in model.nodes])
    return [ids[p] for p, _ in starhmm.viterbi(model.nodes, st, starhmm.prepare(model, demos))]


# ---------------------------------------------------------------- command line (itmcd init --method gmm)


def parse_components(text: str) -> int | str:
    if str(text).strip().lower() == "auto":
        return "auto"
    try:
        c = int(text)
    except ValueError:
        raise ItmcdError(f"expected a positive integer or 'auto', got {text!r}", where="--components") from None
    if c < 1:
        raise ItmcdError(f"expected a positive integer or 'auto', got {text!r}", where="--components")
    return c
