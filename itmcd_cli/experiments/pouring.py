"""The pouring protocol of the paper (§V-B), on the simulated pouring domain (DESIGN §7).

1. Five closed-lid demos (:func:`itmcd_cli.sim.pour.generate`); each trimmed to start at
   ``reach_pitcher`` (:func:`~itmcd_cli.sim.pour.trim_to_open`) gives the five *initial* (open-lid)
   demos. Both sets are written as ROS 2 MCAP recordings with their mapping; every demo set is made
   from them by ``ingest``.
2. 25 datasets = every choice of 4 of the 5 initial x 4 of the 5 corrective demos; dataset ``iA-cB``
   leaves out initial demo A and corrective demo B.
3. Per dataset, through the public API (:mod:`itmcd_cli.api`, files under ``work/datasets/NAME``):
   ``ingest`` the 4 initial and the 4 corrective recordings, ``init`` (gmm) on the initial demos,
   ``correct`` with the corrective demos (4K+3 candidates), ``select`` scored on the corrective demos.
4. Each result is classified automatically (:func:`classify`), as the paper does:

   - **correct**: the original FSA is kept (its nodes, the edges among them and its start nodes are
     unchanged: nothing was added between old nodes) and the new nodes form one chain without loops
     from START into it: START -> n1 -> ... -> nk -> o, every new node with exactly one parent and one
     child, o an original node (or nk -> each of several original nodes that are all the original's
     start nodes), no edge from an original node to a new one;
   - **partial**: not correct, but merging all corrective sequences except one into the original FSA
     (:func:`itmcd_cli.model.fsa.merge`, new nodes no sequence uses dropped) gives a correct FSA;
   - **incorrect**: otherwise (loops from primitive confusion or repetition, or no new node at all).

   The sequences are the selected candidate's collapsed corrective Viterbi sequences (under the
   candidate's T), the ones its FSA update merged.

Nothing depends on which dataset is which: every dataset runs the same code with the same options.
Options that change the method are ``hyper`` keys (:data:`itmcd_cli.model.starhmm.DEFAULT_HYPER`) and the
fields of :class:`Options` (init: ``components``, ``min_duration``, ``structure``, ``unrolled``;
select: ``criterion``, ``penalty``). Protocol settings used by ``make reproduce-pouring``: K = 2 new
nodes at most (4K+3 = 11 candidates), EM tolerance 1e-4 nats per step (the 10-minute budget), seed 0;
the method: hyper ``min_phase`` 1.0, ``anomaly_margin`` 50, ``ridge`` 0.01, ``--penalty refit``,
``--criterion mixed`` (README, "Results: pouring"; ``make reproduce-pouring-faithful`` runs the paper's
method).

Every dataset's record also holds, as diagnostics never used to decide anything, the class each
candidate would have had (``candidate_classes``) and what each selection rule (criterion x penalty)
would have chosen from the same candidates (``selection_rules``; counted in the summary's ``by_rule``).
"""

from __future__ import annotations

import itertools
import json
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from itmcd_cli import api
from itmcd_cli.api import Model, fsa

CORRECT, PARTIAL, INCORRECT = "correct", "partial", "incorrect"
CLASSES = (CORRECT, PARTIAL, INCORRECT)


# ---------------------------------------------------------------- classifying a result (pure functions)


@dataclass(frozen=True)
class Graph:
    """An FSA's structure: node ids, edges (a, b), start node ids."""

    nodes: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    start: tuple[int, ...]

    @staticmethod
    def of(model: Model) -> Graph:
        return Graph(tuple(nd.id for nd in model.nodes), tuple(map(tuple, model.edges)), tuple(model.start))

    @staticmethod
    def make(nodes, edges, start) -> Graph:
        return Graph(tuple(sorted(int(n) for n in nodes)), tuple(sorted((int(a), int(b)) for a, b in edges if a != b)),
                     tuple(sorted(int(s) for s in start)))


