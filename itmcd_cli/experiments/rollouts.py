"""Closed-loop rollouts of the Fig. 6 models (issue 16, item 4): does the model a correction selected do the task?

The models are built exactly as ``make reproduce-selection`` builds them (:mod:`itmcd_cli.experiments.reproduce`:
the simulator, ``ingest``, user-defined ``init``, ``correct``, ``select``, one seed, the default preset), then each
is executed with :func:`itmcd_cli.api.rollout` (:mod:`itmcd_cli.model.execute`: a node acts with its policy mean
until its controller converges, then hands over to its best FSA child; actions limited as the demos' and the
gripper command thresholded at 0.5) on

- (a) the scenario the correction addressed, and
- (b) the scenarios the initial model was built for,

with the same episode seeds ``E .. E+N-1`` for every model (paired; ``--episode-seed E``, 0 by default), and
tracks the selected model over new demonstrator demos of those scenarios (:func:`tracking`: the share of steps
whose filtered most probable phase is the offline Viterbi phase, issue 16's tracking target). Per
experiment the table has the initial model,
the selected one and the models the selection rejected: node addition, every one of R, RG, RGB; node modification
and edge addition, ``no-update`` (the initial model) and the best-scoring candidate of each outcome class other
than the selected one's (e.g. ``L/R``: a node added; ``RB``: the edge grasp -> sort_blue added).

Run: ``python -m itmcd_cli.experiments.rollouts --out results`` (``make reproduce-rollouts``) ->
``results/rollouts.json``, ``results/rollouts.md``; models and episodes under ``--work``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from itmcd_cli import api
from itmcd_cli.experiments import reproduce

EXPERIMENTS = ("node_addition", "node_modification", "edge_addition")
EPISODES = 20
TRACK_DEMOS = 5
TRACK_SEED = 900_000
# what a report's ``executor`` field says of :func:`itmcd_cli.model.execute.run_episode`
EXECUTOR = ("first node: the tracker's predicted phase (MAP); a node acts (policy mean) until its controller has "
            "converged, then hands over to the FSA child maximising W sigma_init (docs/choices.md 35) among those "
            "with something to do there (41), or, when its own emission of a step is below the lost threshold, to "
            "the tracker's MAP (36); actions slowed to the demos' top speed and change, and k steps into a movement "
            "to the demos' fastest k steps after standing still, clipped to their range, binary channels "
            f"thresholded at 0.5; lost: 2 steps in a row {api.LOST_MARGIN:g} nats below the worst training step")
"""New demos for :func:`tracking`: TRACK_DEMOS per scenario, simulator seed TRACK_SEED + 100 x (the models'
seed) + the scenario's index, far from every seed the experiments record with (seed x 1000 + a count)."""


def _case(experiment: str, case: str, corrected: list[str], original: list[str], models: list[dict]) -> dict:
    return {"experiment": experiment, "case": case, "corrected": corrected, "original": original, "models": models}


def _candidate_models(r: reproduce.Runner, row: dict, cands: Path, selected_path: Path) -> list[dict]:
    """no-update (the initial model), the selected model, and the best-ranked candidate of every other outcome
    class (row["labels"]: candidate name -> class)."""
    table = api.read_scores(row["dir"] / "scores.csv")
    ranking = table.ranking(r.criterion)
    chosen = ranking[0]
    labels = row["labels"]
    out = [{"name": "no-update", "role": "initial", "class": labels.get("no-update"),
            "path": str(cands / "no-update" / "model.yaml")}]
    out.append({"name": chosen, "role": "selected", "class": labels.get(chosen), "path": str(selected_path)})
    seen = {labels.get(chosen)}
    for name in ranking:
        cls = labels.get(name)
        if name in ("no-update", chosen) or cls in seen:
            continue
        seen.add(cls)
        out.append({"name": name, "role": "rejected", "class": cls, "path": str(cands / name / "model.yaml")})
    return out


