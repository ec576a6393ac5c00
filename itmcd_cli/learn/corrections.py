"""Candidate corrections (paper §IV-B, C, F; DESIGN §5): every edit, its STARHMM, EM, the FSA update.

A candidate is (node_mod, edge_add, n_new) minus the all-off one: 4K + 3 candidates for K >= 1.

- node_mod: all existing node parameters free; otherwise fixed.
- n_new > 0: new nodes with free parameters; transitions from every node and START to them and from
  them to every node are allowed.
- edge_add: transitions (and starts) between all existing nodes allowed.
- T(i) = {i} ∪ children(i) ∪ the above; training data = prior ∪ corrective demos.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import expit

from itmcd_cli.errors import ItmcdError
from itmcd_cli.learn import init_user
from itmcd_cli.model import classifiers, dynamics, fsa, mixture, starhmm
from itmcd_cli.model.task import Model, Node
from itmcd_cli.select.selection import NO_UPDATE


@dataclass(frozen=True)
class Candidate:
    node_mod: bool
    edge_add: bool
    n_new: int

    @property
    def name(self) -> str:
        parts = (["mod"] if self.node_mod else []) + (["edge"] if self.edge_add else [])
        parts += [f"add{self.n_new}"] if self.n_new else []
        return "+".join(parts)


def candidates(max_new: int) -> list[Candidate]:
    """All 4K+3 candidates (3 when K = 0), fewest new nodes first."""
    if max_new < 0:
        raise ItmcdError(f"must be >= 0, got {max_new}", where="--max-new")
    return [Candidate(mod, edge, k) for k in range(max_new + 1) for mod in (False, True) for edge in (False, True)
            if mod or edge or k]


def candidate_structure(model: Model, cand: Candidate) -> starhmm.Structure:
    """Allowed transitions over the model's nodes then ``cand.n_new`` new ones, and the free mask."""
    kappa, K = model.kappa, cand.n_new
    tot = kappa + K
    base = fsa.allowed_fsa([nd.id for nd in model.nodes], model.edges, model.start)
    allowed = np.zeros((tot + 1, tot), dtype=bool)
    allowed[:kappa, :kappa] = base[:kappa]
    allowed[tot, :kappa] = base[kappa]
    if K:
        allowed[:kappa, kappa:] = True
        allowed[kappa:tot, :] = True
        allowed[tot, kappa:] = True
    if cand.edge_add:
        allowed[:kappa, :kappa] = True
        allowed[tot, :kappa] = True
    free = np.r_[np.full(kappa, cand.node_mod), np.ones(K, bool)]
    return starhmm.Structure(allowed, free)


# ---------------------------------------------------------------- new-primitive initialisation


def base_gmm(model: Model, prior_demos, seed: int) -> tuple:
    """(GMM, fitted, anomaly threshold): the model's (s, a) GMM and False, or for a model without one a GMM
    fitted on its prior demos (BIC over 1..8) and True; and the log-density below which a corrective point
    is anomalous: with the hyper-parameter ``anomaly_heldout`` calibrated on held-out prior steps
    (:func:`itmcd_cli.model.mixture.heldout_threshold`), else the prior points' own quantile (the paper's
    rule), minus ``anomaly_margin``. Computed once per ``correct`` call, from children of the main ``seed``,
    with one BLAS/OpenMP thread (the same arithmetic in any process; several threads on a busy machine made
    it 10-20x slower)."""
    from threadpoolctl import threadpool_limits

    hyper = starhmm.hyper_of(model)
    with threadpool_limits(1):
        if model.gmm is not None:
            gmm, fitted = model.gmm, False
        else:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1 << 30,)))
            gmm, fitted = mixture.fit_gmm_bic(mixture.points(prior_demos), range(1, 9), rng), True
        if hyper["anomaly_heldout"]:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1 << 30, 2)))
            thr = mixture.heldout_threshold(gmm, list(prior_demos), rng, margin=hyper["anomaly_margin"])
        else:
            thr = mixture.anomaly_threshold(gmm, mixture.points(prior_demos), margin=hyper["anomaly_margin"])
    return gmm, fitted, thr


def heldout_anomaly_share(model: Model, prior, seed: int, gmm=None) -> float | None:
    """The share of held-out prior steps (leave one prior demo out) that the new-node anomaly rule flags
    with the model's mixture (or the one ``correct`` fits; ``gmm``: :func:`base_gmm`'s, fitted here when
    None): a high share means the mixture over-fits, and new nodes would start from ordinary steps. See
    :func:`itmcd_cli.model.mixture.heldout_flag_share`. One BLAS/OpenMP thread, as :func:`base_gmm`."""
    from threadpoolctl import threadpool_limits

    if gmm is None:
        gmm = base_gmm(model, prior.demos, seed)[0]
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1 << 30, 1)))
    with threadpool_limits(1):
        return mixture.heldout_flag_share(gmm, list(prior.demos), rng,
                                          margin=starhmm.hyper_of(model)["anomaly_margin"])