def is_correct(original: Graph, updated: Graph) -> bool:
    """The original FSA kept, and one loop-free chain of new nodes leading from START into it.

    The chain's last node leads into one original node, or into several that are all the original's start
    nodes: an original FSA entered at either of two start nodes is entered the same way after the chain
    (the paper's "chain of new primitives" at "the beginning of the chain"; docs/results.md, round 12)."""
    old = set(original.nodes)
    if not old <= set(updated.nodes):
        return False
    new = set(updated.nodes) - old
    if not new:
        return False
    edges = {(a, b) for a, b in updated.edges if a != b}
    if {(a, b) for a, b in edges if a in old and b in old} != {(a, b) for a, b in original.edges if a != b}:
        return False
    if {s for s in updated.start if s in old} != set(original.start):
        return False
    if any(a in old and b in new for a, b in edges):
        return False
    new_starts = [s for s in updated.start if s in new]
    if len(new_starts) != 1:
        return False
    succ: dict[int, list[int]] = {}
    pred: dict[int, list[int]] = {}
    for a, b in edges:
        succ.setdefault(a, []).append(b)
        pred.setdefault(b, []).append(a)
    # walk the chain from START
    node, seen = new_starts[0], set()
    while node in new:
        if node in seen:
            return False
        seen.add(node)
        parents = pred.get(node, [])
        if (node == new_starts[0] and parents) or (node != new_starts[0] and len(parents) != 1):
            return False
        nxt = succ.get(node, [])
        if len(nxt) > 1 and set(nxt) <= set(original.start):
            return seen == new  # the chain's end enters the original at its start nodes
        if len(nxt) != 1:
            return False
        node = nxt[0]
    return seen == new and node in old


def merged(original: Graph, sequences) -> Graph:
    """The original FSA with ``sequences`` (collapsed node-id sequences) merged in (paper §IV-C)."""
    nodes, edges, start = fsa.merge(original.nodes, original.edges, original.start, sequences)
    return Graph.make(nodes, edges, start)


def classify(original: Graph, updated: Graph, sequences) -> tuple[str, int | None]:
    """(class, index of the sequence whose removal makes it correct, for a partial result)."""
    if is_correct(original, updated):
        return CORRECT, None
    seqs = [list(s) for s in sequences]
    if len(seqs) > 1:
        for k in range(len(seqs)):
            if is_correct(original, merged(original, seqs[:k] + seqs[k + 1:])):
                return PARTIAL, k
    return INCORRECT, None


# ---------------------------------------------------------------- demos


@dataclass(frozen=True)
class Recordings:
    """The simulated recordings of one demo set: ``initial[i]`` is ``corrective[i]`` trimmed (MCAP paths)."""

    initial: tuple[Path, ...]
    corrective: tuple[Path, ...]
    mapping: Path


def make_demo_sets(work: Path, *, n: int = 5, seed: int = 0, max_samples: int | None = None) -> Recordings:
    """Simulate ``n`` closed-lid demos, trim them, write both as MCAP recordings under ``work/recordings``.

    ``max_samples`` (tests only) keeps the last ``max_samples`` samples of each closed-lid demo's
    open-lid part (the trimmed demo) and as many lid-removal samples before it: shorter demos.
    """
    from itmcd_cli.sim import pour
    from itmcd_cli.sim.recording import write_dataset

    work = Path(work)
    closed = pour.generate("closed", n, seed)
    if max_samples is not None:
        closed = [_shorten(ep, max_samples) for ep in closed]
    trimmed = [pour.trim_to_open(ep) for ep in closed]
    files = {}
    for kind, eps in (("corrective", closed), ("initial", trimmed)):
        rec = work / "recordings" / kind
        if not (rec / "episodes.yaml").exists():
            write_dataset(rec, eps, domain="pour", fmt="mcap")
        files[kind] = tuple(sorted(rec.glob("*.mcap")))
    return Recordings(files["initial"], files["corrective"], work / "recordings" / "initial" / "mapping.yaml")


def _shorten(ep, max_samples: int):
    """The closed-lid episode with at most ``max_samples`` samples on each side of ``reach_pitcher``."""
    r = int(ep.meta["reach_pitcher_index"])
    a = max(0, r - max_samples)
    b = min(len(ep), r + max_samples)
    starts = {k: v - a for k, v in ep.meta["step_starts"].items() if a <= v < b}
    return ep.segment(a, b, reach_pitcher_index=r - a, pour_index=max(0, int(ep.meta["pour_index"]) - a),
                      step_starts=starts)