def build(r: reproduce.Runner, parts, jobs: int) -> list[dict]:
    """Build the models of each Fig. 6 experiment in ``parts``; returns the cases to execute."""
    cases = []
    if "node_addition" in parts:
        decisions, _ = reproduce.node_addition(r)
        paths = {nm: str(r.work / "models" / "node_addition" / nm / "model.yaml") for nm in ("R", "RG", "RGB")}
        for colour in ("green", "blue"):
            chosen = decisions[colour]
            models = [{"name": "R", "role": "initial", "class": "R", "path": paths["R"]}]
            models += [{"name": nm, "role": "selected" if nm == chosen else "rejected", "class": nm, "path": p}
                       for nm, p in paths.items() if nm != "R"]
            cases.append(_case("node_addition", f"{colour}_demo", [colour], ["red"], models))
    if "node_modification" in parts:
        _, rows = reproduce.node_modification(r, jobs)
        for row, (base, other, label) in zip(rows, (("left", "right", "L"), ("right", "left", "R")), strict=True):
            cands = r.work / "candidates" / f"{label}_{other}"
            models = _candidate_models(r, row, cands, row["dir"] / "selected" / "model.yaml")
            cases.append(_case("node_modification", row["key"], [f"red-{other}"], [f"red-{base}"], models))
    if "edge_addition" in parts:
        _, rows = reproduce.edge_addition(r, jobs)
        row = rows[0]
        cands = r.work / "candidates" / "RB_held_blue"
        models = _candidate_models(r, row, cands, row["dir"] / "selected" / "model.yaml")
        cases.append(_case("edge_addition", row["key"], ["blue"], ["red", "blue-held"], models))
    return cases


def _run_one(job: tuple[str, str, int, int, str]) -> dict:
    model, scenario, n, first, out = job
    res = api.rollout(model, scenario=scenario, n=n, seed=first, out=out, pictures=False, force=True)
    rep = res.report
    return {"success_rate": rep["success_rate"], "ends": rep["ends"],
            "mean_steps": round(sum(e["steps"] for e in rep["episodes"]) / len(rep["episodes"]), 1),
            "report": str(Path(out) / "report.json")}


def execute(cases: list[dict], work: Path, episodes: int, jobs: int, first: int = 0) -> dict:
    """Every (model, scenario) of ``cases`` once, episode seeds ``first ..``: ``{(model path, scenario): result}``."""
    todo = sorted({(m["path"], sc) for c in cases for m in c["models"] for sc in c["corrected"] + c["original"]})
    jobs_list = [(p, sc, episodes, first, str(work / "rollouts" / f"{i:03d}_{sc}")) for i, (p, sc) in enumerate(todo)]
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            results = list(ex.map(_run_one, jobs_list))
    else:
        results = [_run_one(j) for j in jobs_list]
    return dict(zip(todo, results, strict=True))


def pooled_agreement(res: api.TrackResult) -> tuple[float, int]:
    """(share of all steps whose filtered phase is the offline Viterbi phase, steps) over a track's demos."""
    steps = [tr.phase.shape[0] for tr in res.tracks]
    return sum(a * n for a, n in zip(res.viterbi_agreement, steps, strict=True)) / max(sum(steps), 1), sum(steps)


def selected_model(case: dict) -> dict:
    """The model the selection chose: the one in the role ``selected``, or the initial one when the
    selection kept it (node addition choosing R: no other model is selected)."""
    return next((m for m in case["models"] if m["role"] == "selected"),
                next(m for m in case["models"] if m["role"] == "initial"))


def tracking(cases: list[dict], work: Path, seed: int, n: int = TRACK_DEMOS) -> list[dict]:
    """The selected model of each case replayed through the online tracker (:func:`itmcd_cli.api.track`) on
    ``n`` new demos of each of its scenarios (:data:`TRACK_SEED`): one row per (case, scenario) with the pooled
    agreement with offline Viterbi and the worst demo's."""
    scenarios = sorted({sc for c in cases for sc in c["corrected"] + c["original"]})
    sets = {}
    for i, sc in enumerate(scenarios):
        rec = api.simulate("blocksort", sc, n=n, seed=TRACK_SEED + 100 * seed + i, out=work / "track" / "rec" / sc,
                           force=True)
        sets[sc] = api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml",
                              out=work / "track" / "demos" / sc, force=True).out
    rows = []
    for c in cases:
        m = selected_model(c)
        for sc in c["corrected"] + c["original"]:
            res = api.track(m["path"], sets[sc])
            share, steps = pooled_agreement(res)
            rows.append({"experiment": c["experiment"], "case": c["case"], "model": m["name"], "scenario": sc,
                         "demos": len(res.demos), "steps": steps, "agreement": round(share, 4),
                         "worst_demo": round(min(res.viterbi_agreement), 4)})
    return rows


