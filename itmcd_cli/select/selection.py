"""Model selection (paper §IV-D): Viterbi under T(i) = {i} ∪ children(i), k by eqs. 12-13, AIC, BIC or mixed.

For each model, L is the product over the evaluated demos of the Viterbi path probabilities;
AIC = 2k - 2 ln L (BIC = k ln(#steps) - 2 ln L; mixed = 2 k_known + k_new ln(#steps) + refit cost - 2 ln L,
where k_new counts the parameters of the nodes a correction added, learned from the evaluated demos, and
the refit cost prices existing nodes re-estimated on them: under the "refit" penalty their refitted share
sum_i share_i k_i at ln(#steps), under "laplace" their Laplace price, scoring.refit_price); the lowest wins,
ties going to the smaller k, then to ``no-update``.
A model that cannot explain a demo (ln L = -inf) scores +inf, printed ``inf``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.files import read_validated
from itmcd_cli.io.model_file import read_model
from itmcd_cli.model.task import Model, check_demos, likelihood_of, scores_heading
from itmcd_cli.select import scoring

CRITERIA = ("aic", "bic", "mixed")
NO_UPDATE = "no-update"  # the name of the unchanged model among the candidates


@dataclass(frozen=True)
class Table:
    """Viterbi log-likelihoods ``loglik[model][demo]``, parameter counts ``k[model]``, demo step counts."""

    models: list[str]
    demos: list[str]
    k: dict[str, int]
    loglik: dict[str, dict[str, float]]
    steps: dict[str, int]
    k_refit: dict[str, float] | None = None  # parameters refitted on the evaluated demos (penalty "refit")
    k_new: dict[str, int] | None = None  # parameters of the nodes a correction added (part of k)
    refit_shares: dict[str, tuple] | None = None  # (k_i, share_i) of the refitted nodes (penalty "laplace")
    extrapolated: dict[str, dict[str, dict]] | None = None  # model -> demo -> ModelScore.extrapolation, when any

    def extrapolating(self, model: str) -> list[tuple[str, dict]]:
        """(demo, extrapolation) of each demo on which ``model``'s path extrapolates on at least
        ``EXTRAPOLATION_SHARE`` of its steps."""
        per_demo = (self.extrapolated or {}).get(model, {})
        return [(d, e) for d, e in per_demo.items() if e["share"] >= EXTRAPOLATION_SHARE]

    def k_eff(self, model: str) -> float:
        """The k AIC and BIC use: eq. 12's k, plus the refitted parameters under "refit" and "laplace"."""
        return self.k[model] + (self.k_refit[model] if self.k_refit else 0.0)

    def k_added(self, model: str) -> int:
        """Parameters of the nodes a correction added (0 without ``k_new``)."""
        return self.k_new[model] if self.k_new else 0

    def refit_price(self, model: str, n_steps: int) -> float:
        """What ``mixed`` charges for the refitted parameters: 0 under "paper", k_refit ln(#steps) under
        "refit", their Laplace price under "laplace" (the table has the shares; scoring.refit_price)."""
        if not self.k_refit:
            return 0.0
        if self.refit_shares is None:
            return self.k_refit[model] * math.log(n_steps)
        return scoring.refit_price(self.refit_shares[model], n_steps)

    def total(self, model: str) -> float:
        return float(sum(self.loglik[model][d] for d in self.demos))

    def score(self, model: str, criterion: str, demo: str | None = None) -> float:
        ll = self.total(model) if demo is None else self.loglik[model][demo]
        if criterion == "aic":
            return scoring.aic(ll, self.k_eff(model))
        n = sum(self.steps.values()) if demo is None else self.steps[demo]
        if criterion == "mixed":
            return scoring.mixed(ll, self.k[model] - self.k_added(model), self.k_added(model), n,
                                 self.refit_price(model, n))
        return scoring.bic(ll, self.k_eff(model), n)

    def ranking(self, criterion: str) -> list[str]:
        """Models from best to worst: lowest score, then smallest k, then ``no-update``, then name.

        (An edit that changed nothing ties exactly with ``no-update``; the unchanged model wins.)
        """
        return sorted(self.models, key=lambda m: (self.score(m, criterion), self.k[m], m != NO_UPDATE, m))

    def decision(self, criterion: str) -> tuple[str, float, str | None]:
        """(selected, margin to the runner-up, runner-up)."""
        r = self.ranking(criterion)
        if len(r) < 2:
            return r[0], math.inf, None
        a, b = self.score(r[0], criterion), self.score(r[1], criterion)
        return r[0], (b - a) if math.isfinite(a) else math.nan, r[1]