def demo_set(recs: Recordings, kind: str, keep: list[int], out: Path) -> Path:
    """``ingest`` the ``kind`` (initial | corrective) recordings with indices ``keep`` into ``out``."""
    files = getattr(recs, kind)
    return api.ingest([files[i] for i in keep], mapping=recs.mapping, out=out, force=True).out


def datasets(n: int = 5, size: int = 4) -> list[tuple[str, list[int], list[int]]]:
    """(name, initial indices, corrective indices) of every size-of-n x size-of-n choice (25 for 4 of 5)."""
    combos = list(itertools.combinations(range(n), size))
    out = []
    for ini in combos:
        for cor in combos:
            li = "".join(str(i) for i in range(n) if i not in ini) or "none"
            lc = "".join(str(i) for i in range(n) if i not in cor) or "none"
            out.append((f"i{li}-c{lc}", list(ini), list(cor)))
    return out


# ---------------------------------------------------------------- one dataset


@dataclass
class Options:
    """Everything that defines the method of a run (the same for every dataset): a preset (None: the
    default, recommended) and what is set on top of it."""

    max_new: int = 3
    components: int | str = "auto"
    min_duration: float | None = None
    criterion: str | None = None   # None: the preset's
    seed: int = 0
    hyper: dict = field(default_factory=dict)
    penalty: str | None = None     # select: eq. 12's k ("paper") or + refitted parameters ("refit")
    structure: str = "all"      # init_gmm: "all" transitions in EM (paper) or "forward" (left to right)
    unrolled: bool = False      # init_gmm: each occurrence of a component in a demo its own segment type
    preset: str | None = None

    def resolved(self) -> Options:
        """The same options with the preset spelled out (full hyper-parameters, criterion, penalty)."""
        conf = api.get_preset(self.preset)
        return replace(self, preset=self.preset or api.DEFAULT_PRESET, hyper={**conf.hyper, **self.hyper},
                       criterion=self.criterion or conf.criterion, penalty=self.penalty or conf.penalty)

    def to_json(self) -> dict:
        return {"preset": self.preset, "max_new": self.max_new, "components": self.components,
                "min_duration": self.min_duration, "criterion": self.criterion, "seed": self.seed,
                "hyper": dict(self.hyper), "penalty": self.penalty, "structure": self.structure,
                "unrolled": self.unrolled}


