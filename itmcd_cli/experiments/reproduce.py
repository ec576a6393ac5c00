"""The paper's model-selection experiments (§V-A, Fig. 5 and 6) through the real pipeline.

Every stage is a call of the public API (:mod:`itmcd_cli.api`), the functions behind the ``itmcd``
commands: ``simulate`` writes ROS 2 MCAP recordings, ``ingest`` makes demo sets, ``init`` (user-defined)
builds the models, ``correct`` and ``select`` do the rest, ``export`` draws the FSAs. Everything is
derived from one seed; one configuration (the default preset, or ``--preset``/``--hyper``, the same
for every experiment and seed) is passed to every ``init`` and ``select``.

Run: ``python -m itmcd_cli.experiments.reproduce --seed 0 --out results`` (``make reproduce-selection``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import yaml

from itmcd_cli import api

COLOURS = ("red", "green", "blue")
POOL = 4          # demos per scenario in a training pool
MAX_NEW = 2       # K of `correct`


def task_spec(sorts: list[str], held: tuple[str, ...] = ()) -> dict:
    """grasp -> sort_<c> -> return for each colour in ``sorts``; START -> sort_<c> -> return for ``held``."""
    steps = [{"name": "grasp", "labels": ["grasp"]}]
    steps += [{"name": f"sort_{c}", "labels": [f"sort_{c}"]} for c in [*sorts, *held]]
    steps.append({"name": "return", "labels": ["return"]})
    edges = [["grasp", f"sort_{c}"] for c in sorts] + [[f"sort_{c}", "return"] for c in [*sorts, *held]]
    return {"format": "itmcd.task/1", "steps": steps, "edges": edges, "start": ["grasp", *[f"sort_{c}" for c in held]]}


class Runner:
    """Paths and seeds of one run; recordings and intermediate files go under ``work``."""

    def __init__(self, seed: int, out: Path, work: Path, hyper: dict, criterion: str, refine: bool, penalty: str,
                 pool: int = POOL, max_new: int = MAX_NEW):
        self.seed, self.out, self.work, self.pool, self.max_new = seed, out, work, pool, max_new
        self.hyper, self.criterion, self.refine, self.penalty = hyper, criterion, refine, penalty
        self.counter = 0

    def sim(self, scenario: str, n: int) -> Path:
        """Record ``n`` demos of ``scenario`` with their own seed; returns the recordings folder."""
        self.counter += 1
        folder = self.work / "rec" / f"{scenario}_{self.counter:02d}"
        return api.simulate("blocksort", scenario, n=n, seed=self.seed * 1000 + self.counter, out=folder, force=True)

    def ingest(self, folders: list[Path], name: str) -> Path:
        out = self.work / "demos" / name
        sources = sorted(p for f in folders for p in f.glob("*.mcap"))
        return api.ingest(sources, mapping=folders[0] / "mapping.yaml", out=out, force=True).out

    def init(self, demos: Path, spec: dict, name: str, experiment: str) -> Path:
        task = self.work / "tasks" / experiment / f"{name}.yaml"
        task.parent.mkdir(parents=True, exist_ok=True)
        task.write_text(yaml.safe_dump(spec, sort_keys=False))
        out = self.work / "models" / experiment / name
        return api.init(demos, out=out, method="user", task=task, name=name, seed=self.seed, hyper=self.hyper,
                        refine=self.refine, force=True).path

    def export(self, model: Path, out: Path) -> None:
        """The model's FSA as YAML, dot and svg (when Graphviz is installed) under ``out``."""
        api.export(model, out=out, formats=("yaml", "dot", "svg"), force=True)

    def select(self, demos: Path, out: Path, *, models=(), candidates: Path | None = None) -> dict:
        api.select(demos, out=out, models=models, candidates=candidates, criterion=self.criterion,
                   penalty=self.penalty, force=True)
        return json.loads((out / "report.json").read_text())

    def correct(self, model: Path, prior: Path, corrective: Path, name: str, jobs: int) -> Path:
        out = self.work / "candidates" / name
        return api.correct(model, prior=prior, corrective=corrective, max_new=self.max_new, out=out, jobs=jobs,
                           seed=self.seed, force=True).out


def _view(base, model) -> dict:
    """Structure view of ``model`` with ``changed``: whether its node parameters differ from ``base``'s."""
    return {**_structure(model), "changed": api.model_to_dict(base)["nodes"] != api.model_to_dict(model)["nodes"]}


def _base_and_selected(sel_dir: Path, base_model: Path, cands: Path, classify) -> tuple[dict, dict, dict]:
    """Structure views of the base and the selected model, and the outcome label of every candidate."""
    base = api.read_model(base_model)
    chosen = api.read_model(sel_dir / "selected" / "model.yaml")
    b = _structure(base)
    labels = {m.name: classify(b, _view(base, m)) for m in api.read_candidates(cands)}
    return b, _view(base, chosen), labels