PENALTIES = ("paper", "refit", "laplace")


def score_table(models: list[Model], ds, demos_where: str, penalty: str = "paper") -> Table:
    """Viterbi log-likelihoods of every model on every demo of ``ds``.

    ``penalty``: "paper" is eq. 12's k; "refit" adds, per model, the parameters of existing nodes that
    ``correct`` re-estimated partly on these very demos (sum_i share_i k_i, scoring.refit_params): without
    it, a refit of unchanged structure always beats ``no-update`` by in-sample optimism; "laplace" counts
    the same under AIC and BIC and prices them by their Laplace cost under mixed (scoring.refit_price).
    """
    names = [m.name for m in models]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ItmcdError(f"two models are named {sorted(dup)[0]!r}; model names must differ", where="--model")
    for m in models:  # every model before any scoring
        check_demos(m, ds, demos_where)
    for key, kind, why in (("likelihood", likelihood_of, "the joint one also scores the actions"),
                           ("score_heading", scores_heading, "one also scores where the actions head")):
        kinds = {m.name: kind(m.hyper) for m in models}
        if len(set(kinds.values())) > 1:
            a, b = models[0].name, next(m.name for m in models if kinds[m.name] != kinds[models[0].name])
            raise ItmcdError(f"models {a!r} ({key} {kinds[a]}) and {b!r} ({key} {kinds[b]}) use different "
                             f"likelihoods: their scores are not comparable ({why})", where="--model",
                             field=f"$.hyper.{key}")
    loglik, k, ext = {}, {}, {}
    for m in models:
        sc = scoring.score_model(m, ds)
        loglik[m.name] = {d.id: d.viterbi_loglik for d in sc.demos}
        k[m.name] = sc.k
        ext[m.name] = {d.id: sc.extrapolation(d) for d in sc.demos if d.extrapolated_steps}
    refit = penalty in ("refit", "laplace")
    k_refit = {m.name: scoring.refit_params(m, ds.sha256) for m in models} if refit else None
    shares = {m.name: scoring.refit_shares(m, ds.sha256) for m in models} if penalty == "laplace" else None
    k_new = {m.name: scoring.new_params(m, ds.sha256) for m in models}
    return Table(names, [d.id for d in ds.demos], k, loglik, {d.id: d.steps - 1 for d in ds.demos}, k_refit, k_new,
                 shares, {m: e for m, e in ext.items() if e} or None)


def score_tables(models: list[Model], ds, demos_where: str) -> dict[str, Table]:
    """:func:`score_table` under every penalty (``PENALTIES``), from one Viterbi scoring of the models."""
    laplace = score_table(models, ds, demos_where, penalty="laplace")
    return {"paper": replace(laplace, k_refit=None, refit_shares=None), "refit": replace(laplace, refit_shares=None),
            "laplace": laplace}