def run_dataset(name: str, recs: Recordings, ini: list[int], cor: list[int], work: Path, opts: Options) -> dict:
    """Ingest, GMM init, correct, select and classify one dataset (files under ``work/datasets/NAME``).
    Returns the per-dataset record (with the initial and selected models)."""
    from threadpoolctl import threadpool_limits

    t0 = time.perf_counter()
    opts = opts.resolved()
    d = Path(work) / "datasets" / name
    with warnings.catch_warnings(), threadpool_limits(1):
        warnings.simplefilter("ignore")
        initial = demo_set(recs, "initial", ini, d / "initial")
        corrective = demo_set(recs, "corrective", cor, d / "corrective")
        init = api.init(initial, out=d / "model", method="gmm", name="initial", seed=opts.seed,
                        components=opts.components, min_duration=opts.min_duration, hyper=opts.hyper,
                        structure=opts.structure, unrolled=opts.unrolled, force=True)
        t_init = time.perf_counter() - t0
        cands = api.correct(init.path, prior=initial, corrective=corrective, out=d / "candidates",
                            max_new=opts.max_new, jobs=1, seed=opts.seed, force=True)
        sel = api.select(corrective, out=d / "select", candidates=cands.out, criterion=opts.criterion,
                         penalty=opts.penalty, force=True)
    base, table, tables = init.model, sel.table, sel.tables
    chosen, margin, runner = sel.selected, sel.margin, sel.runner_up
    entry = {e["name"]: e for e in cands.candidates}
    chosen_model = sel.model
    seqs = [] if chosen == api.NO_UPDATE else list(entry[chosen]["corrective_sequences"].values())
    cls, left_out = classify(Graph.of(base), Graph.of(chosen_model), seqs)
    scored = api.score(chosen_model, sel_demos := api.read_demoset(corrective))
    fsa_paths = {s.id: ([int(x) for x in fsa.collapse(s.path)] if s.path and s.path[0] >= 0 else [])
                 for s in scored.demos}
    # diagnostic only (never used to select): the class every candidate would have had
    per_candidate = {m.name: classify(Graph.of(base), Graph.of(m),
                                      list(entry[m.name]["corrective_sequences"].values()))[0]
                     for m in sel.models if m.name != api.NO_UPDATE}
    per_candidate[api.NO_UPDATE] = INCORRECT
    # diagnostic: what every selection rule would have chosen from the same candidates
    rules = {f"{crit}/{pen}": (tables[pen].decision(crit)[0]) for crit in api.CRITERIA for pen in tables}
    rules = {k: {"selected": v, "class": per_candidate[v]} for k, v in rules.items()}
    return {
        "dataset": name,
        "initial": [f.stem for f in (recs.initial[i] for i in ini)],
        "corrective": [dm.id for dm in sel_demos.demos],
        "class": cls,
        "partial_left_out": None if left_out is None else sel_demos.demos[left_out].id,
        "selected": chosen,
        "margin": None if not np.isfinite(margin) else float(margin),
        "runner_up": runner,
        "initial_fsa": _graph_json(base),
        "selected_fsa": _graph_json(chosen_model),
        "merge_sequences": dict(zip([dm.id for dm in sel_demos.demos], seqs, strict=False)),
        "fsa_viterbi_sequences": fsa_paths,
        "scores": {m: {"k": table.k[m], "loglik": table.total(m), "score": table.score(m, opts.criterion)}
                   for m in table.models},
        "candidate_classes": per_candidate,
        "selection_rules": rules,
        "init": {k: init.summary[k] for k in ("components", "nodes", "iterations", "converged")},
        "em_drops": em_drops(entry),
        "runtime_s": {"init": round(t_init, 2), "total": round(time.perf_counter() - t0, 2)},
        "_models": (base, chosen_model),
    }


def em_drops(entries: dict[str, dict]) -> dict[str, float]:
    """Per candidate whose EM objective ever dropped (beyond EM's own warning tolerance): the largest drop
    (nats). Warnings are silenced inside a protocol run, so this is where a drop would show."""
    out = {}
    for name, e in entries.items():
        h = e["em"]["objective_trace"]
        worst = max((api.objective_drop(a, b) for a, b in zip(h[:-1], h[1:], strict=True)), default=0.0)
        if worst:
            out[name] = worst
    return out


def _graph_json(model: Model) -> dict:
    return {"nodes": [{"id": nd.id, "name": nd.name} for nd in model.nodes], "edges": [list(e) for e in model.edges],
            "start": list(model.start)}


# ---------------------------------------------------------------- held-out likelihood of the initial model


def heldout(recs: Recordings, hyper: dict, work: Path, *, seed: int = 0, components: int | str = "auto",
            keep: list[int] | None = None) -> dict:
    """Leave-one-demo-out over the initial demos only (those of ``keep``, default all): for each demo,
    ``init`` (gmm; ``hyper`` on top of the default preset) on the others, then the Viterbi log-likelihood
    per step (nats) of the training demos and of the left-out one under the initial FSA. A way to choose
    hyper-parameters from the initial demos alone (the corrective demos and the classes play no part).
    Returns means and per-split values."""
    keep = list(range(len(recs.initial))) if keep is None else list(keep)
    tag = json.dumps(hyper, sort_keys=True).replace(" ", "")
    train, test, nodes = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for out in keep:
            rest = [i for i in keep if i != out]
            d = Path(work) / "heldout" / tag / f"without{out}"
            fit = demo_set(recs, "initial", rest, d / "train")
            left = demo_set(recs, "initial", [out], d / "test")
            res = api.init(fit, out=d / "model", method="gmm", name="initial", seed=seed, components=components,
                           hyper=hyper, force=True)
            train.append(_viterbi_per_step(api.score(res.model, fit)))
            test.append(_viterbi_per_step(api.score(res.model, left)))
            nodes.append(res.summary["nodes"])
    return {"hyper": dict(hyper), "train": float(np.mean(train)), "heldout": float(np.mean(test)),
            "per_split": {"train": train, "heldout": test, "nodes": nodes}}


