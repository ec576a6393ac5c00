"""ITMCD on real human teleoperation demos (robosuite Lift and TwoArmHandover, ``data/real/``).

Every stage is a call of the public API (:mod:`itmcd_cli.api`) with its defaults (the recommended
preset; nothing else is configured): ``ingest`` the HDF5 demos with the shipped mappings, ``cut`` demo
sets, ``init`` (gmm), ``correct`` (K = 2 new nodes at most: 4K+3 = 11 candidates), ``select``,
``export``, ``score``, ``plot_selection``. The classification rules below (pure functions, tested in
``tests/test_real.py``) were written and committed before the runner was run on the data (the commit
says "pre-registered"); nothing was tuned on the outcome.

Gripper events: a sign change of a gripper action column (robosuite OSC: +1 closes, -1 opens) at step
``i`` (``sign(a[i]) != sign(a[i-1])``; a zero keeps the previous sign). Lift: the column ``gripper``;
handover: ``gripper0`` and ``gripper1``. A phase boundary of a Viterbi path (one node id per step,
``api.score``) is a step ``i`` with ``path[i] != path[i-1]`` (both explained, i.e. >= 0). The
tolerance is ``TOL`` = 10 steps (0.5 s at 20 Hz).

1. **Segmentation** (``segmentation``): ``init`` gmm on all lift demos, and on all handover demos; per
   demo the Viterbi path of its model, the number of phases (runs) and per gripper event the distance in
   steps to the nearest phase boundary. An event is *hit* when that distance is <= TOL. The chance level
   is, per demo, the fraction of its steps within TOL of a boundary (the hit probability of an event
   placed at random); per set, its mean over the events. Verdict per set (:func:`classify_segmentation`):
   ``aligned`` if the hit rate is >= 0.75 and exceeds chance by >= 0.25; ``not_aligned`` if it exceeds
   chance by < 0.10; ``weak`` otherwise. Timelines: one ``select`` of the model on its own demos, drawn by
   ``api.plot_selection``.
2. **Same task, new operator** (``no_growth``): leave one demo out (lift: each of 3; handover: each of
   7), ``init`` gmm on the others, ``correct`` with the left-out demo as the corrective set, ``select``
   on it. A case *grows* when the selected FSA has a node the initial one does not (new node ids).
   Verdict per task (:func:`classify_no_growth`): ``pass`` if at least 2/3 of the cases do not grow,
   ``fail`` otherwise.
3. **A missing sub-task** (``missing_subtask``): each demo cut (``api.cut``) before its first gripper
   event (lift: the first close, i.e. only the reach; handover: the first event of either gripper, which
   is gripper 0 closing on the hammer), ``init`` gmm on all cut demos, ``correct`` with all whole demos at
   once (one corrective set; decided before running, for the time budget), ``select`` on the whole
   demos. Per corrective demo, under the selected model: is there a phase boundary within TOL of the cut
   step, the fraction of the steps after the cut on new nodes and of the steps before it on new nodes.
   A demo is *explained* (:func:`classify_cut_demo`) when a boundary is within TOL of the cut, >= 0.5 of
   its post-cut steps are on new nodes and <= 0.5 of its pre-cut steps are. Verdict per task
   (:func:`classify_missing`): ``no_growth`` (failure) when the selected FSA has no new node; ``success``
   when it has and every corrective demo is explained; ``partial`` otherwise.

Time budget (``make reproduce-real``, < 10 min on 2 cores): the parts named in ``--parts`` run, the
default is every part of lift and the segmentation of handover (``DEFAULT_PARTS``); the handover
parts 2 and 3 need ``--parts all`` (their cost: many EM fits on 2,775 steps of 27 dimensions). A part
not run is recorded as ``not_run`` with its reason.

Run: ``python -m itmcd_cli.experiments.real --out results --work out/real``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np

from itmcd_cli import api

TOL = 10                  # steps (0.5 s at 20 Hz)
MAX_NEW = 2
HIT_MIN, ABOVE_CHANCE, NO_SIGNAL = 0.75, 0.25, 0.10
NO_GROWTH_SHARE = 2 / 3
GRIPPERS = {"lift": ("gripper",), "handover": ("gripper0", "gripper1")}
DATA = Path(__file__).resolve().parents[2] / "data" / "real"    # the shipped demos (a source checkout)
SOURCES = {"lift": (str(DATA / "lift.hdf5"), str(DATA / "lift.mapping.yaml")),
           "handover": (str(DATA / "handover.hdf5"), str(DATA / "handover.mapping.yaml"))}
PARTS = ("lift:segmentation", "lift:no_growth", "lift:missing_subtask",
         "handover:segmentation", "handover:no_growth", "handover:missing_subtask")
DEFAULT_PARTS = ("lift:segmentation", "lift:no_growth", "lift:missing_subtask", "handover:segmentation")
TRACKED_TIMELINES = {"lift": None, "handover": ("handover_demo_0",)}   # copied to results/real/ (None: every demo)


# ---------------------------------------------------------------- classification (pure functions)


def gripper_events(column) -> list[dict]:
    """Sign changes of one gripper action column: ``[{"step": i, "kind": "close"|"open"}]`` (+ closes)."""
    a = np.asarray(column, dtype=float)
    out, prev = [], None
    for i, v in enumerate(a):
        s = int(np.sign(v))
        if s == 0:
            continue
        if prev is not None and s != prev:
            out.append({"step": i, "kind": "close" if s > 0 else "open"})
        prev = s
    return out


def boundaries(path) -> list[int]:
    """Steps ``i`` where the path changes node (both steps explained: ids >= 0)."""
    p = list(path)
    return [i for i in range(1, len(p)) if p[i] >= 0 and p[i - 1] >= 0 and p[i] != p[i - 1]]


def n_phases(path) -> int:
    """Number of runs of equal consecutive node ids (an unexplained -1 run counts as one)."""
    p = list(path)
    return sum(1 for i in range(len(p)) if i == 0 or p[i] != p[i - 1])


def nearest(step: int, bounds) -> int | None:
    """Distance in steps from ``step`` to the nearest boundary (None: no boundary)."""
    return min((abs(step - b) for b in bounds), default=None)


def coverage(bounds, n: int, tol: int = TOL) -> float:
    """Fraction of the ``n`` steps within ``tol`` of a boundary (chance hit rate of a random event)."""
    if n <= 0:
        return 0.0
    near = np.zeros(n, dtype=bool)
    for b in bounds:
        near[max(0, b - tol):min(n, b + tol + 1)] = True
    return float(near.mean())


def classify_segmentation(distances, chances, tol: int = TOL) -> dict:
    """Per set: hit rate of its events (distance <= tol; None = no boundary = miss), chance level (mean of
    ``chances``, one per event), verdict aligned | weak | not_aligned (no events: no_events)."""
    d = list(distances)
    if not d:
        return {"events": 0, "hits": 0, "hit_rate": None, "chance": None, "verdict": "no_events"}
    hits = sum(1 for x in d if x is not None and x <= tol)
    rate, chance = hits / len(d), float(np.mean(chances))
    if rate >= HIT_MIN and rate - chance >= ABOVE_CHANCE:
        verdict = "aligned"
    elif rate - chance < NO_SIGNAL:
        verdict = "not_aligned"
    else:
        verdict = "weak"
    return {"events": len(d), "hits": hits, "hit_rate": rate, "chance": chance, "verdict": verdict}


def new_nodes(base_ids, selected_ids) -> list[int]:
    """Node ids of the selected FSA that the initial one does not have."""
    return sorted(set(int(i) for i in selected_ids) - set(int(i) for i in base_ids))


def classify_no_growth(grew) -> dict:
    """``grew``: one bool per leave-one-out case. pass if >= 2/3 of the cases do not grow."""
    g = list(grew)
    if not g:
        return {"cases": 0, "grew": 0, "verdict": "no_cases"}
    n_grew = sum(bool(x) for x in g)
    ok = (len(g) - n_grew) / len(g) >= NO_GROWTH_SHARE - 1e-9
    return {"cases": len(g), "grew": n_grew, "verdict": "pass" if ok else "fail"}


def classify_cut_demo(path, cut: int, new_ids, tol: int = TOL) -> dict:
    """One corrective (whole) demo under the selected model: boundary near the cut, share of the post-cut
    steps on new nodes and of the pre-cut steps on new nodes; explained when all three hold."""
    p = list(path)
    new = set(int(i) for i in new_ids)
    dist = nearest(cut, boundaries(p))
    pre, post = p[:cut], p[cut:]
    post_new = float(np.mean([x in new for x in post])) if post else 0.0
    pre_new = float(np.mean([x in new for x in pre])) if pre else 0.0
    explained = dist is not None and dist <= tol and post_new >= 0.5 and pre_new <= 0.5
    return {"cut_step": int(cut), "boundary_distance": dist, "post_cut_new_share": post_new,
            "pre_cut_new_share": pre_new, "unexplained_steps": sum(1 for x in p if x < 0), "explained": explained}


def classify_missing(n_new: int, demos) -> str:
    """no_growth (no new node) | success (every demo explained) | partial."""
    if n_new == 0:
        return "no_growth"
    return "success" if demos and all(d["explained"] for d in demos) else "partial"


# ---------------------------------------------------------------- pipeline helpers


def _ingest(task: str, work: Path, demo: str | None = None, name: str | None = None) -> Path:
    src, mapping = SOURCES[task]
    source = f"{src}#{demo}" if demo else src
    return api.ingest([source], mapping=mapping, out=work / "demos" / (name or task), force=True).out


def _demo_keys(ds) -> list[str]:
    """HDF5 group names (demo_N) of the demos, in the set's order."""
    return [d.id.split("_", 1)[1] if "_" in d.id else d.id for d in ds.demos]


