"""The pre-registered evaluation on fresh data (``make reproduce-fresh``): results/fresh.json and results/fresh.md.

Everything runs with the tool's defaults (the ``recommended`` preset, nothing configured), through the same
runners the development experiments use, on data never used while choosing the method:

- Fig. 6 (paper §V-A) on simulator seeds 10-19: 60 decisions (:mod:`itmcd_cli.experiments.seeds`);
- pouring (§V-B) on simulator data seeds 4, 5, 6: 25 datasets each (:mod:`itmcd_cli.experiments.pouring`,
  with ``make reproduce-pouring``'s budget flags ``--max-new 2 --hyper tol=1e-4``);
- the same-task / new-sub-task question on the push generator, cases with seeds 100-109
  (:mod:`itmcd_cli.experiments.sametask`);
- the real-demo experiment of ``make reproduce-real`` (the same shipped robosuite demos: they were run once
  before, with the earlier configuration; they were not used to choose this one).

``ROUNDS`` and ``TARGETS`` are the registration: each round was committed before it was run, once (commits
named in docs/results.md); ``FRESH`` is the latest round. Intermediate files go to ``--work``.

Run: ``python -m itmcd_cli.experiments.fresh --round 3 --out results --work out/fresh3``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from itmcd_cli import api
from itmcd_cli.experiments import pouring, real, sametask, seeds

# round 1 (registered in 6d8bf7c, run once: results/fresh.json); round 2 (new data, registered after the
# covariance-floor fix that followed round 1: results/fresh2.json); round 3 (new data, registered after the
# Laplace refit price and the followed-goal initiation positives: results/fresh3.json); round 4 (new data,
# registered with the defaults as they stood after round 3's revert of the price: results/fresh4.json); round 5
# (new data, registered after correct kept the model's scales: results/fresh5.json); round 6 (new data, the same
# defaults as round 5, registered with the per-miss record of what the candidates could have given: fresh6.json);
# round 7 (new data, registered after policies joined the score and new nodes started in time order, 24:
# fresh7.json); round 8 (new data, the same configuration: fresh8.json); round 9 (new data, registered after a
# fixed node that gains a parent refits its initiation, docs/choices.md 28: fresh9.json); round 10 (new data,
# registered after the children's initiations are fitted on the hand-overs, 29: fresh10.json); round 11 (new
# data, the same configuration: fresh11.json)


def _round(r: int) -> dict:
    """Round r's data: Fig. 6 seeds 10r .. 10r+9, pouring data seeds 3r+1 .. 3r+3, push cases 90+10r .. 99+10r."""
    return {"fig6_seeds": list(range(10 * r, 10 * r + 10)), "pouring_data_seeds": [3 * r + 1, 3 * r + 2, 3 * r + 3],
            "sametask_seeds": list(range(90 + 10 * r, 100 + 10 * r)), "real_parts": list(real.DEFAULT_PARTS)}


ROUNDS = {r: _round(r) for r in range(1, 35)}
FRESH = dict(ROUNDS[max(ROUNDS)])
TARGETS = {"fig6_as_paper": 57, "pouring_correct_per_seed": 23, "sametask_no_growth_share": 0.9,
           "sametask_new_subtask_share": 0.9}
POUR_FLAGS = ["--max-new", "2", "--hyper", "tol=1e-4", "--seed", "0"]


def fig6(data: dict, work: Path, jobs: int) -> dict:
    seeds.main(["--seeds", *map(str, data["fig6_seeds"]), "--out", str(work / "fig6"), "--jobs", str(jobs)])
    runs = json.loads((work / "fig6" / "runs.json").read_text())
    misses, hits, hits_flagged = [], 0, 0
    for r in runs:
        for exp, key in seeds.DECISIONS:
            got, want = r["fig6"][exp][key], seeds.PAPER[exp][key]
            m = r["margins"][key][r["criterion"]]
            if got == want:
                hits += 1
                hits_flagged += bool(m.get("flagged"))
            else:
                misses.append({"seed": r["seed"], "decision": f"{exp}:{key}", "paper": want, "got": got,
                               "selected": m["selected"], "runner_up": m["runner_up"], "margin": m["margin"],
                               "within_reach": within_reach(r, exp, key), "flagged": bool(m.get("flagged"))})
    return {"seeds": data["fig6_seeds"], "decisions": len(runs) * len(seeds.DECISIONS), "as_paper": hits,
            "misses": misses, "flagged": {"misses": sum(m["flagged"] for m in misses), "hits": hits_flagged},
            "seconds": [r["seconds"] for r in runs]}