def load_candidates(folder: Path) -> tuple[list[Model], dict]:
    """The ``no-update`` model and every candidate of a ``correct`` output, checked to share one base model,
    and the ``{path, sha256}`` of the corrective set they were fitted on."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ItmcdError("candidates folder not found", where=str(folder))
    mpath = folder / "manifest.yaml"
    doc = read_validated(mpath, "candidates")
    base = doc["base_model"]["sha256"]
    models = []
    for entry in doc["candidates"]:
        path = folder / entry["name"] / "model.yaml"
        m = read_model(path)
        made_from = (m.provenance.get("base_model") or {}).get("sha256")
        if made_from != base:
            raise ItmcdError(f"made from another model (base sha256 {str(made_from)[:12]}..., the manifest's "
                             f"{base[:12]}...)", where=str(path), field="$.provenance.base_model")
        if m.name != entry["name"]:
            raise ItmcdError(f"model name {m.name!r} differs from the manifest's {entry['name']!r}", where=str(path),
                             field="$.name")
        models.append(m)
    return models, dict(doc["corrective"])


def _fmt(x: float) -> str:
    return "inf" if x == math.inf else ("-inf" if x == -math.inf else f"{x:.2f}")


def markdown(table: Table, criterion: str) -> str:
    """Demos as rows, models as columns (like Fig. 6); the best per row in bold; an 'all demos' row."""
    rows = list(table.demos) + (["all demos"] if len(table.demos) > 1 else [])
    head = f"| {criterion.upper()} | " + " | ".join(table.models) + " |"
    lines = [head, "|" + "---|" * (len(table.models) + 1)]
    lines.append("| k | " + " | ".join(str(table.k[m]) for m in table.models) + " |")
    if table.k_refit and any(table.k_refit.values()):
        lines.append("| k refit | " + " | ".join(f"{table.k_refit[m]:.1f}" for m in table.models) + " |")
    for r in rows:
        demo = None if r == "all demos" else r
        vals = {m: table.score(m, criterion, demo) for m in table.models}
        best = min(vals.values())
        cells = [f"**{_fmt(v)}**" if v == best and math.isfinite(v) else _fmt(v) for v in vals.values()]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def scores_csv(table: Table, criterion: str) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["model", "demo", "loglik", "k", "score", *CRITERIA, "steps", "k_refit", "k_new", "refit_shares"])
    for m in table.models:
        for d in table.demos:
            w.writerow([m, d, repr(table.loglik[m][d]), table.k[m], _fmt_csv(table.score(m, criterion, d)),
                        *(_fmt_csv(table.score(m, c, d)) for c in CRITERIA), table.steps[d],
                        repr(table.k_refit[m]) if table.k_refit else "0.0", table.k_added(m),
                        json.dumps(table.refit_shares[m]) if table.refit_shares is not None else ""])
    return buf.getvalue()


def read_scores_csv(path: Path) -> Table:
    """The :class:`Table` a ``scores.csv`` was written from (its scores recomputed from loglik, k, steps)."""
    loglik: dict[str, dict[str, float]] = {}
    k, k_refit, k_new, steps, shares = {}, {}, {}, {}, {}
    with Path(path).open() as f:
        for row in csv.DictReader(f):
            m, d = row["model"], row["demo"]
            loglik.setdefault(m, {})[d] = float(row["loglik"])
            k[m], k_refit[m], k_new[m] = int(row["k"]), float(row["k_refit"]), int(row.get("k_new") or 0)
            if row.get("refit_shares"):
                shares[m] = tuple((int(a), float(b)) for a, b in json.loads(row["refit_shares"]))
            steps[d] = int(row["steps"])
    return Table(list(loglik), list(steps), k, loglik, steps, k_refit, k_new, shares if shares else None)


def _fmt_csv(x: float) -> str:
    return "inf" if x == math.inf else repr(float(x))


NEAR_TIE = 10.0  # a margin below this (score units, 2 x nats) is flagged: the runner-up is not clearly worse
EXTRAPOLATION_SHARE = 0.15  # a path extrapolating on this share of a demo's steps is flagged (docs/choices.md 37)


def describe(model: Model, base: Model | None) -> str:
    """What a candidate changed relative to ``base`` (the unchanged model), in words: nodes and edges added
    or removed (with their neighbours), and which existing nodes were refitted on the scored demos."""
    if base is None or model.name == base.name:
        return "no change" if base is not None else f"{model.kappa} nodes, {len(model.edges)} edges"
    name = {nd.id: nd.name for nd in (*base.nodes, *model.nodes)}

    def arcs(m: Model) -> set[tuple[str, str]]:
        return {(name[a], name[b]) for a, b in m.edges} | {("START", name[s]) for s in m.start}

    old_ids = {nd.id for nd in base.nodes}
    parts = []
    new_arcs, lost = arcs(model) - arcs(base), arcs(base) - arcs(model)
    for nd in model.nodes:
        if nd.id not in old_ids:
            ins = sorted(a for a, b in new_arcs if b == nd.name)
            outs = sorted(b for a, b in new_arcs if a == nd.name)
            parts.append(f"adds node {nd.name} ({', '.join(ins) or '-'} → {nd.name} → {', '.join(outs) or '-'})")
    new_names = {nd.name for nd in model.nodes if nd.id not in old_ids}
    parts += [f"adds edge {a} → {b}" for a, b in sorted(new_arcs) if a not in new_names and b not in new_names]
    parts += [f"drops edge {a} → {b}" for a, b in sorted(lost)]
    share = (model.refit or {}).get("share", {})
    refitted = [f"{name[i]} {100 * s:.0f}%" for i, s in share.items() if s > 0 and i in old_ids]
    if refitted:
        parts.append("refits " + ", ".join(refitted) + " (share of its weight from the corrective demos)")
    return "; ".join(parts) or "no change"


def identical_fsas(models: list[Model]) -> list[list[str]]:
    """Groups (2 or more) of models whose FSAs have the same node ids, edges and start nodes."""
    groups: dict[tuple, list[str]] = {}
    for m in models:
        key = (tuple(sorted(nd.id for nd in m.nodes)), tuple(sorted(map(tuple, m.edges))), tuple(sorted(m.start)))
        groups.setdefault(key, []).append(m.name)
    return [g for g in groups.values() if len(g) > 1]


def report(table: Table, criterion: str, models: list[Model] | None = None) -> dict:
    """The object of DESIGN §2 (``loglik`` summed over demos; ``score`` the criterion's value, which under
    ``--penalty refit`` uses k + k_refit; k_refit itself is in scores.csv), plus the decision's diagnostics:
    margin, runner-up, near tie, each model's change in words, groups of identical FSAs, and the steps each
    model's paths extrapolate on (``extrapolated``) with the demos that makes a warning (``extrapolating``)."""
    selected, margin, runner = table.decision(criterion)
    out = {"criterion": criterion, "selected": selected,
           "models": [{"name": m, "k": table.k[m], "loglik": table.total(m), "score": table.score(m, criterion)}
                      for m in table.models],
           "lower_is_better": True, "runner_up": runner, "margin": margin if math.isfinite(margin) else None,
           "near_tie": bool(runner is not None and math.isfinite(margin) and margin < NEAR_TIE)}
    if models:
        base = next((m for m in models if m.name == NO_UPDATE), None)
        out["changes"] = {m.name: describe(m, base) for m in models}
        out["identical_fsas"] = identical_fsas(models)
    if table.extrapolated:
        out["extrapolated"] = table.extrapolated
        flagged = {m: [d for d, _ in table.extrapolating(m)] for m in table.models}
        out["extrapolating"] = {m: ds for m, ds in flagged.items() if ds}
    return out