def demo_events(task: str, ds) -> dict[str, list[dict]]:
    """Gripper events of every demo of ``ds``, sorted by step."""
    out = {}
    for d in ds.demos:
        evs = []
        for g in GRIPPERS[task]:
            col = ds.action_names.index(g)
            evs += [{**e, "gripper": g} for e in gripper_events(d.actions[:, col])]
        out[d.id] = sorted(evs, key=lambda e: e["step"])
    return out


def _structure(model) -> dict:
    name = {nd.id: nd.name for nd in model.nodes}
    return {"nodes": [f"{i}:{name[i]}" for i in sorted(name)],
            "edges": sorted(f"{name[a]}->{name[b]}" for a, b in model.edges),
            "start": sorted(name[s] for s in model.start)}


def _finite(x):
    return None if x is None or not np.isfinite(x) else float(x)


# ---------------------------------------------------------------- the parts


def segmentation(task: str, work: Path, pics: Path) -> dict:
    t0 = time.perf_counter()
    demos = _ingest(task, work)
    ds = api.read_demoset(demos)
    model = api.init(demos, out=work / task / "seg" / "model", method="gmm", name=f"{task}_gmm", force=True)
    scored = api.score(model.path, demos)
    events = demo_events(task, ds)
    per, dists, chances = [], [], []
    for d, s in zip(ds.demos, scored.demos, strict=True):
        b = boundaries(s.path)
        cov = coverage(b, len(s.path))
        evs = [{**e, "distance": nearest(e["step"], b)} for e in events[d.id]]
        dists += [e["distance"] for e in evs]
        chances += [cov] * len(evs)
        per.append({"demo": d.id, "steps": d.steps, "phases": n_phases(s.path), "boundaries": b,
                    "chance": cov, "events": evs, "unexplained_steps": sum(1 for x in s.path if x < 0)})
    sel = api.select(demos, out=work / task / "seg" / "select", models=[model.path], force=True)
    pngs = _plots(sel.out, demos, f"{task}: GMM segmentation")
    keep = TRACKED_TIMELINES[task]
    copied = _copy_pictures(pngs, pics, f"{task}_segmentation", keep)
    return {"part": "segmentation", "task": task, "model_nodes": len(model.model.nodes),
            "init_summary": _jsonable(model.summary), "structure": _structure(model.model), "per_demo": per,
            **classify_segmentation(dists, chances), "pictures": copied,
            "runtime_s": round(time.perf_counter() - t0, 1)}