def init_new_nodes(
    model: Model, prior_demos, corr_demos, n_new: int, rng: np.random.Generator, hyper: dict,
    scales: starhmm.Scales, base: tuple,
) -> tuple[list[Node], object, dict]:
    """Initial parameters of ``n_new`` new nodes from the anomalous corrective points (§IV-F).

    Corrective step pairs scoring below ``base``'s threshold under the model's GMM are anomalous (at least
    2(n+m+1) per new node, the lowest-scoring, so a fit is possible); a GMM with ``n_new`` components over
    them assigns each anomalous step to a new node (hyper-parameter ``new_init: gmm``, the paper's), or
    :func:`time_labels` does, in time order (``new_init: time``: new nodes start as consecutive phases).
    The GMM's components join the model's either way.
    Each new node gets dynamics fitted on its steps, an initiation classifier separating its steps from
    the other corrective steps, and a bias-only termination with the mean duration of its runs.
    ``base`` is :func:`base_gmm`'s result. Returns the nodes, the base GMM joined with the new components,
    and notes for the manifest.
    """
    gmm, fitted, thr = base
    X_train = mixture.points(prior_demos)
    X_corr = mixture.points(corr_demos)
    n_min = 2 * (model.n + model.m + 1) * n_new
    idx = mixture.anomalies(gmm, thr, X_corr, n_min)
    sub = mixture.fit_gmm(X_corr[idx], n_new, rng)
    steps = starhmm.prepare(model, corr_demos)
    if hyper["new_init"] == "time":
        lab = time_labels(idx, [st.N for st in steps], n_new)
    else:
        lab = np.argmax(mixture.component_logpdf(sub, X_corr[idx]), axis=1)
    S, A, S1 = starhmm.stacked(steps)
    Phi = np.vstack([st.Phi for st in steps])
    first_id = max(nd.id for nd in model.nodes) + 1
    nodes = []
    for j in range(n_new):
        w = np.zeros(len(S))
        w[idx[lab == j]] = 1.0
        w_fit = w
        dyn = dynamics.fit_dynamics(S, A, S1, w, floor=scales.floor, ridge=hyper["ridge"], offset=hyper["offset"],
                                    col_scale=scales.col_scale, constants=scales.constants)
        if dyn is None:  # too few points in this component: fit on all anomalous points
            w_fit = np.zeros(len(S))
            w_fit[idx] = 1.0
            dyn = dynamics.fit_dynamics(S, A, S1, w_fit, floor=scales.floor, ridge=hyper["ridge"],
                                        offset=hyper["offset"], col_scale=scales.col_scale,
                                        constants=scales.constants)
        init = classifiers.fit_logistic(Phi, w, 1 - w, l2=hyper["l2"])
        runs = [b - a for v, a, b in fsa.runs(w > 0) if v]
        dur = max(1.0, float(np.mean(runs))) if runs else 1.0
        p_end = min(0.5, 1.0 / dur)
        term = np.zeros(model.n + 1)
        term[0] = np.log(p_end / (1 - p_end))
        nodes.append(Node(first_id + j, f"new_{j + 1}", init, term, dyn, scales.policy(S, A, w_fit, hyper["ridge"])))
    joined = mixture.join(gmm, sub, len(X_train), len(idx))
    notes = {"gmm_fitted_on_prior": fitted, "anomalous_steps": int(len(idx)), "corrective_steps": int(len(X_corr)),
             "new_node_steps": [int(np.sum(lab == j)) for j in range(n_new)],
             # the same threshold on the prior demos' own steps
             "prior_steps_flagged": float(np.mean(mixture.score_samples(gmm, X_train) < thr))}
    return nodes, joined, notes


def time_labels(idx: np.ndarray, lengths: Sequence[int], n_new: int) -> np.ndarray:
    """The new node of each anomalous step ``idx (P,)`` (rows of demos of ``lengths`` stacked), in time order:
    each demo's anomalous steps, sorted, split into ``n_new`` consecutive runs of (nearly) equal count, the
    first run to node 0. ``(P,)`` ints in [0, n_new)."""
    starts = np.r_[0, np.cumsum(lengths)]
    demo = np.searchsorted(starts, idx, side="right") - 1
    lab = np.empty(len(idx), int)
    for d in np.unique(demo):
        sel = np.flatnonzero(demo == d)
        rank = np.empty(len(sel), int)
        rank[np.argsort(idx[sel], kind="stable")] = np.arange(len(sel))
        lab[sel] = rank * n_new // len(sel)
    return lab