def _viterbi_per_step(scored) -> float:
    """Viterbi log-likelihood of the scored demos under the model's FSA, per step (nats)."""
    return sum(s.viterbi_loglik for s in scored.demos) / sum(len(s.path) for s in scored.demos)


# ---------------------------------------------------------------- the whole protocol


def run(recs: Recordings, opts: Options, work: Path, *, jobs: int = 2,
        only: list[str] | None = None, progress=None) -> list[dict]:
    """Every dataset (or those named in ``only``), in parallel over datasets with joblib; results in
    dataset order. ``progress(record)`` is called as each dataset finishes."""
    import joblib

    opts = opts.resolved()
    n = len(recs.initial)
    todo = [(nm, ini, cor) for nm, ini, cor in datasets(n, n - 1) if only is None or nm in only]
    tasks = [joblib.delayed(run_dataset)(nm, recs, ini, cor, work, opts) for nm, ini, cor in todo]
    if jobs == 1:
        gen = (t[0](*t[1], **t[2]) for t in tasks)
    else:
        gen = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered")(tasks)
    done = {}
    for rec in gen:
        done[rec["dataset"]] = rec
        if progress is not None:
            progress(rec)
    return [done[nm] for nm, _, _ in todo]


def _line(r: dict) -> str:
    return (f"{r['dataset']:<8} {r['class']:<9} selected {r['selected']:<16} nodes {len(r['selected_fsa']['nodes'])}"
            f" (initial {len(r['initial_fsa']['nodes'])})  {r['runtime_s']['total']:.1f}s")


def counts(records: list[dict]) -> dict[str, int]:
    return {c: sum(r["class"] == c for r in records) for c in CLASSES}


def by_rule(records: list[dict]) -> dict[str, dict[str, int]]:
    """Per selection rule ("criterion/penalty"), the classes of what it would have selected."""
    rules = records[0]["selection_rules"] if records else {}
    return {rule: {c: sum(r["selection_rules"][rule]["class"] == c for r in records) for c in CLASSES}
            for rule in rules}