def _loo_case(task: str, work: Path, held: str, rest: list[str], key_of: dict[str, str]) -> dict:
    t0 = time.perf_counter()
    from threadpoolctl import threadpool_limits

    d = work / task / "loo" / held
    with warnings.catch_warnings(), threadpool_limits(1):
        warnings.simplefilter("ignore")
        # the prior = the set without the held-out demo; the corrective = the held-out demo alone (via ingest)
        prior = _ingest_subset(task, d / "prior", [key_of[r] for r in rest])
        corr = _ingest_subset(task, d / "corrective", [key_of[held]])
        init = api.init(prior, out=d / "model", method="gmm", name="initial", force=True)
        cands = api.correct(init.path, prior=prior, corrective=corr, out=d / "candidates", max_new=MAX_NEW,
                            jobs=1, force=True)
        sel = api.select(corr, out=d / "select", candidates=cands.out, force=True)
    base_ids = [nd.id for nd in init.model.nodes]
    added = new_nodes(base_ids, [nd.id for nd in sel.model.nodes])
    return {"held_out": held, "initial_nodes": len(base_ids), "selected": sel.selected,
            "margin": _finite(sel.margin), "runner_up": sel.runner_up, "new_nodes": added, "grew": bool(added),
            "selected_structure": _structure(sel.model), "runtime_s": round(time.perf_counter() - t0, 1)}