# ---------------------------------------------------------------- FSA update


def _fresh_names(taken: set[str], count: int) -> list[str]:
    out, k = [], 1
    while len(out) < count:
        if f"new_{k}" not in taken:
            out.append(f"new_{k}")
        k += 1
    return out


def update_fsa(
    model: Model, nodes: tuple[Node, ...], structure: starhmm.Structure, corr_demos, name: str,
    scales: starhmm.Scales,
) -> tuple[Model, dict[str, list[int]], dict[int, str], list[str]]:
    """Viterbi (the candidate's T) on each corrective demo, collapse, merge into the model's FSA.

    With the hyper-parameter ``min_phase > 0`` (seconds) the Viterbi paths are the most probable ones
    whose every phase lasts at least that long (:func:`itmcd_cli.model.kernels.viterbi`, ``min_steps``).

    New nodes no sequence uses are dropped; kept new nodes get consecutive ids and fresh names
    ``new_1``, ...; their policies are fitted on the steps Viterbi assigned to them (with the dynamics
    likelihood: :func:`starhmm.segment_policies`; ``scales`` are EM's).
    With ``drop_variants`` (hyper-parameter), new nodes that are variants of an existing node
    (:func:`same_role`) are not new primitives: the paths are recomputed without them.
    With ``prune_learned``, every transition the demos' paths learn must pay for itself
    (:func:`prune_learned`).
    Returns the updated model, each corrective demo's collapsed node-id sequence, the variants
    dropped (``{index among the new nodes: existing node's name}``) and the transitions pruned (``"a -> b"``).
    """
    kappa = model.kappa
    hyper = starhmm.hyper_of(model)
    steps = starhmm.prepare(model, corr_demos, segmenting=True)
    mins = starhmm.phase_steps(corr_demos, hyper["min_phase"])
    paths = [p for p, _ in starhmm.viterbi(nodes, structure, steps, mins)]
    if any(p.size and p[0] < 0 for p in paths):
        raise ItmcdError("a corrective demo has zero likelihood under the candidate", where=name)
    used_new = sorted({int(q) for p in paths for q in np.unique(p) if q >= kappa})
    variants = same_role(model, nodes, steps, paths, used_new) if hyper["drop_variants"] else {}
    if variants:  # not new primitives: the best paths without them
        keep = np.ones(len(nodes), bool)
        keep[list(variants)] = False
        cut = starhmm.Structure(structure.allowed & np.r_[keep, True][:, None] & keep[None, :], structure.free)
        paths = [p for p, _ in starhmm.viterbi(nodes, cut, steps, mins)]
        if any(p.size and p[0] < 0 for p in paths):
            raise ItmcdError("a corrective demo has zero likelihood under the candidate without its variant "
                             "nodes", where=name)
        used_new = sorted({int(q) for p in paths for q in np.unique(p) if q >= kappa})
    pruned: list[tuple] = []
    if hyper["prune_learned"]:
        paths, pruned = prune_learned(model, nodes, structure, steps, mins, paths)
        used_new = sorted({int(q) for p in paths for q in np.unique(p) if q >= kappa})
    first_id = max(nd.id for nd in model.nodes) + 1
    names = _fresh_names({nd.name for nd in model.nodes}, len(used_new))
    ids = [nd.id for nd in model.nodes] + [-1] * (len(nodes) - kappa)
    kept = list(nodes[:kappa])
    fitted = starhmm.segment_policies(nodes, used_new, steps, paths, scales, hyper, headings=True)
    for rank, q in enumerate(used_new):
        ids[q] = first_id + rank
        kept.append(replace(fitted[q], id=first_id + rank, name=names[rank]))
    sequences = [[ids[int(q)] for q in fsa.collapse(p)] for p in paths]
    node_ids, edges, start = fsa.merge([nd.id for nd in model.nodes], model.edges, model.start, sequences)
    assert set(node_ids) == {nd.id for nd in kept}
    updated = model.with_(name=name, nodes=tuple(kept), edges=tuple(map(tuple, edges)), start=tuple(start))
    label = {q: nodes[q].name if q < kappa else (names[used_new.index(q)] if q in used_new else f"new {q - kappa + 1}")
             for q in range(len(nodes))} | {fsa.START: fsa.START}
    variant_names = {int(q - kappa): model.nodes[i].name for q, i in variants.items()}
    return (updated, {d.id: seq for d, seq in zip(corr_demos, sequences, strict=True)}, variant_names,
            [f"{label[a]} -> {label[b]}" for a, b in pruned])