def write_results(out: Path, records: list[dict], opts: Options, *, runtime_s: float, label: str = "pouring") -> dict:
    """``out/<label>/<dataset>/`` (selected FSA dot/svg + model.yaml, sequences.json, class) and ``out/<label>.json``;
    ``out/<label>/correct.svg`` and ``incorrect.svg`` (first dataset of each class, for the README)."""
    import shutil

    out = Path(out)
    folder = out / label
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    per = []
    for r in records:
        base, chosen = r["_models"]
        d = folder / r["dataset"]
        d.mkdir()
        api.write_model(d / "selected.yaml", chosen)
        api.write_views(d, chosen, ["dot", "svg"], stem="selected")
        api.write_views(d, base, ["dot", "svg"], stem="initial")
        rec = {k: v for k, v in r.items() if k != "_models"}
        (d / "sequences.json").write_text(json.dumps({"merge_sequences": rec["merge_sequences"],
                                                      "fsa_viterbi_sequences": rec["fsa_viterbi_sequences"]},
                                                     indent=1) + "\n")
        (d / "class").write_text(rec["class"] + "\n")
        per.append(rec)
    for cls in (CORRECT, INCORRECT):
        first = next((r for r in records if r["class"] == cls), None)
        if first is not None:
            src = folder / first["dataset"] / "selected.svg"
            if src.exists():
                shutil.copy(src, folder / f"{cls}.svg")
    doc = {"datasets": len(records), **counts(records), "paper": {"correct": 4, "partial": 9, "incorrect": 12},
           "by_rule": by_rule(records), "options": opts.resolved().to_json(), "runtime_s": round(runtime_s, 1),
           "per_dataset": per}
    (out / f"{label}.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m itmcd_cli.experiments.pouring", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("results"))
    p.add_argument("--work", type=Path, default=Path("out/pouring"), help="recordings and ingested demo sets")
    p.add_argument("--label", default="pouring", help="results go to OUT/LABEL/ and OUT/LABEL.json")
    p.add_argument("--jobs", "-j", type=int, default=2)
    p.add_argument("--seed", type=int, default=0, help="seed of the method (init, correct)")
    p.add_argument("--data-seed", type=int, default=0, help="seed of the simulated demos")
    p.add_argument("--max-new", type=int, default=3)
    p.add_argument("--components", default="auto")
    p.add_argument("--min-duration", type=float, default=None)
    p.add_argument("--preset", choices=list(api.PRESETS), default=None, help="default: recommended")
    p.add_argument("--criterion", choices=api.CRITERIA, default=None, help="default: the preset's")
    p.add_argument("--penalty", choices=api.PENALTIES, default=None,
                   help="select: k of eq. 12 (paper) or + parameters refitted on the corrective demos (refit); "
                        "default: the preset's")
    p.add_argument("--hyper", action="append", default=[], metavar="KEY=VALUE|JSON",
                   help="hyper-parameters on top of the preset's (KEY=VALUE or a JSON object, repeatable), e.g. "
                        "--hyper cov_floor=0.05")
    p.add_argument("--structure", choices=("all", "forward"), default="all",
                   help="transitions EM may use in the GMM init: all (paper) or forward (left to right)")
    p.add_argument("--unrolled", action="store_true", help="GMM init: one segment type per occurrence in a demo")
    p.add_argument("--only", action="append", default=None, help="run only this dataset (repeatable)")
    p.add_argument("--heldout", action="append", default=None, metavar="JSON",
                   help="instead of the protocol: leave-one-demo-out log-likelihood of the initial model for "
                        "these hyper-parameters (repeatable) -> OUT/LABEL-heldout.md")
    a = p.parse_args(argv)
    hyper = api.parse_hyper(a.hyper)
    components = a.components if a.components == "auto" else int(a.components)
    opts = Options(a.max_new, components, a.min_duration, a.criterion, a.seed, hyper,
                   a.penalty, a.structure, a.unrolled, a.preset).resolved()
    t0 = time.perf_counter()
    recs = make_demo_sets(a.work, seed=a.data_seed)
    if a.heldout:
        rows = [heldout(recs, {**opts.hyper, **api.parse_hyper(h)}, a.work, seed=a.seed, components=opts.components)
                for h in a.heldout]
        lines = ["| hyper-parameters | train (nats/step) | held-out (nats/step) | gap | nodes |",
                 "|---|---|---|---|---|"]
        lines += [f"| `{json.dumps(r['hyper'])}` | {r['train']:.3f} | {r['heldout']:.3f} | "
                  f"{r['train'] - r['heldout']:.3f} | {r['per_split']['nodes']} |" for r in rows]
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / f"{a.label}-heldout.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        return 0
    records = run(recs, opts, a.work, jobs=a.jobs, only=a.only, progress=lambda r: print(_line(r), flush=True))
    doc = write_results(a.out, records, opts, runtime_s=time.perf_counter() - t0, label=a.label)
    print(f"pouring: {doc['correct']} correct / {doc['partial']} partial / {doc['incorrect']} incorrect of "
          f"{doc['datasets']} (paper: 4 / 9 / 12) in {doc['runtime_s']:.0f} s -> {a.out / (a.label + '.json')}")
    print("the same candidates selected by every rule (criterion/penalty; diagnostic): " + ", ".join(
        f"{rule} {c[CORRECT]}/{c[PARTIAL]}/{c[INCORRECT]}" for rule, c in doc["by_rule"].items()))
    drops = {r["dataset"]: r["em_drops"] for r in doc["per_dataset"] if r.get("em_drops")}
    print(f"EM objective drops: {json.dumps(drops) if drops else 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