def extrapolation_lines(table: Table, model: str) -> list[str]:
    """One line per demo on which ``model``'s path extrapolates (:meth:`Table.extrapolating`)."""
    return [f"{model} on {d}: {scoring.extrapolation_words(e, table.steps[d])}; a decision resting on it is "
            "an extrapolation" for d, e in table.extrapolating(model)]


def decision_lines(table: Table, criterion: str, models: list[Model] | None = None) -> list[str]:
    """The decision under ``criterion`` (lower scores are better), what the selected and the runner-up
    changed, near ties and identical FSAs, then what the other criteria would select."""
    rep = report(table, criterion, models)
    out = ["scores: lower is better (inf: the model cannot explain a demo)"]
    for crit in [criterion] + [c for c in CRITERIA if c != criterion]:
        sel, margin, runner = table.decision(crit)
        tail = f" ({crit.upper()} margin {_fmt(margin)} over {runner})" if runner else ""
        mark = "selected" if crit == criterion else f"with {crit.upper()}, would select"
        out.append(f"{mark}: {sel}{tail}")
        if crit == criterion:
            changes = rep.get("changes", {})
            if sel in changes:
                out.append(f"  {sel}: {changes[sel]}")
            if runner in changes:
                out.append(f"  runner-up {runner}: {changes[runner]}")
            if rep["near_tie"]:
                out.append(f"  near tie: margin {_fmt(margin)} < {NEAR_TIE:g} (lower is better; the runner-up is "
                           "not clearly worse)")
            for group in rep.get("identical_fsas", []):
                out.append(f"  identical FSAs: {' = '.join(group)}")
            for m in filter(None, (sel, runner)):
                out += [f"  {line}" for line in extrapolation_lines(table, m)]
    return out


def write_selection(folder: Path, table: Table, models: list[Model], criterion: str) -> None:
    """scores.csv, scores.md, report.json and selected/ (model.yaml, model.dot, svg when Graphviz is there)."""
    from itmcd_cli.io.export import write_views
    from itmcd_cli.io.model_file import write_model

    folder = Path(folder)
    (folder / "scores.csv").write_text(scores_csv(table, criterion))
    others = [c for c in CRITERIA if c != criterion]
    md = markdown(table, criterion) + "".join("\n" + markdown(table, c) for c in others)
    md += "\n" + "\n".join(decision_lines(table, criterion, models)) + "\n"
    (folder / "scores.md").write_text(md)
    (folder / "report.json").write_text(json.dumps(report(table, criterion, models), indent=2) + "\n")
    selected = table.decision(criterion)[0]
    chosen = next(m for m in models if m.name == selected)
    sel = folder / "selected"
    sel.mkdir()
    write_model(sel / "model.yaml", chosen)
    write_views(sel, chosen, ["dot", "svg"])