def prune_learned(model: Model, nodes: Sequence[Node], structure: starhmm.Structure, steps, mins,
                  paths: list[np.ndarray]) -> tuple[list[np.ndarray], list[tuple]]:
    """The corrective ``paths`` (phase indices into ``nodes``: the model's, then the candidate's new ones) once
    every transition they learn pays for itself, and the learned transitions the paths no longer take,
    ``(a, b)`` (``a`` may be ``fsa.START``).

    A transition the FSA update would learn (one the paths take that ``model``'s FSA lacks) is dropped when
    removing it from the merged FSA lowers the demos' Viterbi log-likelihood (minimum phases ``mins``) by less
    than the eta-weighted classifier parameters it adds (eqs. 12-13) at BIC's price, ln(#steps)/2 nats each.
    The one that pays least goes first, then the paths are recomputed; a drop that would strand a node the
    paths use is not tried. One demo is held to the same price as several (docs/choices.md 33-35).
    """
    import networkx as nx

    if not paths:
        return paths, []
    tot = len(nodes)
    index = {nd.id: k for k, nd in enumerate(model.nodes)}
    base = {(index[a], index[b]) for a, b in model.edges} | {(fsa.START, index[s]) for s in model.start}
    price = 0.5 * np.log(sum(len(p) for p in paths)) * 2 * (model.n + 1)  # nats per unit of sum_i eta_i

    def learned(ps) -> set:  # the transitions the paths take that the model's FSA lacks
        return set().union(*map(_transitions, ps)) - base

    def k_eta(trans) -> int:
        return sum(fsa.etas(range(tot), *_split(trans)).values())

    def viterbi(trans):
        allowed = fsa.allowed_fsa(range(tot), *_split(trans))
        res = starhmm.viterbi(nodes, starhmm.Structure(allowed, structure.free, structure.pi), steps, mins)
        return [p for p, _ in res], float(sum(v for _, v in res))

    given = paths
    first = learned(paths)
    trans = base | first
    paths, ll = viterbi(trans)
    while True:
        used = {int(q) for p in paths for q in np.unique(p)}
        k_now, best = k_eta(trans), None
        for t in sorted(learned(paths), key=str):
            trial = trans - {t}
            if not used <= nx.descendants(fsa.graph(range(tot), *_split(trial)), fsa.START):
                continue
            p2, ll2 = viterbi(trial)
            if any(p.size and p[0] < 0 for p in p2):
                continue
            excess = (ll - ll2) - price * (k_now - k_eta(trial))
            if excess < 0 and (best is None or excess < best[0]):
                best = (excess, p2, ll2)
        if best is None:  # nothing dropped: the update's own paths, unchanged
            gone = sorted(first - trans, key=str)
            return (paths, gone) if gone else (given, [])
        _, paths, ll = best
        trans = base | learned(paths)


def _transitions(path: np.ndarray) -> list[tuple]:
    """The FSA transitions a phase path takes, ``(a, b)`` with ``a`` possibly START (:func:`fsa.merge`'s)."""
    _, edges, start = fsa.merge([], [], [], [path])
    return [(fsa.START, s) for s in start] + [tuple(e) for e in edges]


def _split(trans) -> tuple[list[tuple[int, int]], list[int]]:
    """``(edges, start)`` of a set of transitions ``(a, b)`` (``a`` START for a start node)."""
    return [t for t in trans if t[0] != fsa.START], [b for a, b in trans if a == fsa.START]


def _gained(model: Model, updated: Model) -> tuple[np.ndarray, np.ndarray]:
    """``(after, new)``, each ``(updated.kappa + 1, updated.kappa)`` (last row START): the transitions to another
    node ``updated``'s FSA allows, and those of them ``model``'s (the first ``model.kappa`` nodes) did not."""
    k0, k1 = model.kappa, updated.kappa
    before = fsa.allowed_fsa([nd.id for nd in model.nodes], model.edges, model.start)
    after = fsa.allowed_fsa([nd.id for nd in updated.nodes], updated.edges, updated.start).copy()
    after[np.arange(k1), np.arange(k1)] = False  # staying is no transition
    new = after.copy()
    new[:k0, :k0] &= ~before[:k0]
    new[k1, :k0] &= ~before[k0]
    return after, new


