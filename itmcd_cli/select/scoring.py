"""Scoring a model on demos: log-likelihoods, Viterbi paths, the parameter count k, AIC, BIC and mixed.

k is eqs. 12-13 (:func:`itmcd_cli.model.task.n_params`). Likelihoods leave out P(s_1), and P(a_t) unless the
model scores its policies (the joint likelihood, or ``score_policy``: :func:`itmcd_cli.model.task.scores_policy`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from itmcd_cli.model import fsa, starhmm
from itmcd_cli.model.task import Model, check_demos, n_params, node_params


def refit_params(model: Model, demos_sha256: str | None) -> float:
    """Parameters of existing nodes re-estimated on the evaluated demos: sum_i share_i k_i over
    :func:`refit_shares` (it counts only when those are the demos being scored)."""
    return float(sum(s * k for k, s in refit_shares(model, demos_sha256)))


def refit_shares(model: Model, demos_sha256: str | None) -> tuple[tuple[int, float], ...]:
    """(k_i, share_i) of each existing node ``correct`` refitted partly on the evaluated demos (``share_i``:
    the fraction of its EM weight from them, ``model.refit``); empty when they are not the demos scored."""
    if not model.refit or model.refit["demos"].get("sha256") != demos_sha256:
        return ()
    per_node = node_params(model)
    return tuple((per_node[i], float(s)) for i, s in sorted(model.refit["share"].items()) if i in per_node)


def refit_price(shares, n_steps: int) -> float:
    """What ``mixed`` charges for refitted parameters, in score units (2 x nats): sum_i k_i min(-ln(1 -
    share_i), ln(#steps)) over ``shares`` ((k_i, share_i), :func:`refit_shares`).

    A parameter whose data grow from W (1 - share) to W steps gains precision by the factor 1 / (1 - share),
    and its Laplace (Occam) cost is the log of that growth; a node refitted on the scored demos alone
    costs what a new node's parameter does (BIC's ln(#steps)), never more.
    """
    cap = math.log(n_steps)
    return float(sum(k * min(-math.log1p(-s) if s < 1.0 else cap, cap) for k, s in shares))


def new_params(model: Model, demos_sha256: str | None) -> int:
    """Parameters of the nodes ``correct`` added (``model.refit["new"]``), learned on the evaluated demos."""
    if not model.refit or model.refit["demos"].get("sha256") != demos_sha256:
        return 0
    per_node = node_params(model)
    return int(sum(per_node[i] for i in model.refit.get("new", ()) if i in per_node))


def aic(loglik: float, k: int) -> float:
    """2k - 2 ln L; +inf when L = 0."""
    return math.inf if not np.isfinite(loglik) else 2 * k - 2 * loglik


def bic(loglik: float, k: int, n_steps: int) -> float:
    """k ln(#steps) - 2 ln L; +inf when L = 0."""
    return math.inf if not np.isfinite(loglik) else k * math.log(n_steps) - 2 * loglik


def mixed(loglik: float, k_known: float, k_learned: float, n_steps: int, refit: float = 0.0) -> float:
    """2 k_known + k_learned ln(#steps) + refit - 2 ln L: AIC's cost for the parameters a model brought, BIC's
    for those it learned from the evaluated demos, and ``refit`` (:func:`refit_price`) for those it
    re-estimated on them; +inf when L = 0."""
    if not np.isfinite(loglik):
        return math.inf
    return 2 * k_known + k_learned * math.log(n_steps) + refit - 2 * loglik


@dataclass(frozen=True)
class LabelAgreement:
    """How a Viterbi segmentation agrees with a demo's step labels (steps with a label only).

    ``accuracy``: share of labelled steps whose node is the one matched to their label, under the best
    one-to-one matching of nodes to labels (Hungarian, on the node x label contingency table); ``matching``
    node id -> label name; ``boundary_errors``: per label change, the distance in steps to the nearest
    change of node (None when the path never changes)."""

    accuracy: float
    matching: dict[int, str]
    boundary_errors: list[int | None]

    def to_json(self) -> dict:
        return {"accuracy": self.accuracy, "matching": {str(k): v for k, v in self.matching.items()},
                "boundary_errors": self.boundary_errors}


def label_agreement(path: list[int], labels: np.ndarray, label_names: tuple[str, ...]) -> LabelAgreement | None:
    """Agreement of ``path (N,)`` (node ids per step) with ``labels`` (>= N,) indices into ``label_names``
    (-1: none; step t carries the label of the state it starts from). None without labelled steps."""
    from scipy.optimize import linear_sum_assignment

    lab = np.asarray(labels)[: len(path)]
    p = np.asarray(path)
    keep = (lab >= 0) & (p >= 0)
    if not keep.any():
        return None
    nodes, ni = np.unique(p[keep], return_inverse=True)
    labs, li = np.unique(lab[keep], return_inverse=True)
    table = np.zeros((len(nodes), len(labs)), int)
    np.add.at(table, (ni, li), 1)
    rows, cols = linear_sum_assignment(-table)
    accuracy = float(table[rows, cols].sum() / keep.sum())
    matching = {int(nodes[r]): label_names[int(labs[c])] for r, c in zip(rows, cols, strict=True)}
    node_changes = np.flatnonzero(np.diff(p) != 0) + 1
    lab_changes = [t for t in range(1, len(lab)) if lab[t] >= 0 and lab[t - 1] >= 0 and lab[t] != lab[t - 1]]
    errors = [int(np.abs(node_changes - t).min()) if node_changes.size else None for t in lab_changes]
    return LabelAgreement(accuracy, matching, errors)


def extrapolation_words(ext: dict, n: int) -> str:
    """``ext`` (:meth:`ModelScore.extrapolation`) of a path of ``n`` steps, in words."""
    nodes = ", ".join(f"{k} {v}" for k, v in sorted(ext["nodes"].items(), key=lambda kv: -kv[1]))
    return (f"extrapolates on {ext['steps']} of {n} steps ({100 * ext['share']:.0f}%; leverage > 1, outside what "
            f"the node was fitted on): {nodes}")


@dataclass(frozen=True)
class DemoScore:
    id: str
    loglik: float          # marginal (forward) log-likelihood
    viterbi_loglik: float  # joint log-probability of the Viterbi path
    path: list[int]        # node ids, one per transition (N = T - 1)
    labels: LabelAgreement | None = None
    extrapolated: dict[int, int] | None = None  # node id -> path steps with leverage > 1 (None: no node has V)

    @property
    def extrapolated_steps(self) -> int:
        return sum(self.extrapolated.values()) if self.extrapolated else 0


@dataclass(frozen=True)
class ModelScore:
    model: str
    k: int
    demos: list[DemoScore]
    node_names: dict[int, str] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return sum(len(d.path) for d in self.demos)

    @property
    def viterbi_loglik(self) -> float:
        return float(sum(d.viterbi_loglik for d in self.demos))

    def runs(self, path: list[int]) -> str:
        """``reach×44 push×42 retract×65``: the path as runs of node names (ids when unnamed)."""
        return " ".join(f"{self.node_names.get(v, v)}×{b - a}" for v, a, b in fsa.runs(path))

    def extrapolation(self, d: DemoScore) -> dict:
        """``{"steps", "share", "nodes": {name: steps}}``: the path steps of ``d`` whose node extrapolates."""
        return {"steps": d.extrapolated_steps, "share": d.extrapolated_steps / max(len(d.path), 1),
                "nodes": {str(self.node_names.get(i, i)): c for i, c in (d.extrapolated or {}).items()}}

    def to_json(self) -> dict:
        out = []
        for d in self.demos:
            entry = {"id": d.id, "loglik": d.loglik, "viterbi_loglik": d.viterbi_loglik, "path": d.path,
                     "segments": [{"node": v, "name": self.node_names.get(v), "transitions": b - a}
                                  for v, a, b in fsa.runs(d.path)]}
            if d.labels is not None:
                entry["labels"] = d.labels.to_json()
            if d.extrapolated is not None:
                entry["extrapolated"] = self.extrapolation(d)
            out.append(entry)
        return {"k": self.k, "demos": out}

    def to_text(self) -> str:
        lines = [f"model {self.model}: k = {self.k}  (likelihoods leave out P(s_1) and P(a_t))",
                 f"{'demo':<24} {'transitions':>11} {'loglik':>14} {'viterbi':>14} {'AIC':>14}  path"]
        for d in self.demos:
            lines.append(f"{d.id:<24} {len(d.path):>11} {d.loglik:>14.2f} {d.viterbi_loglik:>14.2f} "
                         f"{aic(d.viterbi_loglik, self.k):>14.2f}  {self.runs(d.path)}")
            if d.labels is not None:
                errs = [e for e in d.labels.boundary_errors if e is not None]
                bound = (f"label changes {len(d.labels.boundary_errors)}, nearest node change off by mean "
                         f"{np.mean(errs):.1f}, max {max(errs)} transitions" if errs else "no node change")
                match = ", ".join(f"{self.node_names.get(k, k)}={v}" for k, v in d.labels.matching.items())
                lines.append(f"{'':<24} labels: {100 * d.labels.accuracy:.1f}% of labelled steps agree ({match}); "
                             + bound)
            if d.extrapolated_steps:
                lines.append(f"{'':<24} {extrapolation_words(self.extrapolation(d), len(d.path))}")
        total = self.viterbi_loglik
        lines.append(f"{'total':<24} {self.n_steps:>11} {'':>14} {total:>14.2f} {aic(total, self.k):>14.2f}")
        return "\n".join(lines)


def score_model(model: Model, ds, *, model_path: str = "", demos_path: str = "") -> ModelScore:
    """Marginal and Viterbi log-likelihood of each demo of ``ds`` under T(i) = {i} ∪ children(i); with the
    demo set's step labels, the segmentation's agreement with them."""
    check_demos(model, ds, f"{demos_path}/manifest.yaml" if demos_path else "demos")
    structure = starhmm.fsa_structure(model)
    steps = starhmm.at_own_pace(model, starhmm.prepare(model, ds.demos, scoring=True))
    ids = np.array([nd.id for nd in model.nodes])
    demos = []
    for d, st, (ll, path, vll) in zip(ds.demos, steps, starhmm.score(model.nodes, structure, steps), strict=True):
        path_ids = np.where(path >= 0, ids[np.clip(path, 0, None)], -1).tolist()
        agree = None
        if d.labels is not None and ds.label_names and path_ids and path_ids[0] >= 0:
            agree = label_agreement(path_ids, d.labels, ds.label_names)
        ext = starhmm.extrapolated(model.nodes, st, path)
        ext = None if ext is None else {int(ids[i]): c for i, c in ext.items()}
        demos.append(DemoScore(d.id, float(ll), float(vll), path_ids, agree, ext))
    return ModelScore(model.name, n_params(model), demos, {nd.id: nd.name for nd in model.nodes})
