"""Scoring a model on demos: log-likelihoods, Viterbi paths, the parameter count k, AIC, BIC and mixed.

k is eqs. 12-13 (:func:`itmcd_cli.model.task.n_params`). Likelihoods leave out P(s_1) and P(a_t).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from itmcd_cli.model import fsa, starhmm
from itmcd_cli.model.task import Model, check_demos, n_params, node_params


def refit_params(model: Model, demos_sha256: str | None) -> float:
    """Parameters of existing nodes re-estimated on the evaluated demos: sum_i share_i k_i.

    ``share_i`` (recorded by ``correct`` in ``model.refit``) is the fraction of node i's EM weight that
    came from the corrective demos; it counts only when those are the demos being scored.
    """
    if not model.refit or model.refit["demos"].get("sha256") != demos_sha256:
        return 0.0
    per_node = node_params(model)
    return float(sum(share * per_node[i] for i, share in model.refit["share"].items() if i in per_node))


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


def mixed(loglik: float, k_known: float, k_learned: float, n_steps: int) -> float:
    """2 k_known + k_learned ln(#steps) - 2 ln L: AIC's cost for the parameters a model brought, BIC's for
    those it learned from the evaluated demos; +inf when L = 0."""
    if not np.isfinite(loglik):
        return math.inf
    return 2 * k_known + k_learned * math.log(n_steps) - 2 * loglik


@dataclass(frozen=True)
class DemoScore:
    id: str
    loglik: float          # marginal (forward) log-likelihood
    viterbi_loglik: float  # joint log-probability of the Viterbi path
    path: list[int]        # node ids, one per step (N = T - 1)


@dataclass(frozen=True)
class ModelScore:
    model: str
    k: int
    demos: list[DemoScore]

    @property
    def n_steps(self) -> int:
        return sum(len(d.path) for d in self.demos)

    @property
    def viterbi_loglik(self) -> float:
        return float(sum(d.viterbi_loglik for d in self.demos))

    def to_json(self) -> dict:
        return {"k": self.k, "demos": [
            {"id": d.id, "loglik": d.loglik, "viterbi_loglik": d.viterbi_loglik, "path": d.path}
            for d in self.demos]}

    def to_text(self) -> str:
        lines = [f"model {self.model}: k = {self.k}  (likelihoods leave out P(s_1) and P(a_t))",
                 f"{'demo':<24} {'steps':>6} {'loglik':>14} {'viterbi':>14} {'AIC':>14}  path"]
        for d in self.demos:
            lines.append(f"{d.id:<24} {len(d.path):>6} {d.loglik:>14.2f} {d.viterbi_loglik:>14.2f} "
                         f"{aic(d.viterbi_loglik, self.k):>14.2f}  {_runs(d.path)}")
        total = self.viterbi_loglik
        lines.append(f"{'total':<24} {self.n_steps:>6} {'':>14} {total:>14.2f} {aic(total, self.k):>14.2f}")
        return "\n".join(lines)


def _runs(path: list[int]) -> str:
    """``0x12 1x30 2x8``: the path as runs of node ids."""
    return " ".join(f"{v}x{b - a}" for v, a, b in fsa.runs(path))


def score_model(model: Model, ds, *, model_path: str = "", demos_path: str = "") -> ModelScore:
    """Marginal and Viterbi log-likelihood of each demo of ``ds`` under T(i) = {i} ∪ children(i)."""
    check_demos(model, ds, f"{demos_path}/manifest.yaml" if demos_path else "demos")
    structure = starhmm.fsa_structure(model)
    steps = starhmm.prepare(model, ds.demos)
    ids = np.array([nd.id for nd in model.nodes])
    demos = []
    for d, (ll, path, vll) in zip(ds.demos, starhmm.score(model.nodes, structure, steps), strict=True):
        demos.append(DemoScore(d.id, float(ll), float(vll),
                               [int(ids[p]) if p >= 0 else -1 for p in path]))
    return ModelScore(model.name, n_params(model), demos)