def gained_parents(model: Model, updated: Model) -> np.ndarray:
    """``(updated.kappa,)``: which of ``model``'s nodes (the first ``model.kappa`` of ``updated``) can be entered
    in ``updated`` from a node, or from START, that could not enter them in ``model``."""
    _, new = _gained(model, updated)
    out = np.zeros(updated.kappa, bool)
    out[:model.kappa] = new[:, :model.kappa].any(axis=0)
    return out


def refit_gained_initiations(model: Model, updated: Model, demos) -> Model:
    """With the hyper-parameter ``initiation_gained``, for a candidate that keeps the model's nodes fixed: the
    initiations of the fixed nodes the FSA update gave a new parent (:func:`gained_parents`), refitted by
    EM's initiation M-step (:func:`starhmm.fit_initiations`) on ``updated``'s posteriors over ``demos`` (every
    training demo). A node's initiation is learned from the states its parents leave it in (paper §IV); an
    edge the corrections added is such a parent, and a node that never saw it would refuse it when executed.
    The other nodes, and the new ones (which EM fitted), are unchanged."""
    free = gained_parents(model, updated)
    if not free.any():
        return updated
    st = starhmm.fsa_structure(updated)
    steps = starhmm.prepare(updated, demos)
    posts = starhmm.e_step(updated.nodes, st, steps)
    if not all(np.isfinite(p.loglik) for p in posts):
        return updated
    return updated.with_(nodes=starhmm.fit_initiations(updated.nodes, replace(st, free=free), steps, posts,
                                                       starhmm.hyper_of(updated)))


def gained_children(model: Model, updated: Model) -> np.ndarray:
    """``(updated.kappa,)``: which nodes of ``updated`` (``model``'s first, then new ones) have several children in
    ``updated``'s FSA, one of them a child they lacked in ``model``'s (a new node with several counts)."""
    after, new = _gained(model, updated)
    k1 = updated.kappa
    return (after[:k1].sum(axis=1) >= 2) & new[:k1].any(axis=1)


def refit_gained_choices(model: Model, updated: Model, demos) -> Model:
    """With the hyper-parameter ``initiation_gained``: the choice among the children of every node that gained
    a child (:func:`gained_children`), refitted as at initialisation (:func:`init_user.handover_initiations`,
    docs/choices.md 29, 35) on the hand-overs of ``updated``'s Viterbi paths over ``demos`` (every training
    demo; minimum phases as the FSA update's). A node's children compete for the states it ends in: the edge a
    correction added changed that competition (grasp -> sort_blue beside grasp -> sort_red), and only the
    hand-overs, normalised over the children, say what tells them apart (the block's colour)."""
    parents = gained_children(model, updated)
    if not parents.any():
        return updated
    K, hyper = updated.kappa, starhmm.hyper_of(updated)
    st = starhmm.fsa_structure(updated)
    steps = starhmm.prepare(updated, demos)
    paths = starhmm.viterbi(updated.nodes, st, steps, starhmm.phase_steps(demos, hyper["min_phase"]))
    if any(not p.size or p[0] < 0 for p, _ in paths):
        return updated
    segs = [(di, v, a, b - 1) for di, (p, _) in enumerate(paths) for v, a, b in fsa.runs(p)]
    allowed = st.allowed.copy()
    allowed[:K][~parents] = False  # only the parents that gained a child; START's children keep theirs
    allowed[K] = False
    nodes = init_user.handover_initiations(list(updated.nodes), allowed,
                                           init_user.segment_handovers(segs, demos, updated.features, K),
                                           hyper["l2"])
    return updated.with_(nodes=tuple(nodes))


def same_role(model: Model, nodes, steps, paths, new: list[int]) -> dict[int, int]:
    """New phases that are variants of existing nodes: ``{new phase: existing phase}``.

    A primitive is its initiation and termination sets as much as its dynamics and policy (an option's
    initiation set, policy and termination condition). A run of a new node q on a corrective demo *plays
    the role* of an existing node i when i's initiation classifier accepts the run's first state and i's
    termination classifier accepts the state where the run hands over (sigma(w . phi) >= 0.5 each; a run
    that ends the demo is cut off by the recording, so only its start is tested, and a run that is the whole
    demo tests nothing and is never a role). When every run of q
    plays the role of some existing node, q does what the model already does, perhaps in another style:
    it is not a new primitive, and modifying those nodes is the candidate that should absorb it. The value
    is the existing node whose role covers most of q's steps.
    """
    kappa = len(model.nodes)
    W_init = np.array([nd.init for nd in nodes[:kappa]])
    W_term = np.array([nd.term for nd in nodes[:kappa]])
    out = {}
    for q in new:
        cover = np.zeros(kappa)
        every = True
        for st, p in zip(steps, paths, strict=True):
            for v, a, b in fsa.runs(p):
                if v != q:
                    continue
                ok = expit(W_init @ st.Phi[a]) >= 0.5
                if b < st.N:
                    ok &= expit(W_term @ st.Phi[b]) >= 0.5
                elif a == 0:
                    ok[:] = False
                if not ok.any():
                    every = False
                cover[ok] += b - a
        if every and cover.any():
            out[q] = int(np.argmax(cover))
    return out