def within_reach(run: dict, exp: str, key: str) -> list[str]:
    """The candidates of one Fig. 6 decision whose outcome is the paper's (a diagnostic: a miss with none is
    the candidate set's, not the selection's). Node addition compares the three given models, one of which
    is always the paper's."""
    want = seeds.PAPER[exp][key]
    if exp == "node_addition":
        return [want]
    return [c for c, lab in run["labels"][key].items() if lab == want]


def pour(data: dict, work: Path, jobs: int) -> dict:
    out = {}
    for s in data["pouring_data_seeds"]:
        pouring.main(["--out", str(work / "pouring"), "--work", str(work / f"pouring-ds{s}"), "--label", f"seed{s}",
                      "--data-seed", str(s), "--jobs", str(jobs), *POUR_FLAGS])
        doc = json.loads((work / "pouring" / f"seed{s}.json").read_text())
        out[str(s)] = {k: doc[k] for k in ("datasets", "correct", "partial", "incorrect", "by_rule", "runtime_s")}
        out[str(s)]["misses"] = [{"dataset": r["dataset"], "class": r["class"],
                                  "correct_candidates": [c for c, k in r["candidate_classes"].items()
                                                         if k == pouring.CORRECT]}
                                 for r in doc["per_dataset"] if r["class"] != pouring.CORRECT]
    return out


def same_task(data: dict, work: Path, jobs: int) -> dict:
    doc = sametask.run(data["sametask_seeds"], work / "sametask-out", work / "sametask", jobs=jobs)
    same, new = doc["summary"]["same"], doc["summary"]["new"]
    return {"same_task": {"cases": same["of"], "no_growth": same["of"] - same["grew"],
                          "no_growth_share": (same["of"] - same["grew"]) / same["of"], "selected": same["selected"]},
            "new_subtask": {"cases": new["of"], "added": new["grew"], "added_share": new["grew"] / new["of"],
                            "selected": new["selected"]},
            "init_gmm_nodes": doc["summary"].get("init_gmm_nodes")}


def real_demos(data: dict, work: Path, jobs: int) -> dict:
    real.main(["--out", str(work / "real-out"), "--work", str(work / "real"), "--jobs", str(jobs),
               "--parts", *data["real_parts"]])
    doc = json.loads((work / "real-out" / "real.json").read_text())
    return {"parts": [{k: r.get(k) for k in ("part", "task", "verdict")} for r in doc["results"]]}


PARTS = {"fig6": fig6, "pouring": pour, "sametask": same_task, "real": real_demos}


def verdicts(doc: dict) -> dict:
    """Each target met (True), missed (False) or not run (None)."""
    out: dict = {}
    if "fig6" in doc:
        out["fig6"] = doc["fig6"]["as_paper"] >= TARGETS["fig6_as_paper"]
    if "pouring" in doc:
        out["pouring"] = {s: r["correct"] >= TARGETS["pouring_correct_per_seed"] for s, r in doc["pouring"].items()}
    if "sametask" in doc:
        st = doc["sametask"]
        out["sametask_no_growth"] = st["same_task"]["no_growth_share"] >= TARGETS["sametask_no_growth_share"]
        out["sametask_new_subtask"] = st["new_subtask"]["added_share"] >= TARGETS["sametask_new_subtask_share"]
    return out