def _structure(model) -> dict:
    name = {nd.id: nd.name for nd in model.nodes}
    return {"nodes": sorted(name.values()), "edges": sorted(f"{name[a]}->{name[b]}" for a, b in model.edges),
            "start": sorted(name[s] for s in model.start)}


def _added(base: dict, chosen: dict) -> tuple[set, set]:
    starts = {f"START->{s}" for s in set(chosen["start"]) - set(base["start"])}
    return set(chosen["nodes"]) - set(base["nodes"]), (set(chosen["edges"]) - set(base["edges"])) | starts


def classify_modification(base: dict, chosen: dict, base_label: str) -> str:
    """From the selected FSA, not its name: ``L/R`` a node was added; ``LR`` the existing nodes were
    modified (widened) without a new node; the base label (``L`` or ``R``) nothing changed."""
    new_nodes, _ = _added(base, chosen)
    if new_nodes:
        return "L/R"
    return "LR" if chosen["changed"] or _added(base, chosen)[1] else base_label


def classify_edge(base: dict, chosen: dict) -> str:
    """From the selected FSA: ``R/B`` a node was added; ``RB`` the edge grasp -> sort_blue was added
    (no node); ``RB*`` no structural update; ``other`` any other structural change."""
    new_nodes, new_edges = _added(base, chosen)
    if new_nodes:
        return "R/B"
    if "grasp->sort_blue" in new_edges:
        return "RB"
    return "RB*" if not new_edges else "other"


def node_addition(r: Runner) -> tuple[dict, list]:
    pool = r.ingest([r.sim(c, r.pool) for c in COLOURS], "pool_rgb")
    models = {}
    for name, cols in (("R", ["red"]), ("RG", ["red", "green"]), ("RGB", ["red", "green", "blue"])):
        models[name] = r.init(pool, task_spec(cols), name, "node_addition")
        r.export(models[name], r.out / "node_addition" / "models" / name)
    decisions, rows = {}, []
    for c in COLOURS:
        demos = r.ingest([r.sim(c, 1)], f"test_{c}")
        out = r.out / "node_addition" / c
        rep = r.select(demos, out, models=list(models.values()))
        decisions[c] = rep["selected"]
        rows.append({"key": c, "report": rep, "dir": out, "demos": demos})
    return decisions, rows


def node_modification(r: Runner, jobs: int) -> tuple[dict, list]:
    decisions, rows = {}, []
    for side, other, key, label in (("left", "right", "left_model_right_demo", "L"),
                                    ("right", "left", "right_model_left_demo", "R")):
        pool = r.ingest([r.sim(f"red-{side}", r.pool)], f"pool_{side}")
        model = r.init(pool, task_spec(["red"]), label, "node_modification")
        r.export(model, r.out / "node_modification" / "models" / label)
        corr = r.ingest([r.sim(f"red-{other}", 1)], f"corr_{other}")
        cands = r.correct(model, pool, corr, f"{label}_{other}", jobs)
        out = r.out / "node_modification" / key
        rep = r.select(corr, out, candidates=cands)
        def classify(b, c, label=label):
            return classify_modification(b, c, label)

        base, chosen, labels = _base_and_selected(out, model, cands, classify)
        decisions[key] = classify(base, chosen)
        rows.append({"key": key, "report": rep, "dir": out, "demos": corr, "base": base, "chosen": chosen,
                     "labels": labels})
    return decisions, rows


def edge_addition(r: Runner, jobs: int) -> tuple[dict, list]:
    pool = r.ingest([r.sim("red", r.pool), r.sim("blue-held", r.pool)], "pool_red_blueheld")
    spec = task_spec(["red"], held=("blue",))
    model = r.init(pool, spec, "RB_held", "edge_addition")
    r.export(model, r.out / "edge_addition" / "models" / "RB_held")
    corr = r.ingest([r.sim("blue", 1)], "corr_blue")
    cands = r.correct(model, pool, corr, "RB_held_blue", jobs)
    out = r.out / "edge_addition" / "blue_from_table"
    rep = r.select(corr, out, candidates=cands)
    base, chosen, labels = _base_and_selected(out, model, cands, classify_edge)
    row = {"key": "blue_from_table", "report": rep, "dir": out, "demos": corr, "base": base, "chosen": chosen,
           "labels": labels}
    return {"blue_from_table": classify_edge(base, chosen)}, [row]