def _ingest_subset(task: str, out: Path, keys: list[str]) -> Path:
    src, mapping = SOURCES[task]
    return api.ingest([f"{src}#{k}" for k in keys], mapping=mapping, out=out, force=True).out


def no_growth(task: str, work: Path, jobs: int) -> dict:
    import joblib

    t0 = time.perf_counter()
    ds = api.read_demoset(_ingest(task, work))
    ids = [d.id for d in ds.demos]
    key_of = dict(zip(ids, _demo_keys(ds), strict=True))
    tasks = [joblib.delayed(_loo_case)(task, work, h, [i for i in ids if i != h], key_of) for h in ids]
    cases = list(joblib.Parallel(n_jobs=jobs)(tasks)) if jobs > 1 else [t[0](*t[1], **t[2]) for t in tasks]
    return {"part": "no_growth", "task": task, "cases_detail": cases, **classify_no_growth([c["grew"] for c in cases]),
            "runtime_s": round(time.perf_counter() - t0, 1)}


def missing_subtask(task: str, work: Path, pics: Path, jobs: int) -> dict:
    t0 = time.perf_counter()
    whole = _ingest(task, work)
    ds = api.read_demoset(whole)
    events = demo_events(task, ds)
    cuts = {d.id: events[d.id][0]["step"] for d in ds.demos if events[d.id]}
    d = work / task / "missing"
    cut = api.cut(whole, out=d / "cut", end_step=cuts, force=True).out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        init = api.init(cut, out=d / "model", method="gmm", name="reach_only", force=True)
        cands = api.correct(init.path, prior=cut, corrective=whole, out=d / "candidates", max_new=MAX_NEW, jobs=jobs,
                            force=True)
        sel = api.select(whole, out=d / "select", candidates=cands.out, force=True)
    added = new_nodes([nd.id for nd in init.model.nodes], [nd.id for nd in sel.model.nodes])
    scored = api.score(sel.model_path, whole)
    per = [{"demo": x.id, **classify_cut_demo(s.path, cuts.get(x.id, x.steps), added), "phases": n_phases(s.path)}
           for x, s in zip(ds.demos, scored.demos, strict=True)]
    api.export(sel.model_path, out=d / "export", formats=("yaml", "dot", "svg"), force=True)
    api.export(init.path, out=d / "export_initial", formats=("yaml", "dot", "svg"), force=True)
    pngs = _plots(sel.out, whole, f"{task}: reach-only model corrected with whole demos")
    copied = _copy_pictures(pngs, pics, f"{task}_missing", TRACKED_TIMELINES[task])
    src = d / "export" / "model.svg"
    if src.exists():
        shutil.copy(src, pics / f"{task}_missing_selected.svg")
        copied.append(f"{task}_missing_selected.svg")
    return {"part": "missing_subtask", "task": task, "cut_steps": cuts, "initial_nodes": len(init.model.nodes),
            "initial_structure": _structure(init.model), "selected": sel.selected, "margin": _finite(sel.margin),
            "runner_up": sel.runner_up, "new_nodes": added, "selected_structure": _structure(sel.model),
            "per_demo": per, "verdict": classify_missing(len(added), per), "pictures": copied,
            "runtime_s": round(time.perf_counter() - t0, 1)}