def markdown(doc: dict) -> str:
    lines = ["# Pre-registered evaluation on fresh data", "",
             f"configuration: the defaults (preset `recommended`: {json.dumps(doc['configuration'])}); "
             f"registered data: {json.dumps(doc['registered']['data'])}; targets: {json.dumps(TARGETS)}", "",
             "| experiment | result | target | met |", "|---|---|---|---|"]
    v = doc["verdicts"]
    if "fig6" in doc:
        f = doc["fig6"]
        lines.append(f"| Fig. 6, seeds {f['seeds'][0]}-{f['seeds'][-1]} | {f['as_paper']}/{f['decisions']} as in the "
                     f"paper | >= {TARGETS['fig6_as_paper']}/60 | {'yes' if v['fig6'] else 'no'} |")
    for s, r in doc.get("pouring", {}).items():
        lines.append(f"| pouring, data seed {s} | {r['correct']} / {r['partial']} / {r['incorrect']} (correct / "
                     f"partial / incorrect) | >= {TARGETS['pouring_correct_per_seed']}/25 | "
                     f"{'yes' if v['pouring'][s] else 'no'} |")
    if "sametask" in doc:
        st = doc["sametask"]
        lines.append(f"| same task, another operator: no growth | {st['same_task']['no_growth']}/"
                     f"{st['same_task']['cases']} | >= 90% | {'yes' if v['sametask_no_growth'] else 'no'} |")
        lines.append(f"| new sub-task: a node added | {st['new_subtask']['added']}/{st['new_subtask']['cases']} | "
                     f">= 90% | {'yes' if v['sametask_new_subtask'] else 'no'} |")
    for p in doc.get("real", {}).get("parts", []):
        lines.append(f"| real demos, {p['task']} {p['part']} | {p['verdict']} | (the real-data issue's rules) | |")
    if doc.get("fig6", {}).get("misses"):
        ms = doc["fig6"]["misses"]
        lines += ["", "Fig. 6 misses, each with the candidates whose outcome is the paper's (a miss with none is the "
                  f"candidate set's, not the selection's: {sum(1 for m in ms if not m['within_reach'])} of {len(ms)} "
                  "have none):", ""]
        lines += [f"- seed {m['seed']} {m['decision']}: {m['got']} (paper {m['paper']}; selected {m['selected']}, "
                  f"margin {m['margin']} over {m['runner_up']}; within reach: {', '.join(m['within_reach']) or 'none'}"
                  f"{'; flagged: extrapolates' if m.get('flagged') else ''})" for m in ms]
    if "flagged" in doc.get("fig6", {}):
        f = doc["fig6"]
        lines.append(f"\nFig. 6 decisions `select` flags as extrapolating: {f['flagged']['misses']} of "
                     f"{len(f['misses'])} misses, {f['flagged']['hits']} of {f['as_paper']} decisions as in the paper")
    for s, r in doc.get("pouring", {}).items():
        if r["misses"]:
            lines.append(f"\npouring seed {s} misses (correct candidates; none: no candidate was): " + ", ".join(
                f"{m['dataset']} ({m['class']}; {', '.join(m['correct_candidates']) or 'none'})"
                for m in r["misses"]))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m itmcd_cli.experiments.fresh", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--work", type=Path, default=Path("out/fresh"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--parts", nargs="*", default=list(PARTS), choices=list(PARTS))
    ap.add_argument("--round", type=int, default=max(ROUNDS), choices=list(ROUNDS))
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    preset = api.get_preset(None)
    doc: dict = {"configuration": {"hyper": preset.hyper, "criterion": preset.criterion, "penalty": preset.penalty},
                 "registered": {"data": ROUNDS[a.round], "targets": TARGETS}}
    for name in a.parts:
        t0 = time.perf_counter()
        doc[name] = PARTS[name](ROUNDS[a.round], a.work, a.jobs)
        doc.setdefault("runtime_s", {})[name] = round(time.perf_counter() - t0, 1)
        print(f"fresh: {name} done in {doc['runtime_s'][name]:.0f} s", flush=True)
    doc["verdicts"] = verdicts(doc)
    a.out.mkdir(parents=True, exist_ok=True)
    stem = "fresh" if a.round == 1 else f"fresh{a.round}"
    doc["registered"]["round"] = a.round
    (a.out / f"{stem}.json").write_text(json.dumps(doc, indent=1) + "\n")
    (a.out / f"{stem}.md").write_text(markdown(doc))
    print(markdown(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