def run_seed(seed: int, out: Path, *, work: Path | None = None, preset: str | None = None, hyper: dict | None = None,
             criterion: str | None = None, penalty: str | None = None, refine: bool = False, jobs: int = 2,
             pictures: bool = True, pool: int = POOL, max_new: int = MAX_NEW) -> dict:
    """All three Fig. 6 experiments for one seed; writes ``out/fig6.json``, ``out/summary_seed<S>.json``,
    the tables (and pictures); returns the summary. The configuration is the ``preset``'s (default:
    recommended) with ``hyper``, ``criterion``, ``penalty`` on top."""
    conf = api.get_preset(preset)
    hyper = {**conf.hyper, **api.parse_hyper(hyper)}
    criterion, penalty = criterion or conf.criterion, penalty or conf.penalty
    work = work or out / "work" / f"seed{seed}"
    for sub in ("node_addition", "node_modification", "edge_addition"):
        shutil.rmtree(out / sub, ignore_errors=True)
    r = Runner(seed, out, work, hyper, criterion, refine, penalty, pool, max_new)
    t0 = time.perf_counter()
    na, na_rows = node_addition(r)
    nm, nm_rows = node_modification(r, jobs)
    ea, ea_rows = edge_addition(r, jobs)
    fig6 = {"node_addition": na, "node_modification": nm, "edge_addition": ea}
    seconds = time.perf_counter() - t0
    summary = {"seed": seed, "pool": pool, "max_new": max_new, "criterion": criterion,
               "penalty": penalty, "hyper": hyper,
               "refine": refine,
               "seconds": round(seconds, 1), "fig6": fig6, "margins": _margins(na_rows, nm_rows, ea_rows),
               "labels": {row["key"]: row["labels"] for row in nm_rows + ea_rows},
               "selected_fsa": {row["key"]: row["chosen"] for row in nm_rows + ea_rows}}
    (out / "fig6.json").write_text(json.dumps(fig6, indent=2) + "\n")
    (out / f"summary_seed{seed}.json").write_text(json.dumps(summary, indent=2) + "\n")
    _write_tables(out, na_rows, nm_rows, ea_rows)
    if pictures:
        for row in na_rows + nm_rows + ea_rows:
            api.plot_selection(row["dir"], demos=row["demos"], title=f"{Path(row['dir']).parent.name}: {row['key']}")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--work", type=Path, default=None, help="intermediate files (default OUT/work/seedS)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--preset", default=None, choices=list(api.PRESETS), help="default: recommended")
    ap.add_argument("--criterion", default=None, choices=api.CRITERIA, help="default: the preset's")
    ap.add_argument("--penalty", default=None, choices=api.PENALTIES, help="default: the preset's")
    ap.add_argument("--hyper", action="append", default=[], help="hyper-parameters on top of the preset's (JSON "
                    "object or KEY=VALUE, repeatable), the same for every init")
    ap.add_argument("--refine", action="store_true", help="EM fine-tuning after user init (default: off)")
    ap.add_argument("--no-pictures", action="store_true")
    ap.add_argument("--pool", type=int, default=POOL, help="demos per scenario in a training pool")
    ap.add_argument("--max-new", type=int, default=MAX_NEW, help="K of correct")
    a = ap.parse_args(argv)
    summary = run_seed(a.seed, a.out, work=a.work, preset=a.preset, hyper=a.hyper, criterion=a.criterion,
                       penalty=a.penalty,
                       refine=a.refine, jobs=a.jobs, pictures=not a.no_pictures, pool=a.pool, max_new=a.max_new)
    print(json.dumps(summary, indent=2))
    return 0


def _margins(na_rows, nm_rows, ea_rows) -> dict:
    """Per decision and criterion: the selected model, its margin to the runner-up (from scores.csv) and whether
    ``select`` flags it as extrapolating (``flagged``, from its report)."""
    out = {}
    for rows in (na_rows, nm_rows, ea_rows):
        for row in rows:
            table = api.read_scores(row["dir"] / "scores.csv")
            flagged = row["report"].get("extrapolating") or {}
            out[row["key"]] = {}
            for crit in api.CRITERIA:
                selected, gap, runner = table.decision(crit)
                out[row["key"]][crit] = {"selected": selected, "runner_up": runner,
                                         "margin": None if runner is None or gap != gap else round(gap, 2),
                                         "flagged": bool(flagged.get(selected))}
    return out


def _write_tables(out: Path, na_rows, nm_rows, ea_rows) -> None:
    """scores.md per experiment: demos as rows and models as columns, as in Fig. 6."""
    for name, rows in (("node_addition", na_rows), ("node_modification", nm_rows), ("edge_addition", ea_rows)):
        parts = [f"# {name.replace('_', ' ')}\n"]
        for row in rows:
            parts.append(f"## {row['key']}\n\n" + (row["dir"] / "scores.md").read_text())
            if "base" in row:
                parts.append(f"base FSA: {yaml.safe_dump(row['base'], default_flow_style=True).strip()}\n\n"
                             f"selected FSA: {yaml.safe_dump(row['chosen'], default_flow_style=True).strip()}\n")
        (out / name / "scores.md").write_text("\n".join(parts))


if __name__ == "__main__":
    sys.exit(main())