def table(doc: dict) -> str:
    """Markdown: per experiment and case, a row per model and a column per scenario (success %)."""
    n, e0 = doc["episodes"], doc.get("episode_seed", 0)
    lines = [f"Success rate over {n} seeded episodes per cell (episode seeds {e0}-{e0 + n - 1}, the same for every "
             "model); "
             "**(a)** the scenario the correction addressed, (b) the scenarios the initial model was built for.", ""]
    for c in doc["cases"]:
        scen = c["corrected"] + c["original"]
        head = [f"**(a) {s}**" for s in c["corrected"]] + [f"(b) {s}" for s in c["original"]]
        lines += [f"### {c['experiment'].replace('_', ' ')}: {c['case']}", "",
                  "| model | role | " + " | ".join(head) + " |", "|---|---|" + "---|" * len(scen)]
        for m in c["models"]:
            cells = []
            for s in scen:
                r = m["results"][s]
                e = r["ends"]
                cells.append(f"{100 * r['success_rate']:.0f}% ({e['timeout']} timeout, {e['lost']} lost)")
            cls = f" ({m['class']})" if m.get("class") and m["class"] != m["name"] else ""
            lines.append(f"| {m['name']}{cls} | {m['role']} | " + " | ".join(cells) + " |")
        lines.append("")
    if doc.get("tracking"):
        tr = doc["tracking"]
        lines += [f"### Tracking: the selected models on {tr[0]['demos']} new demonstrator demos per scenario", "",
                  "Share of steps whose filtered most probable phase (online, causal) is the offline Viterbi phase "
                  f"(target >= 95%; worst row {100 * min(r['agreement'] for r in tr):.1f}%).", "",
                  "| experiment: case | model | scenario | steps | agreement | worst demo |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['experiment'].replace('_', ' ')}: {r['case']} | {r['model']} | {r['scenario']} | "
                  f"{r['steps']} | {100 * r['agreement']:.1f}% | {100 * r['worst_demo']:.1f}% |" for r in tr]
        lines.append("")
    return "\n".join(lines)


def run(out: Path, work: Path, *, seed: int = 0, episodes: int = EPISODES, jobs: int = 2, parts=EXPERIMENTS,
        pool: int = reproduce.POOL, max_new: int = reproduce.MAX_NEW, label: str = "rollouts",
        episode_seed: int = 0) -> dict:
    t0 = time.perf_counter()
    conf = api.get_preset(None)
    r = reproduce.Runner(seed, work / "select", work, dict(conf.hyper), conf.criterion, False, conf.penalty, pool,
                         max_new)
    cases = build(r, parts, jobs)
    t_build = time.perf_counter() - t0
    results = execute(cases, work, episodes, jobs, episode_seed)
    for c in cases:
        for m in c["models"]:
            m["results"] = {sc: results[(m["path"], sc)] for sc in c["corrected"] + c["original"]}
    track = tracking(cases, work, seed)
    doc = {"format": "itmcd.rollouts/1", "seed": seed, "episodes": episodes, "episode_seed": episode_seed,
           "pool": pool, "max_new": max_new,
           "preset": "default (recommended)", "criterion": conf.criterion, "penalty": conf.penalty,
           "executor": EXECUTOR,
           "seconds": {"build": round(t_build, 1), "total": round(time.perf_counter() - t0, 1)}, "cases": cases,
           "tracking": track}
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{label}.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / f"{label}.md").write_text(f"# Rollouts of the Fig. 6 models (seed {seed})\n\n" + table(doc) + "\n")
    return doc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--work", type=Path, default=Path("out/rollouts"), help="models, demos and episodes")
    ap.add_argument("--seed", type=int, default=0, help="the models' seed (as reproduce --seed)")
    ap.add_argument("--episodes", type=int, default=EPISODES, help="episodes per model and scenario")
    ap.add_argument("--episode-seed", type=int, default=0, help="the first episode's seed")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--parts", nargs="+", default=list(EXPERIMENTS), choices=EXPERIMENTS,
                    help="experiments to build and run; a subset builds other models than the full run (each "
                         "recording's simulator seed counts the recordings made before it)")
    ap.add_argument("--pool", type=int, default=reproduce.POOL, help="demos per scenario in a training pool")
    ap.add_argument("--max-new", type=int, default=reproduce.MAX_NEW)
    ap.add_argument("--label", default="rollouts", help="output stem: OUT/LABEL.json, OUT/LABEL.md")
    a = ap.parse_args(argv)
    doc = run(a.out, a.work, seed=a.seed, episodes=a.episodes, jobs=a.jobs, parts=a.parts, pool=a.pool,
              max_new=a.max_new, label=a.label, episode_seed=a.episode_seed)
    print(table(doc))
    print(f"wrote {a.out / (a.label + '.json')}, {a.out / (a.label + '.md')} in {doc['seconds']['total']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