# ---------------------------------------------------------------- one candidate


def run_candidate(model: Model, prior, corrective, cand: Candidate, seed: int, base: tuple,
                  callback=None) -> tuple[Model, dict]:
    """Initialise, fit (EM) and FSA-update one candidate. Deterministic given ``seed``.

    ``prior`` and ``corrective`` are DemoSets, ``base`` is :func:`base_gmm`'s result. Returns the candidate
    model and its manifest entry.
    """
    import multiprocessing
    import signal
    import threading

    from threadpoolctl import threadpool_limits

    if multiprocessing.parent_process() is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a --jobs worker: Ctrl-C is the parent's to handle
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    hyper = starhmm.hyper_of(model)
    train = list(prior.demos) + list(corrective.demos)
    with threadpool_limits(1):  # identical arithmetic in any process layout (--jobs N, Dask)
        steps = starhmm.prepare(model, train)
        # the model's scales (floors, ridge standardisation): from the demos it was trained on (the prior ones,
        # steps' first), so that old and new nodes are bounded alike (docs/choices.md 22)
        scales = starhmm.model_scales(model, steps[:len(prior.demos)])
        structure = candidate_structure(model, cand)
        nodes0 = tuple(model.nodes)
        notes: dict = {}
        gmm = model.gmm
        if cand.n_new:
            new_nodes, gmm, notes = init_new_nodes(model, prior.demos, corrective.demos, cand.n_new, rng, hyper,
                                                   scales, base)
            nodes0 = nodes0 + tuple(new_nodes)
        if cand.edge_add and hyper["prior_keeps_fsa"]:
            # the edit is the corrective demos': the prior demos keep the model's transitions among its nodes
            # (docs/choices.md 39), so an edge candidate's EM cannot teach a node another's part through them
            own = candidate_structure(model, Candidate(cand.node_mod, False, cand.n_new)).allowed
            steps = [replace(st, allowed=own) for st in steps[:len(prior.demos)]] + steps[len(prior.demos):]
        res = starhmm.fit_em(nodes0, structure, steps, hyper, callback=callback, scales=scales)
        updated, sequences, variants, pruned = update_fsa(model, res.nodes, structure, corrective.demos, cand.name,
                                                          scales)
        if hyper["initiation_gained"]:
            if not cand.node_mod:
                updated = refit_gained_initiations(model, updated, train)
            updated = refit_gained_choices(model, updated, train)
        if cand.node_mod and not cand.edge_add and not cand.n_new:
            # `mod` changes no structure: its refitted nodes act as they now explain every training demo
            # (their segments under the model's own FSA; docs/choices.md 26), not as the model they came from
            updated = updated.with_(nodes=starhmm.viterbi_policies(
                updated.nodes, starhmm.fsa_structure(updated), steps, scales, hyper,
                starhmm.phase_steps(train, hyper["min_phase"])))
    if cand.n_new:
        notes["new_nodes_kept"] = updated.kappa - model.kappa  # the others no corrective path used
        if variants:  # new node (0-based among the candidate's new ones) -> the existing node it duplicates
            notes["variants_dropped"] = {f"new {q + 1}": nm for q, nm in variants.items()}
    refs = [dict(r) for r in model.trained_on]
    for ds in (prior, corrective):
        if ds.path and ds.ref() not in refs:
            refs.append(ds.ref())
    updated = updated.with_(gmm=gmm, trained_on=tuple(refs), refit=_learned_record(model, updated, cand, res,
                                                                                   len(prior.demos), corrective))
    entry = {
        "name": cand.name,
        "node_mod": cand.node_mod,
        "edge_add": cand.edge_add,
        "n_new": cand.n_new,
        "seed": int(seed),
        "nodes": [{"id": nd.id, "name": nd.name} for nd in updated.nodes],
        "edges": [list(e) for e in updated.edges],
        "start": list(updated.start),
        "em": {"iterations": res.n_iter, "converged": res.converged, "max_iter": int(hyper["max_iter"]),
               "loglik": res.loglik,
               "loglik_trace": res.loglik_history, "objective_trace": res.history},
        "corrective_sequences": sequences,
        "runtime_s": round(time.perf_counter() - t0, 3),
        **({"new_node_init": notes} if notes else {}),
        **({"pruned": pruned} if pruned else {}),
    }
    return updated, entry


