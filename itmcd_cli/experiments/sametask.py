"""Same task, another operator vs. a genuinely new sub-task: does ``correct`` + ``select`` grow the FSA?

On the pushing domain (:mod:`itmcd_cli.sim.reach`, ``itmcd sim push``), for each case (one seed):

1. ``init``: ``n_init`` demos of the base task (reach -> push -> retract) by one operator (the base
   operator cycles alice, bob, carol with the seed) -> the initial model by ``init --method user`` with
   the task spec :func:`task_spec` (the model ``correct`` starts from), and, for reference, the node count
   ``init --method gmm --components auto`` gives on the same demos;
2. ``same``: ``correct`` + ``select`` with ``n_corr`` demos of the *same task* by the *next* operator (other
   pace, path curvature, stand-off, pauses, tremor; identical physics). Nothing new is needed: the
   desired outcome is no new node;
3. ``new``: ``correct`` + ``select`` with ``n_corr`` demos of ``<base operator>-press`` (a button press
   between push and retract, a sub-task no primitive of the base task explains): the desired outcome is
   at least one new node.

For each correction the summary records the selected candidate, the nodes (and edges) it added to the
initial FSA, and its margin. Every stage is a call of :mod:`itmcd_cli.api` with its defaults (the
``recommended`` preset: no ``--hyper``, no ``--criterion``), so the numbers are what a user gets.

Run: ``python -m itmcd_cli.experiments.sametask --seeds 0 1 2 3 4 5 6 7 8 9 --out results --jobs 2``
(``make reproduce-sametask``) -> ``OUT/sametask.json`` and ``OUT/sametask.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

from itmcd_cli import api

OPERATORS = ("alice", "bob", "carol")
N_INIT = 4        # demos of the base task the initial model is built from
N_CORR = 2        # corrective demos per correction
MAX_NEW = 2       # K of `correct`
KINDS = ("same", "new")


def task_spec(subtask: str | None = None) -> dict:
    """reach -> push -> retract (with ``subtask``, e.g. ``press``, between push and retract)."""
    names = ["reach", "push", *([subtask] if subtask else []), "retract"]
    return {"format": "itmcd.task/1", "steps": [{"name": n, "labels": [n]} for n in names],
            "edges": [[a, b] for a, b in zip(names[:-1], names[1:], strict=True)], "start": ["reach"]}


def operators_of(seed: int) -> tuple[str, str]:
    """The base operator and the other operator of case ``seed``."""
    return OPERATORS[seed % len(OPERATORS)], OPERATORS[(seed + 1) % len(OPERATORS)]


def _structure(model) -> dict:
    name = {nd.id: nd.name for nd in model.nodes}
    return {"nodes": sorted(name.values()), "edges": sorted(f"{name[a]}->{name[b]}" for a, b in model.edges),
            "start": sorted(name[s] for s in model.start)}


def _sim(work: Path, scenario: str, n: int, seed: int, tag: str) -> Path:
    rec = api.simulate("push", scenario, n=n, seed=seed, out=work / "rec" / tag, force=True)
    return api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=work / "demos" / tag,
                      force=True).out


def run_case(seed: int, work: Path, *, n_init: int = N_INIT, n_corr: int = N_CORR, max_new: int = MAX_NEW,
             jobs: int = 2, kinds=KINDS, gmm: bool = True, hyper: dict | None = None) -> dict:
    """One case (see the module docstring); intermediate files under ``work``; returns its record. ``hyper``:
    hyper-parameters on top of the defaults (development comparisons only)."""
    t0 = time.perf_counter()
    base_op, other_op = operators_of(seed)
    spec = work / "task.yaml"
    spec.parent.mkdir(parents=True, exist_ok=True)
    spec.write_text(yaml.safe_dump(task_spec(), sort_keys=False))
    init_demos = _sim(work, base_op, n_init, 1000 * seed + 1, "init")
    model = api.init(init_demos, out=work / "model_user", method="user", task=spec, name="initial", seed=seed,
                     force=True, hyper=hyper)
    base = _structure(model.model)
    record: dict = {"seed": seed, "base_operator": base_op, "other_operator": other_op, "n_init": n_init,
                    "n_corr": n_corr, "max_new": max_new, "init_user": {"nodes": len(base["nodes"]), "fsa": base}}
    if gmm:
        g = api.init(init_demos, out=work / "model_gmm", method="gmm", name="gmm", seed=seed, force=True, hyper=hyper)
        record["init_gmm"] = {"components": g.summary["components"], "nodes": g.summary["nodes"],
                              "warnings": list(g.warnings)}
    scenarios = {"same": other_op, "new": f"{base_op}-press"}
    for k, kind in enumerate(kinds):
        corr = _sim(work, scenarios[kind], n_corr, 1000 * seed + 2 + k, kind)
        cands = api.correct(model.path, prior=init_demos, corrective=corr, out=work / f"cands_{kind}",
                            max_new=max_new, jobs=jobs, seed=seed, force=True)
        sel = api.select(corr, out=work / f"select_{kind}", candidates=cands.out, force=True)
        chosen = _structure(sel.model)
        names = {nd.id: nd.name for nd in sel.model.nodes}
        entry = next((c for c in cands.candidates if c["name"] == sel.selected), None)
        seqs = {d: [names.get(int(q), str(q)) for q in seq]
                for d, seq in ((entry or {}).get("corrective_sequences") or {}).items()}
        record[kind] = {
            "scenario": scenarios[kind],
            "selected": sel.selected,
            "runner_up": sel.runner_up,
            "margin": None if sel.margin != sel.margin or sel.margin == float("inf") else round(sel.margin, 2),
            "criterion": sel.criterion,
            "nodes_added": len(set(chosen["nodes"]) - set(base["nodes"])),
            "edges_added": len(set(chosen["edges"]) - set(base["edges"])),
            "fsa": chosen,
            "sequences": seqs,
            "heldout_flagged": cands.heldout_flagged,
        }
    record["seconds"] = round(time.perf_counter() - t0, 1)
    return record


def summarise(cases: list[dict]) -> dict:
    """Counts over the cases: how often each kind grew the FSA (>= 1 node added), and the winners."""
    out: dict = {"cases": len(cases)}
    for kind in KINDS:
        rs = [c[kind] for c in cases if kind in c]
        if not rs:
            continue
        winners: dict[str, int] = {}
        for r in rs:
            winners[r["selected"]] = winners.get(r["selected"], 0) + 1
        out[kind] = {"grew": sum(r["nodes_added"] >= 1 for r in rs), "of": len(rs),
                     "nodes_added": [r["nodes_added"] for r in rs], "selected": dict(sorted(winners.items()))}
    gm = [c["init_gmm"]["nodes"] for c in cases if "init_gmm" in c]
    if gm:
        out["init_gmm_nodes"] = gm
        out["init_gmm_components"] = [c["init_gmm"]["components"] for c in cases if "init_gmm" in c]
    return out


def markdown(cases: list[dict], summary: dict) -> str:
    lines = ["# same task by another operator vs. a new sub-task (pushing domain)", "",
             "| seed | base | gmm nodes (components) | same: operator | selected | nodes added | "
             "new: scenario | selected | nodes added |", "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        g = c.get("init_gmm")
        cells = [str(c["seed"]), c["base_operator"], f"{g['nodes']} ({g['components']})" if g else "-"]
        for kind in KINDS:
            r = c.get(kind)
            cells += [r["scenario"], r["selected"], str(r["nodes_added"])] if r else ["-", "-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for kind, what in (("same", "same task, other operator"), ("new", "new sub-task (press)")):
        if kind in summary:
            s = summary[kind]
            lines.append(f"- {what}: the FSA grew in {s['grew']} of {s['of']} cases; selected {s['selected']}")
    return "\n".join(lines) + "\n"


def run(seeds, out: Path, work: Path, **kw) -> dict:
    cases = []
    for seed in seeds:
        rec = run_case(seed, work / f"seed{seed}", **kw)
        cases.append(rec)
        print(json.dumps({k: rec[k] for k in ("seed", "base_operator") if k in rec}
                         | {k: (rec[k]["selected"], rec[k]["nodes_added"]) for k in KINDS if k in rec}), flush=True)
    summary = summarise(cases)
    doc = {"format": "itmcd.sametask/1", "settings": {k: v for k, v in kw.items()}, "seeds": list(seeds),
           "summary": summary, "cases": cases}
    out.mkdir(parents=True, exist_ok=True)
    (out / "sametask.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "sametask.md").write_text(markdown(cases, summary))
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--work", type=Path, default=Path("out/sametask"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--n-init", type=int, default=N_INIT)
    ap.add_argument("--n-corr", type=int, default=N_CORR)
    ap.add_argument("--max-new", type=int, default=MAX_NEW)
    ap.add_argument("--no-gmm", action="store_true", help="skip the init --method gmm reference")
    ap.add_argument("--hyper", action="append", default=[], help="hyper-parameters on top of the defaults (KEY=VALUE "
                    "or JSON, repeatable; development comparisons)")
    a = ap.parse_args(argv)
    doc = run(a.seeds, a.out, a.work, n_init=a.n_init, n_corr=a.n_corr, max_new=a.max_new, jobs=a.jobs,
              gmm=not a.no_gmm, hyper=api.parse_hyper(a.hyper) or None)
    print(json.dumps(doc["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