def _plots(sel_dir: Path, demos: Path, title: str) -> list[Path]:
    try:
        return api.plot_selection(sel_dir, demos=demos, title=title)
    except Exception as exc:  # matplotlib missing: the numbers still stand
        print(f"pictures skipped: {exc}")
        return []


def _copy_pictures(pngs, pics: Path, prefix: str, keep) -> list[str]:
    out = []
    for p in pngs:
        p = Path(p)
        if not p.name.startswith("timeline_"):
            continue
        demo = p.stem[len("timeline_"):]
        if keep is not None and demo not in keep:
            continue
        name = f"{prefix}_{demo}.png"
        shutil.copy(p, pics / name)
        out.append(name)
    return out


def _jsonable(x):
    return json.loads(json.dumps(x, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


# ---------------------------------------------------------------- report


def _error_row(r: dict, columns: int) -> str:
    """A table row for a part the pipeline refused (its reason, not its numbers), ``columns`` wide."""
    return f"| {r['task']} | **error**: {r['error']} |" + " |" * (columns - 2)


def markdown(doc: dict) -> str:
    lines = ["# ITMCD on real robosuite demos", "",
             f"Pre-registered rules (itmcd_cli/experiments/real.py); tolerance {TOL} steps; run time "
             f"{doc['runtime_s']:.0f} s. Parts not run: {', '.join(doc['not_run']) or 'none'}.", "",
             "## 1. Segmentation (init gmm) vs gripper events", "",
             "| task | demo | steps | phases | events (gripper kind step: distance) | chance |",
             "|---|---|---|---|---|---|"]
    for r in doc["results"]:
        if r["part"] != "segmentation":
            continue
        if r["verdict"] == "error":
            lines.append(_error_row(r, 6))
            continue
        for p in r["per_demo"]:
            ev = ", ".join(f"{e['gripper']} {e['kind']} {e['step']}: {e['distance']}" for e in p["events"])
            lines.append(f"| {r['task']} | {p['demo']} | {p['steps']} | {p['phases']} | {ev} | {p['chance']:.2f} |")
        lines.append(f"| {r['task']} | **all** | | model {r['model_nodes']} nodes | hits {r['hits']}/{r['events']}"
                     f" (rate {_f(r['hit_rate'])}) | {_f(r['chance'])} → **{r['verdict']}** |")
    lines += ["", "## 2. Same task, new operator (leave one out): does the FSA grow?", "",
              "| task | held out | initial nodes | selected | margin | runner-up | new nodes |",
              "|---|---|---|---|---|---|---|"]
    for r in doc["results"]:
        if r["part"] != "no_growth":
            continue
        if r["verdict"] == "error":
            lines.append(_error_row(r, 7))
            continue
        for c in r["cases_detail"]:
            lines.append(f"| {r['task']} | {c['held_out']} | {c['initial_nodes']} | {c['selected']} | "
                         f"{_f(c['margin'])} | {c['runner_up']} | {len(c['new_nodes'])} |")
        lines.append(f"| {r['task']} | **grew {r['grew']}/{r['cases']}** | | | | | **{r['verdict']}** |")
    lines += ["", "## 3. A missing sub-task (reach-only model, whole demos as corrections)", "",
              "| task | demo | cut step | boundary distance | post-cut on new | pre-cut on new | explained |",
              "|---|---|---|---|---|---|---|"]
    for r in doc["results"]:
        if r["part"] != "missing_subtask":
            continue
        if r["verdict"] == "error":
            lines.append(_error_row(r, 7))
            continue
        for p in r["per_demo"]:
            lines.append(f"| {r['task']} | {p['demo']} | {p['cut_step']} | {p['boundary_distance']} | "
                         f"{p['post_cut_new_share']:.2f} | {p['pre_cut_new_share']:.2f} | {p['explained']} |")
        lines.append(f"| {r['task']} | selected **{r['selected']}** (margin {_f(r['margin'])}, runner-up "
                     f"{r['runner_up']}) | initial {r['initial_nodes']} nodes | new {len(r['new_nodes'])} | | | "
                     f"**{r['verdict']}** |")
    return "\n".join(lines) + "\n"


def _f(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m itmcd_cli.experiments.real", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--work", type=Path, default=Path("out/real"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--parts", nargs="*", default=list(DEFAULT_PARTS),
                    help=f"which of {', '.join(PARTS)} to run ('all': every part)")
    ap.add_argument("--label", default="real")
    a = ap.parse_args(argv)
    parts = list(PARTS) if a.parts == ["all"] else a.parts
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"unknown part {bad[0]!r}; known: {', '.join(PARTS)}")
    t0 = time.perf_counter()
    pics = a.out / a.label
    if pics.exists():
        shutil.rmtree(pics)
    pics.mkdir(parents=True)
    a.work.mkdir(parents=True, exist_ok=True)
    results = []
    for part in PARTS:
        if part not in parts:
            continue
        task, what = part.split(":")
        t1 = time.perf_counter()
        try:
            if what == "segmentation":
                r = segmentation(task, a.work, pics)
            elif what == "no_growth":
                r = no_growth(task, a.work, a.jobs)
            else:
                r = missing_subtask(task, a.work, pics, a.jobs)
        except api.ItmcdError as exc:   # a failure of the pipeline on these data is an outcome too
            r = {"part": what, "task": task, "verdict": "error", "error": str(exc)}
        print(f"{part}: {r.get('verdict')} ({time.perf_counter() - t1:.0f} s)", flush=True)
        results.append(r)
    not_run = [p for p in PARTS if p not in parts]
    doc = {"experiment": "real", "tolerance_steps": TOL, "max_new": MAX_NEW, "preset": api.DEFAULT_PRESET,
           "rules": {"hit_min": HIT_MIN, "above_chance": ABOVE_CHANCE, "no_signal": NO_SIGNAL,
                     "no_growth_share": NO_GROWTH_SHARE},
           "parts": parts, "not_run": not_run,
           "not_run_reason": "time budget of make reproduce-real (10 min on 2 cores); run with --parts all"
           if not_run else None,
           "summary": {f"{r['task']}:{r['part']}": r.get("verdict") for r in results},
           "runtime_s": round(time.perf_counter() - t0, 1), "results": _jsonable(results)}
    (a.out / f"{a.label}.json").write_text(json.dumps(doc, indent=1) + "\n")
    (a.out / f"{a.label}.md").write_text(markdown(doc))
    print(f"-> {a.out / (a.label + '.json')}, {a.out / (a.label + '.md')}, pictures in {pics}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