def _learned_record(model: Model, updated: Model, cand: Candidate, res, n_prior: int, corrective) -> dict:
    """What the candidate learned from the corrective demos: per existing node refitted by EM, the share of
    its weight sum_t gamma_t(i) from the corrective demos; the ids of the new nodes the FSA kept."""
    old = {nd.id for nd in model.nodes}
    new = [nd.id for nd in updated.nodes if nd.id not in old]
    if not cand.node_mod and not new:
        return {}
    share = {}
    if cand.node_mod:
        weight = np.array([p.gamma[:, : model.kappa].sum(axis=0) for p in res.posteriors])
        tot, corr = weight.sum(axis=0), weight[n_prior:].sum(axis=0)
        share = {nd.id: float(corr[i] / tot[i]) if tot[i] > 0 else 0.0 for i, nd in enumerate(model.nodes)}
    return {"demos": corrective.ref(), "share": share, **({"new": new} if new else {})}


def candidate_seeds(seed: int, cands: list[Candidate]) -> list[int]:
    """One seed per candidate, derived from ``seed`` and the candidate's position (any --jobs)."""
    children = np.random.SeedSequence(seed).spawn(len(cands))
    return [int(c.generate_state(1)[0]) for c in children]


# ---------------------------------------------------------------- all candidates, and the folder they go to


def check_inputs(model: Model, prior, corrective) -> None:
    from itmcd_cli.model.task import check_demos

    for ds in (prior, corrective):
        check_demos(model, ds, f"{ds.path}/manifest.yaml")
    if not corrective.demos:
        raise ItmcdError("no corrective demos", where=f"{corrective.path}/manifest.yaml", field="$.demos")


def correct(
    model: Model, prior, corrective, max_new: int, *, seed: int = 0, jobs: int = 1, dask: str | None = None,
    progress=None, done: dict[str, tuple[Model, dict]] | None = None, on_result=None,
) -> tuple[list[tuple[Model, dict]], float | None]:
    """Fit every candidate (in ``jobs`` worker processes, or on a Dask cluster): the results in candidate
    order, and :func:`heldout_anomaly_share` (None when ``max_new`` = 0).

    Results are identical for any ``jobs`` and with Dask for the same ``seed``; the base GMM is fitted once.
    ``done`` (name -> result) holds candidates finished earlier (``correct --resume``): they are not fitted
    again; ``on_result(model, entry)`` is called in this process as each other candidate finishes.
    """
    check_inputs(model, prior, corrective)
    cands = candidates(max_new)
    seeds = candidate_seeds(seed, cands)
    done = dict(done or {})
    todo = [i for i, c in enumerate(cands) if c.name not in done]
    results: list = [done.get(c.name) for c in cands]

    def finished(i: int, res) -> None:
        results[i] = res
        if on_result is not None:
            on_result(*res)
        if progress:
            progress.done(res[1]["name"], res[1])

    if todo and jobs > 1 and dask is None:
        share = _fit_in_pool(model, prior, corrective, max_new, seed, [(i, cands[i], seeds[i]) for i in todo],
                             jobs, finished)
        return results, share
    base = base_gmm(model, prior.demos, seed) if max_new else (model.gmm, False, None)
    if dask is not None and todo:
        import joblib

        tasks = [joblib.delayed(run_candidate)(model, prior, corrective, cands[i], seeds[i], base) for i in todo]
        for i, res in zip(todo, _run_dask(tasks, dask, jobs), strict=True):
            finished(i, res)
    else:
        for i in todo:
            cb = progress.iteration(cands[i].name) if progress else None
            finished(i, run_candidate(model, prior, corrective, cands[i], seeds[i], base, callback=cb))
    return results, heldout_anomaly_share(model, prior, seed, base[0]) if max_new else None


def _fit_in_pool(model: Model, prior, corrective, max_new: int, seed: int, todo: list[tuple[int, Candidate, int]],
                 jobs: int, finished) -> float | None:
    """``correct``'s fan-out over ``jobs`` worker processes; ``todo`` holds (index, candidate, seed).

    On Linux the workers are forked from this process: they import nothing, load no cache and share its
    memory (elsewhere they are spawned, import the package and get the model and demos once each).
    Two candidates without new nodes start at once, while this process fits the base GMM they do not
    need; then the base GMM's held-out share, and the other candidates largest first (most new nodes,
    most free parameters) so that the workers finish together. Each result is passed to ``finished`` as
    it arrives (kept for --resume). Returns :func:`heldout_anomaly_share` (None when ``max_new`` = 0).
    """
    import multiprocessing
    import queue
    import sys

    ctx = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
    todo = sorted(todo, key=lambda t: (-t[1].n_new, not t[1].node_mod, t[0]))
    first = [t for t in todo if not t[1].n_new][:jobs]
    later = [t for t in todo if t not in first]
    arrived: queue.SimpleQueue = queue.SimpleQueue()  # (index or "heldout", result or exception)

    def submit(key, fn, *args) -> None:
        pool.apply_async(fn, args, callback=lambda r: arrived.put((key, r)),
                         error_callback=lambda e: arrived.put((key, e)))

    pool = ctx.Pool(min(jobs, len(todo)), initializer=_worker_start, initargs=(model, prior, corrective))
    try:
        for i, cand, s in first:
            submit(i, _worker_fit, cand, s, (model.gmm, False, None))
        base = base_gmm(model, prior.demos, seed) if max_new else (model.gmm, False, None)
        if max_new:
            submit("heldout", _worker_heldout, seed, base[0])
        for i, cand, s in later:
            submit(i, _worker_fit, cand, s, base)
        share = None
        for _ in range(len(todo) + bool(max_new)):
            key, res = arrived.get()
            if isinstance(res, BaseException):
                raise res
            if key == "heldout":
                share = res
            else:
                finished(key, res)
        pool.close()
        pool.join()
    finally:
        pool.terminate()
    return share


_WORKER: dict = {}  # a --jobs worker's model and demos (_worker_start)


def _worker_start(model: Model, prior, corrective) -> None:
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # one BLAS/OpenMP thread for the worker's life: the candidates' arithmetic, and a forked worker's
    # OpenMP would wait forever for the parent's threads if the parent had used several
    threadpool_limits(1)
    _WORKER.update(model=model, prior=prior, corrective=corrective)


def _worker_fit(cand: Candidate, seed: int, base: tuple) -> tuple[Model, dict]:
    return run_candidate(_WORKER["model"], _WORKER["prior"], _WORKER["corrective"], cand, seed, base)


def _worker_heldout(seed: int, gmm) -> float | None:
    return heldout_anomaly_share(_WORKER["model"], _WORKER["prior"], seed, gmm)


def _run_dask(tasks, address: str, jobs: int) -> list:
    import joblib

    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ItmcdError("Dask is not installed (pip install 'itmcd[dask]')", where="--dask") from None
    if address == "local":
        cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(address, timeout=10)
        except OSError as exc:
            raise ItmcdError(f"cannot reach the Dask scheduler ({exc})", where="--dask") from None
    try:
        with joblib.parallel_config(backend="dask"):
            results = joblib.Parallel(n_jobs=-1)(tasks)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results


def write_candidates(folder, model: Model, model_ref: dict, prior, corrective, results, *, max_new: int,
                     seed: int, prov: dict, heldout_flagged: float | None = None) -> None:
    """Write ``manifest.yaml`` and ``NAME/model.yaml`` per candidate (plus ``no-update``) into ``folder``."""
    from pathlib import Path

    from itmcd_cli.io.files import dump_yaml
    from itmcd_cli.io.model_file import write_model

    folder = Path(folder)
    base = {"name": model.name, **model_ref}
    entries = [{"name": NO_UPDATE, "node_mod": False, "edge_add": False, "n_new": 0,
                "nodes": [{"id": nd.id, "name": nd.name} for nd in model.nodes],
                "edges": [list(e) for e in model.edges], "start": list(model.start)}]
    (folder / NO_UPDATE).mkdir()
    write_model(folder / NO_UPDATE / "model.yaml",
                model.with_(name=NO_UPDATE, refit={},
                            provenance={**prov, "base_model": base, "candidate": NO_UPDATE}))
    for cand_model, entry in results:
        (folder / entry["name"]).mkdir()
        write_model(folder / entry["name"] / "model.yaml",
                    cand_model.with_(provenance={**prov, "base_model": base, "candidate": entry["name"],
                                                 "seed": entry["seed"]}))
        entries.append(entry)
    doc = {"format": "itmcd.candidates/1", "base_model": base, "prior": prior.ref(), "corrective": corrective.ref(),
           "max_new": max_new, "seed": seed, "candidates": entries, "provenance": prov}
    if heldout_flagged is not None:  # new nodes' anomaly rule on held-out prior steps (over-fit check)
        doc["heldout_prior_steps_flagged"] = heldout_flagged
    (folder / "manifest.yaml").write_text(dump_yaml(doc))
