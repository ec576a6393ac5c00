"""The public Python API: one keyword-only function per pipeline stage, files in, small result objects out.

    from itmcd_cli import api

    for scenario, n, seed in (("red-left", 4, 1), ("red-right", 1, 2)):
        rec = api.simulate("blocksort", scenario, n=n, seed=seed, out=f"rec/{scenario}")
        api.ingest(sorted(rec.glob("*.mcap")), mapping=rec / "mapping.yaml", out=f"demos/{scenario}")
    model = api.init("demos/red-left", out="models/L", name="L", task="data/blocksort/tasks/R.yaml")
    cands = api.correct(model.path, prior="demos/red-left", corrective="demos/red-right", out="cands", max_new=2)
    sel = api.select("demos/red-right", out="sel", candidates=cands.out)
    print(sel.selected, sel.margin, sel.runner_up)
    api.export(sel.model_path, out="views")

Every function raises :class:`ItmcdError` (one line naming the file and field) on bad input, writes its
outputs to a temporary folder renamed into place (an existing output needs ``force=True``), and records its
provenance: ``command`` (the command line, when called from it) or the API call's name. The command line
and the experiment runners call these functions and nothing below them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.demoset import read_demoset
from itmcd_cli.io.files import check_output, output_dir, provenance, sha256_file
from itmcd_cli.io.model_file import model_to_dict, read_model, write_model
from itmcd_cli.model import fsa
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.execute import LOST_MARGIN
from itmcd_cli.model.starhmm import objective_drop
from itmcd_cli.model.task import Model, Node, check_likelihood
from itmcd_cli.select.selection import CRITERIA, NO_UPDATE, PENALTIES

__all__ = [
    "ItmcdError", "Demo", "DemoSet", "Model", "Node", "read_model", "read_demoset", "model_to_dict",
    "PRESETS", "DEFAULT_PRESET", "Preset", "get_preset",
    "read_candidates", "read_scores", "parse_hyper", "CRITERIA", "PENALTIES", "NO_UPDATE", "plot_selection",
    "fsa", "objective_drop", "write_model", "write_views", "plot",
    "inspect", "ingest", "cut", "init", "score", "correct", "select", "export", "simulate", "track", "rollout",
    "IngestResult", "InitResult", "CorrectResult", "SelectResult", "ExportResult", "TrackResult", "RolloutResult",
]

PathLike = str | Path


@dataclass(frozen=True)
class Preset:
    """A whole configuration: the model's hyper-parameters (every key of ``starhmm.DEFAULT_HYPER``) and
    the selection rule."""

    hyper: dict
    criterion: str
    penalty: str


def _presets() -> dict[str, Preset]:
    from itmcd_cli.model.starhmm import DEFAULT_HYPER

    return {
        # validated on the project's experiments (docs/choices.md, docs/results.md): the default
        "recommended": Preset({**DEFAULT_HYPER, "ridge": 0.01, "min_phase": 1.0, "anomaly_margin": 50,
                               "initiation_followed": True, "score_policy": True, "new_init": "time",
                               "initiation_gained": True, "prune_learned": True},
                              "mixed", "refit"),
        # the paper's exact settings, for faithful reproductions
        "paper": Preset(dict(DEFAULT_HYPER), "aic", "paper"),
    }


PRESETS = _presets()
DEFAULT_PRESET = "recommended"


def get_preset(name: str | None) -> Preset:
    """The named preset (None: the default, ``recommended``); an unknown name is an ItmcdError."""
    name = DEFAULT_PRESET if name is None else name
    if name not in PRESETS:
        raise ItmcdError(f"expected one of {', '.join(PRESETS)}, got {name!r}", where="--preset")
    return PRESETS[name]


def _cmd(command: str | None, name: str) -> str:
    return command or f"itmcd_cli.api.{name}"


def _model_file(path: PathLike) -> Path:
    path = Path(path)
    return path / "model.yaml" if path.is_dir() else path


# ---------------------------------------------------------------- hyper-parameters


def parse_hyper(items: str | Iterable[str] | dict | None) -> dict:
    """Hyper-parameters from a JSON object (``'{"ridge": 0.01}'``), ``KEY=VALUE`` items (values in JSON:
    ``ridge=0.01``, ``offset=true``), a list mixing both, or a dict; keys checked against
    :data:`itmcd_cli.model.starhmm.DEFAULT_HYPER`."""
    from itmcd_cli.model.starhmm import DEFAULT_HYPER
    from itmcd_cli.model.task import bad_choice

    if items is None:
        return {}
    if isinstance(items, dict):
        doc = dict(items)
    else:
        doc = {}
        for item in [items] if isinstance(items, str) else list(items):
            text = item.strip()
            if text.startswith("{"):
                try:
                    part = json.loads(text)
                except json.JSONDecodeError as exc:
                    raise ItmcdError(f"not valid JSON ({exc.msg})", where="--hyper") from None
                if not isinstance(part, dict):
                    raise ItmcdError("expected a JSON object", where="--hyper")
                doc.update(part)
            elif "=" in text:
                key, _, raw = text.partition("=")
                raw = raw.strip()
                try:
                    doc[key.strip()] = json.loads(raw.lower() if raw in ("True", "False") else raw)
                except json.JSONDecodeError:
                    if isinstance(DEFAULT_HYPER.get(key.strip()), str):  # a word: likelihood=joint
                        doc[key.strip()] = raw
                        continue
                    raise ItmcdError(f"{key.strip()}: value {raw!r} is not a number, true/false or a JSON "
                                     "value", where="--hyper") from None
            elif text:
                raise ItmcdError(f"expected a JSON object or KEY=VALUE, got {text!r}", where="--hyper")
    unknown = sorted(set(doc) - set(DEFAULT_HYPER))
    if unknown:
        raise ItmcdError(f"unknown key {unknown[0]!r}; known: {', '.join(DEFAULT_HYPER)}", where="--hyper")
    if (bad := bad_choice(doc)) is not None:
        raise ItmcdError(bad[1], where="--hyper")
    return doc


# ---------------------------------------------------------------- ingest


@dataclass(frozen=True)
class IngestResult:
    out: Path
    demoset: DemoSet
    warnings: list[str]


def inspect(source: PathLike) -> dict:
    """What a recording holds: channels, schemas, counts, rates and every numeric field path (MCAP,
    rosbag2 folder with mcap or sqlite3 storage, ROS 1 bag), the columns, rows and time range of a CSV, or
    the demos, datasets, attributes and MuJoCo sites, bodies and joints of an HDF5 file. :func:`format_inspect`
    prints it."""
    from itmcd_cli.ingest.inspect import inspect_source

    return inspect_source(Path(source))


def format_inspect(info: dict) -> str:
    from itmcd_cli.ingest.inspect import format_inspect as fmt

    return fmt(info)


def ingest(sources: Sequence[PathLike], *, mapping: PathLike, out: PathLike, strict: bool = False,
           force: bool = False, quiet: bool = True, command: str | None = None) -> IngestResult:
    """Recordings -> a demo set at ``out``: one demo per source (per ``data/demo_N`` of an HDF5 file;
    ``FILE.hdf5#demo_N`` picks one), resampled onto the mapping's clock."""
    from itmcd_cli.ingest.source import ingest as run

    res = run([Path(s) for s in sources], Path(mapping), Path(out), strict=strict, quiet=quiet, force=force,
              command=_cmd(command, "ingest"))
    return IngestResult(Path(out), res.demoset, res.warnings)


def cut(demos: PathLike, *, out: PathLike, end_step: dict[str, int] | Sequence[int] | None = None,
        end_s: float | dict[str, float] | None = None, force: bool = False,
        command: str | None = None) -> IngestResult:
    """A demo set at ``out`` with each demo of ``demos`` truncated (its first steps kept, the rest dropped).

    ``end_step``: per demo the number of steps kept, as ``{demo id: steps}`` (demos not named are kept
    whole) or a list in the set's order; or ``end_s``: the time (seconds from the demo's first sample) up
    to which samples are kept, one for all demos or ``{demo id: seconds}``. Each demo's source records the
    cut (``source.cut``); the set's provenance names the input set."""
    from itmcd_cli.io.demoset import cut_demoset, write_demoset

    ds = read_demoset(Path(demos))
    where = f"{demos}/manifest.yaml"
    if (end_step is None) == (end_s is None):
        raise ItmcdError("give exactly one of end_step and end_s", where="cut")
    if end_step is not None:
        if isinstance(end_step, dict):
            ends = dict(end_step)
        else:
            ends = list(end_step)
            if len(ends) != len(ds.demos):
                raise ItmcdError(f"expected {len(ds.demos)} end steps (one per demo), got {len(ends)}", where=where,
                                 field="$.demos")
            ends = {d.id: e for d, e in zip(ds.demos, ends, strict=True)}
    else:
        times = end_s if isinstance(end_s, dict) else {d.id: end_s for d in ds.demos}
        by_id = {d.id: d for d in ds.demos}
        ends = {}
        for k, v in times.items():
            if k not in by_id:
                raise ItmcdError(f"no demo {k!r} in the set", where=where, field="$.demos")
            d = by_id[k]
            ends[k] = int(np.searchsorted(d.t - d.t[0], float(v), side="right"))
    res = cut_demoset(ds, ends)
    check_output(Path(out), force=force)
    prov = provenance([Path(demos)], command=_cmd(command, "cut"),
                      cut={k: int(v) for k, v in ends.items()})
    res = DemoSet(res.state_names, res.action_names, res.rate_hz, res.demos, res.label_names, prov)
    with output_dir(Path(out), force=force) as tmp:
        write_demoset(tmp, res)
    return IngestResult(Path(out), read_demoset(Path(out)), [])


# ---------------------------------------------------------------- init


@dataclass(frozen=True)
class InitResult:
    path: Path            # OUT/model.yaml
    model: Model
    warnings: list[str]
    summary: dict         # EM (and, for gmm, segmentation) summary


def init(demos: PathLike, *, out: PathLike, name: str, method: str = "user", task: PathLike | None = None,
         preset: str | None = None, hyper: str | Iterable[str] | dict | None = None, seed: int = 0,
         refine: bool = True,
         components: int | str = "auto", min_duration: float | None = None, structure: str = "all",
         unrolled: bool = False, force: bool = False, command: str | None = None) -> InitResult:
    """An initial model from a demo set, written to ``out/model.yaml``.

    ``method="user"``: one node per step of the task spec ``task`` (demos need step labels), positive-
    unlabeled classifiers, then EM (``refine=False`` skips it). ``method="gmm"``: an (s, a) GMM with
    ``components`` (or ``"auto"``: BIC) segments the demos, EM with every transition allowed (``structure=
    "forward"``: left to right only), Viterbi, merge into an FSA. The model's hyper-parameters are the
    ``preset``'s (default ``recommended``; ``"paper"`` for the paper's) with ``hyper`` on top; the model
    file records them all, and ``correct`` uses them.
    """
    out = Path(out)
    hyper = {**get_preset(preset).hyper, **parse_hyper(hyper)}
    ds = read_demoset(Path(demos))
    check_output(out, force=force)
    rng = np.random.default_rng(seed)
    where = f"{demos}/manifest.yaml"
    if method == "gmm":
        from itmcd_cli.learn.init_gmm import init_gmm, parse_components

        comps = parse_components(components)
        model, notes, summary = init_gmm(ds, name, rng=rng, components=comps, min_duration=min_duration,
                                         hyper=hyper, structure=structure, unrolled=unrolled, where=where)
        prov = provenance([Path(demos)], command=_cmd(command, "init"), seed=seed, method="gmm", components=comps,
                          min_duration=min_duration, structure=structure, unrolled=unrolled, summary=summary)
    elif method == "user":
        from itmcd_cli.learn.init_user import init_user, read_task

        if task is None:
            raise ItmcdError("--method user needs --task SPEC", where="--task")
        spec = read_task(Path(task))
        model, notes, summary = init_user(ds, spec, name, rng=rng, refine=refine, hyper=hyper, where=where)
        prov = provenance([Path(demos), Path(task)], command=_cmd(command, "init"), seed=seed, method="user",
                          refine=summary or None)
    else:
        raise ItmcdError(f"expected user or gmm, got {method!r}", where="--method")
    model = model.with_(provenance=prov)
    with output_dir(out, force=force) as tmp:
        write_model(tmp / "model.yaml", model)
    return InitResult(out / "model.yaml", model, notes, summary)


# ---------------------------------------------------------------- score


def score(model: PathLike | Model, demos: PathLike | DemoSet):
    """Per demo: marginal and Viterbi log-likelihood and the Viterbi path under the model's FSA; k.
    Returns a :class:`~itmcd_cli.select.scoring.ModelScore` (``.to_json()``, ``.to_text()``)."""
    from threadpoolctl import threadpool_limits

    from itmcd_cli.select.scoring import score_model

    m = model if isinstance(model, Model) else read_model(Path(model))
    ds = demos if isinstance(demos, DemoSet) else read_demoset(Path(demos))
    with threadpool_limits(1):  # small products: BLAS threads only add overhead (and stalls under load)
        return score_model(m, ds, demos_path=str(ds.path or "demos"))


# ---------------------------------------------------------------- correct


@dataclass(frozen=True)
class CorrectResult:
    out: Path
    candidates: list[dict] = field(default_factory=list)   # manifest entries: name, flags, nodes, edges, EM, ...
    warnings: list[str] = field(default_factory=list)
    heldout_flagged: float | None = None   # held-out prior steps the new-node anomaly rule flags (share)


def correct(model: PathLike, *, prior: PathLike, corrective: PathLike, out: PathLike, max_new: int,
            jobs: int = 1, dask: str | None = None, seed: int = 0, preset: str | None = None,
            hyper: str | Iterable[str] | dict | None = None, resume: bool = False, force: bool = False,
            quiet: bool = True, command: str | None = None) -> CorrectResult:
    """Fit all 4K+3 candidate corrections (node modification, up to K = ``max_new`` new nodes, edge addition)
    with EM on prior + corrective demos, update each FSA, write ``out/manifest.yaml`` and ``out/NAME/model.yaml``.

    Identical results for any ``jobs`` (one seed per candidate derived from ``seed``); ``dask`` = a scheduler
    address or ``"local"`` runs the same fan-out on a Dask cluster. The hyper-parameters are the model's
    (recorded by ``init``), replaced by a ``preset``'s when one is named, with ``hyper`` on top.

    Each finished candidate is kept in ``.OUT.partial/`` beside ``out`` until the whole output is written;
    ``resume=True`` reuses those of an interrupted run with the same inputs and settings (the results equal
    an uninterrupted run's).
    """
    from itmcd_cli.learn import corrections
    from itmcd_cli.progress import Progress

    if jobs < 1:
        raise ItmcdError(f"must be >= 1, got {jobs}", where="--jobs")
    cands = corrections.candidates(max_new)
    mpath = _model_file(model)
    m = read_model(mpath)
    if preset is not None or hyper:
        base = get_preset(preset).hyper if preset is not None else m.hyper
        m = m.with_(hyper={**base, **parse_hyper(hyper)})
        check_likelihood(m, str(mpath))
    p, c = read_demoset(Path(prior)), read_demoset(Path(corrective))
    corrections.check_inputs(m, p, c)
    check_output(Path(out), force=force)
    notes = []
    trained = {t.get("sha256") for t in m.trained_on}
    if trained and p.sha256 not in trained:
        notes.append(f"--prior {prior} is not a demo set {mpath} was trained on (its sha256 {p.sha256[:12]}... is not "
                     "in the model's trained_on); the candidates are fitted on it all the same")
    progress = Progress(quiet=quiet).candidates(len(cands))
    key = {"model": sha256_file(mpath), "prior": p.sha256, "corrective": c.sha256, "seed": seed,
           "max_new": max_new, "hyper": m.hyper}
    from itmcd_cli.io.candidates import Partial

    partial = Partial(Path(out), key)
    done = partial.load() if resume else partial.start()
    results, heldout = corrections.correct(m, p, c, max_new, seed=seed, jobs=jobs, dask=dask, progress=progress,
                                           done=done, on_result=partial.save)
    prov = provenance([mpath, Path(prior), Path(corrective)], command=_cmd(command, "correct"), seed=seed,
                      hyper=m.hyper)
    with output_dir(Path(out), force=force) as tmp:
        corrections.write_candidates(tmp, m, {"path": str(mpath), "sha256": sha256_file(mpath)}, p, c, results,
                                     max_new=max_new, seed=seed, prov=prov, heldout_flagged=heldout)
    partial.remove()
    return CorrectResult(Path(out), [entry for _, entry in results], notes, heldout)


# ---------------------------------------------------------------- select


@dataclass(frozen=True)
class SelectResult:
    out: Path
    criterion: str
    selected: str
    margin: float             # score of the runner-up minus the selected one's (inf with one model)
    runner_up: str | None
    table: object             # itmcd_cli.select.selection.Table: loglik, k, scores under every criterion
    models: list[Model]
    tables: dict = field(default_factory=dict)   # the same scores under every penalty (PENALTIES)
    warnings: list[str] = field(default_factory=list)

    @property
    def model_path(self) -> Path:
        return self.out / "selected" / "model.yaml"

    @property
    def model(self) -> Model:
        return next(m for m in self.models if m.name == self.selected)

    def markdown(self) -> str:
        from itmcd_cli.select.selection import markdown

        return markdown(self.table, self.criterion)

    def decision_lines(self) -> list[str]:
        from itmcd_cli.select.selection import decision_lines

        return decision_lines(self.table, self.criterion, self.models)


def select(demos: PathLike, *, out: PathLike, candidates: PathLike | None = None, models: Sequence[PathLike] = (),
           preset: str | None = None, criterion: str | None = None, penalty: str | None = None,
           force: bool = False, command: str | None = None) -> SelectResult:
    """Score every model (the candidates of a ``correct`` output and/or model files) with Viterbi under its
    FSA on ``demos``; write the tables and the selected model; the lowest ``criterion`` (aic | bic | mixed) wins.
    ``penalty``: ``"paper"`` is eq. 12's k; ``"refit"`` also counts existing nodes' parameters refitted on
    these demos. Both default to the ``preset``'s (``recommended``: mixed, refit; ``paper``: aic, paper)."""
    from itmcd_cli.select import selection

    conf = get_preset(preset)
    criterion = criterion or conf.criterion
    penalty = penalty or conf.penalty
    if criterion not in selection.CRITERIA:
        raise ItmcdError(f"expected one of {', '.join(selection.CRITERIA)}, got {criterion!r}", where="--criterion")
    if penalty not in selection.PENALTIES:
        raise ItmcdError(f"expected one of {', '.join(selection.PENALTIES)}, got {penalty!r}", where="--penalty")
    all_models, fitted_on = selection.load_candidates(Path(candidates)) if candidates else ([], None)
    all_models += [read_model(_model_file(p)) for p in models]
    if not all_models:
        raise ItmcdError("give --candidates DIR and/or --model FILE", where="select")
    ds = read_demoset(Path(demos))
    if not ds.demos:
        raise ItmcdError("no demos", where=f"{demos}/manifest.yaml", field="$.demos")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        tables = selection.score_tables(all_models, ds, f"{demos}/manifest.yaml")
    notes = []
    if fitted_on is not None and fitted_on["sha256"] != ds.sha256:
        notes.append(f"--demos {demos} is not the corrective set the candidates in {candidates} were fitted on "
                     f"({fitted_on['path']}): the refit penalty then does not apply (no parameters were refitted "
                     "on these demos, and mixed counts no parameters as learned from them)")
    table = tables[penalty]
    check_output(Path(out), force=force)
    inputs = [Path(demos), *([Path(candidates)] if candidates else []), *map(Path, models)]
    prov = provenance(inputs, command=_cmd(command, "select"), criterion=criterion, penalty=penalty)
    with output_dir(Path(out), force=force) as tmp:
        selection.write_selection(tmp, table, all_models, criterion)
        (tmp / "provenance.json").write_text(json.dumps(prov, indent=2) + "\n")
    chosen, margin, runner = table.decision(criterion)
    notes += selection.extrapolation_lines(table, chosen)
    return SelectResult(Path(out), criterion, chosen, margin, runner, table, all_models, tables, notes)


def write_views(folder: PathLike, model: Model, formats: Sequence[str], stem: str = "model") -> list[str]:
    """The FSA views of ``formats`` (dot, svg, png, yaml) as ``folder/STEM.*``; returns notes."""
    from itmcd_cli.io import export

    return export.write_views(Path(folder), model, list(formats), stem=stem)


def read_candidates(folder: PathLike) -> list[Model]:
    """The ``no-update`` model and every candidate of a ``correct`` output folder."""
    from itmcd_cli.select.selection import load_candidates

    return load_candidates(Path(folder))[0]


def read_scores(path: PathLike):
    """The :class:`~itmcd_cli.select.selection.Table` a ``select`` wrote to ``scores.csv`` (``.decision(crit)``)."""
    from itmcd_cli.select.selection import read_scores_csv

    return read_scores_csv(Path(path))


def plot(*, out: PathLike, demos: PathLike, model: PathLike | None = None, select_dir: PathLike | None = None,
         formats: Sequence[str] | str = ("png",), title: str | None = None, force: bool = False) -> list[Path]:
    """Pictures (matplotlib, ``pip install 'itmcd[plots]'``) in a new folder ``out``: per demo of ``demos``,
    ``timeline_<demo>.<fmt>``, its segmentation under ``model`` (or, given ``select_dir``, the selected
    model) with the step labels when the demos have them; for a ``select`` output also ``scores.<fmt>``, the
    summed score per model. Returns the files written."""
    if isinstance(formats, str):
        formats = [f.strip() for f in formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "svg")]
    if bad or not formats:
        raise ItmcdError(f"expected png and/or svg, got {','.join(formats) or '(none)'}", where="--format")
    if (model is None) == (select_dir is None):
        raise ItmcdError("give --model M or --select DIR (one of them)", where="plot")
    m = read_model(_model_file(model) if model is not None else Path(select_dir) / "selected" / "model.yaml")
    ds = read_demoset(Path(demos))
    with output_dir(Path(out), force=force) as tmp:
        names = _draw(tmp, m, ds, None if select_dir is None else Path(select_dir), formats, title)
    return [Path(out) / n for n in names]


def plot_selection(select_dir: PathLike, *, demos: PathLike, title: str | None = None) -> list[Path]:
    """The pictures of :func:`plot` for a ``select`` output, added to its folder (PNG)."""
    d = Path(select_dir)
    names = _draw(d, read_model(d / "selected" / "model.yaml"), read_demoset(Path(demos)), d, ["png"], title)
    return [d / n for n in names]


def _draw(folder: Path, m: Model, ds: DemoSet, select_dir: Path | None, formats, title) -> list[str]:
    from itmcd_cli.io import plots
    from itmcd_cli.io.export import write_views
    from itmcd_cli.select.scoring import score_model

    names = []
    if select_dir is not None:
        for fmt in formats:
            names.append(f"scores.{fmt}")
            plots.score_bars(select_dir / "scores.csv", folder / names[-1], title or select_dir.name)
        # the selected FSA beside the one it corrected (when Graphviz is installed; the .dot files always)
        base = (m.provenance.get("base_model") or {}).get("path")
        pairs = [("fsa_selected", m)] + ([("fsa_initial", read_model(Path(base)))] if base and Path(base).exists()
                                         else [])
        for stem, fsa_model in pairs:
            write_views(folder, fsa_model, ["dot", *formats], stem=stem)
            names += [f"{stem}.{ext}" for ext in ("dot", *formats) if (folder / f"{stem}.{ext}").exists()]
    for demo, s in zip(ds.demos, score_model(m, ds).demos, strict=True):
        for fmt in formats:
            names.append(f"timeline_{demo.id}.{fmt}")
            plots.timeline(m, demo, s.path, folder / names[-1], f"{m.name} on {demo.id}", label_names=ds.label_names)
    return names


# ---------------------------------------------------------------- export


@dataclass(frozen=True)
class ExportResult:
    out: Path
    files: list[Path]
    warnings: list[str]  # e.g. "svg not written: Graphviz 'dot' not found (apt install graphviz)"


def export(model: PathLike | Model, *, out: PathLike, formats: Sequence[str] | str = ("yaml", "dot", "svg"),
           force: bool = False, command: str | None = None) -> ExportResult:
    """The FSA's structure as YAML and Graphviz dot (svg/png rendered by Graphviz's ``dot`` when installed)."""
    from itmcd_cli.io.export import export_model

    if isinstance(formats, str):
        formats = [f.strip() for f in formats.split(",") if f.strip()]
    m = model if isinstance(model, Model) else read_model(_model_file(model))
    warnings = export_model(m, Path(out), list(formats), force=force, command=_cmd(command, "export"))
    return ExportResult(Path(out), sorted(p for p in Path(out).iterdir()), warnings)


# ---------------------------------------------------------------- simulated domains


def simulate(domain: str, variant: str, *, n: int, seed: int, out: PathLike, fmt: str = "mcap",
             force: bool = False) -> Path:
    """Record ``n`` demos of a simulated domain (``blocksort`` scenario such as ``red-left``, ``pour`` lid
    ``open``/``closed``, or ``push`` scenario such as ``alice`` or ``bob-press``) as ROS 2 MCAP (or CSV)
    files with the mapping that ingests them."""
    from itmcd_cli.sim import DOMAINS, write_dataset

    if domain not in DOMAINS:
        raise ItmcdError(f"unknown domain {domain!r}; known: {', '.join(DOMAINS)}", where="sim")
    if fmt not in ("mcap", "csv"):
        raise ItmcdError(f"expected mcap or csv, got {fmt!r}", where="--format")
    try:
        episodes = DOMAINS[domain].generate(variant, n, seed)
    except ValueError as exc:
        raise ItmcdError(str(exc), where="--lid" if domain == "pour" else "--scenario") from None
    with output_dir(Path(out), force=force) as tmp:
        write_dataset(tmp, episodes, domain=domain, fmt=fmt)
    return Path(out)


# ---------------------------------------------------------------- online tracking and closed-loop execution


@dataclass(frozen=True)
class TrackResult:
    """The tracker over each demo of a source: ``tracks[i]`` (:class:`itmcd_cli.model.tracking.Track`) for
    ``demos[i]``; ``viterbi_agreement[i]``: share of steps whose filtered most probable phase is the offline
    Viterbi path's."""

    model: Model
    demos: list[Demo]
    tracks: list
    viterbi_agreement: list[float]

    @property
    def min_steps(self) -> int:
        """The model's minimum phase in steps, as the filter and the Viterbi paths used it."""
        from itmcd_cli.model.starhmm import model_min_steps

        return model_min_steps(self.model)

    def rows(self):
        """One dict per step: demo, t (step index), time (s, of s_t), phase (node id), name, p (its filtered
        probability), predicted (node id of the predictive argmax), filtered / predicted / term (per node,
        node order), loglik (log p(step | past)), leverage (of the step under the phase's dynamics: > 1, the
        node extrapolates; None without the fit's V)."""
        ids = [nd.id for nd in self.model.nodes]
        names = [nd.name for nd in self.model.nodes]
        for demo, tr, h in zip(self.demos, self.tracks, self.leverage, strict=True):
            for t in range(tr.phase.shape[0]):
                ph = int(tr.phase[t])
                yield {"demo": demo.id, "t": t, "time": float(demo.t[t]),
                       "phase": ids[ph] if ph >= 0 else None, "name": names[ph] if ph >= 0 else None,
                       "p": float(tr.filtered[t, ph]) if ph >= 0 else None,
                       "predicted": ids[int(np.nanargmax(tr.predicted[t]))] if ph >= 0 else None,
                       "filtered": [float(x) for x in tr.filtered[t]],
                       "predicted_p": [float(x) for x in tr.predicted[t]],
                       "term": [float(x) for x in tr.term[t]], "loglik": float(tr.loglik[t]),
                       "leverage": None if np.isnan(h[t]) else float(h[t])}

    @cached_property
    def leverage(self) -> list[np.ndarray]:
        """Per demo, each step's leverage under its filtered phase's dynamics, (N,), NaN where unknown
        (:func:`itmcd_cli.model.starhmm.path_leverage`)."""
        from itmcd_cli.model.starhmm import path_leverage

        return [path_leverage(self.model.nodes, d.states[:-1], d.actions[:-1], tr.phase)
                for d, tr in zip(self.demos, self.tracks, strict=True)]

    def lines(self) -> list[str]:
        from itmcd_cli.model.starhmm import hyper_of

        d = self.min_steps
        paths = (f"paths whose phases last >= {d} steps (min_phase {float(hyper_of(self.model)['min_phase']):g} s)"
                 if d > 1 else "every path")
        out = [f"{self.model.name}: {self.model.kappa} phases, tracked over {paths}"]
        names = [nd.name for nd in self.model.nodes]
        for r in self.rows():
            if r["phase"] is None:
                out.append(f"{r['demo']} {r['t']:>5} {r['time']:8.2f}s  lost (no phase explains the data)")
                continue
            i = names.index(r["name"])
            pred = names[[nd.id for nd in self.model.nodes].index(r["predicted"])]
            far = "  extrapolating" if r["leverage"] is not None and r["leverage"] > 1.0 else ""
            out.append(f"{r['demo']} {r['t']:>5} {r['time']:8.2f}s  {r['name']:<12} p {r['p']:.3f}  "
                       f"predicted {pred:<12} term {r['term'][i]:.3f}  loglik {r['loglik']:9.2f}{far}")
        for demo, agree, h in zip(self.demos, self.viterbi_agreement, self.leverage, strict=True):
            far = "" if np.isnan(h).all() else (f"; the phase's node extrapolates (leverage > 1) on "
                                                f"{100 * np.mean(h > 1.0):.1f}%")
            out.append(f"{demo.id}: filtered phase = offline Viterbi on {100 * agree:.1f}% of steps{far}")
        return out


def track(model: PathLike | Model, source: PathLike, *, mapping: PathLike | None = None) -> TrackResult:
    """Replay demos through the online tracker (:class:`itmcd_cli.model.tracking.Tracker`): ``source`` a demo
    set folder, or a recording (MCAP, bag, CSV, HDF5) read with ``mapping`` as ``ingest`` would."""
    from itmcd_cli.model.starhmm import fsa_structure, prepare, viterbi
    from itmcd_cli.model.task import check_demos
    from itmcd_cli.model.tracking import Tracker

    m = model if isinstance(model, Model) else read_model(_model_file(model))
    src = Path(source)
    if src.is_dir() and (src / "manifest.yaml").exists():
        ds, where = read_demoset(src), f"{src}/manifest.yaml"
    else:
        if mapping is None:
            raise ItmcdError("a recording needs --mapping MAP (or give a demo set folder)", where=str(src))
        from itmcd_cli.ingest.source import read_demos

        ds, _ = read_demos([src], Path(mapping))
        where = str(mapping)
    check_demos(m, ds, where)
    demos = [d for d in ds.demos if d.steps >= 2]
    tracker = Tracker(m)
    tracks = [tracker.replay(d.states, d.actions) for d in demos]
    # the model's segmentation of the demos (as `score`: the emission it scores them with), every phase at
    # least min_phase long, as the tracker's paths
    paths = viterbi(m.nodes, fsa_structure(m), prepare(m, demos, scoring=tracker.demonstrated),
                    [tracker.filter.d] * len(demos)) if demos else []
    agree = [float(np.mean(tr.phase == p)) for tr, (p, _) in zip(tracks, paths, strict=True)]
    return TrackResult(m, demos, tracks, agree)


@dataclass(frozen=True)
class RolloutResult:
    out: Path
    report: dict
    episodes: list
    warnings: list[str]

    @property
    def success_rate(self) -> float:
        return float(self.report["success_rate"])


def _phase_runs(m: Model, phase: np.ndarray) -> list[dict]:
    runs = []
    for i, p in enumerate(phase):
        if i == 0 or phase[i - 1] != p:
            runs.append({"node": int(m.nodes[p].id), "name": m.nodes[p].name, "steps": 0})
        runs[-1]["steps"] += 1
    return runs


def rollout(model: PathLike, *, scenario: str, n: int, seed: int, out: PathLike, sim: str = "blocksort",
            stochastic: bool = False, time_limit_s: float = 40.0, demos: PathLike | None = None,
            lost_margin: float = LOST_MARGIN, raw_actions: bool = False, pictures: bool = True, force: bool = False,
            command: str | None = None) -> RolloutResult:
    """Execute a model in a simulated environment ``n`` times (episode seeds ``seed .. seed + n - 1``): each step the
    tracker's predictive phase acts with its node's controller (its policy unless it has one of its own; its mean;
    ``stochastic``: a draw); an episode ends on success, on the time limit or ``lost`` (:mod:`itmcd_cli.model.execute`).
    The lost threshold is the lowest best-node log emission of any step of ``demos`` (default: the demo sets the model
    was trained on, when they can be read), in sample or with each demo left out of its nodes' fit
    (:func:`itmcd_cli.model.execute.lost_calibration`), minus ``lost_margin`` nats; without demos only impossible steps
    are lost. The same demos give the executed actions' limits
    (:class:`itmcd_cli.model.execute.ActionLimits`:
    each channel clipped to its training range, binary 0/1 channels thresholded at 0.5; ``raw_actions``: the
    policy's output as it is). Writes ``out/report.json`` (schemas/rollout.schema.json), per episode
    ``episode_<seed>.npz`` (states, actions, phase) and ``timeline_<seed>.png``."""
    from itmcd_cli.io.files import validate
    from itmcd_cli.model.execute import ActionLimits, execute, lost_calibration
    from itmcd_cli.model.task import check_demos
    from itmcd_cli.sim.env import ENVIRONMENTS

    mpath = _model_file(model)
    m = read_model(mpath)
    if sim not in ENVIRONMENTS:
        raise ItmcdError(f"unknown environment {sim!r}; known: {', '.join(ENVIRONMENTS)}", where="--sim")
    if n < 1:
        raise ItmcdError(f"must be >= 1, got {n}", where="--n")
    if not time_limit_s > 0:
        raise ItmcdError(f"must be > 0, got {time_limit_s}", where="--time-limit")
    env = ENVIRONMENTS[sim](time_limit_s)
    try:
        env.check_scenario(scenario)
    except ValueError as exc:
        raise ItmcdError(str(exc), where="--scenario") from None
    for what, mine, theirs in (("state", m.state_names, env.state_names), ("action", m.action_names,
                                                                           env.action_names)):
        if tuple(mine) != tuple(theirs):
            raise ItmcdError(f"{what} names {list(mine)} differ from the {sim} environment's {list(theirs)}",
                             where=str(mpath), field=f"$.{what}_names")
    if m.rate_hz is not None and not np.isclose(float(m.rate_hz), env.rate_hz):
        raise ItmcdError(f"the model was trained at {m.rate_hz:g} Hz, the {sim} environment steps at "
                         f"{env.rate_hz:g} Hz", where=str(mpath), field="$.rate_hz")
    for i, nd in enumerate(m.nodes):
        if nd.acting is None:
            raise ItmcdError(f"node {nd.name!r} has no policy: it cannot act", where=str(mpath),
                             field=f"$.nodes[{i}].policy")
    check_output(Path(out), force=force)
    notes, sets = [], []
    if demos is not None:
        sets = [Path(demos)]
    else:
        sets = [Path(t["path"]) for t in m.trained_on if t.get("path") and (Path(t["path"]) / "manifest.yaml").exists()]
    threshold, limits = -np.inf, None
    if sets:
        train = []
        for p in sets:
            ds = read_demoset(p)
            check_demos(m, ds, f"{p}/manifest.yaml")
            train += [d for d in ds.demos if d.steps >= 2]
        threshold = lost_calibration(m, train) - float(lost_margin)
        if not raw_actions:
            limits = ActionLimits.of((d.actions for d in train), m)
    else:
        notes.append("no training demos to calibrate 'lost' (give --demos SET): only impossible steps end an "
                     "episode as lost" + ("" if raw_actions else ", and actions are executed unclipped and "
                                          "unthresholded"))
    seeds = list(range(int(seed), int(seed) + int(n)))
    eps = execute(m, env, scenario, seeds, stochastic=stochastic, lost_threshold=threshold, limits=limits)
    episodes = []
    for ep in eps:
        entry = {"seed": ep.seed, "success": ep.success, "steps": ep.steps, "end": ep.end, "lost_at": ep.lost_at,
                 "phases": _phase_runs(m, ep.phase)}
        if pictures:
            entry["timeline"] = f"timeline_{ep.seed}.png"
        episodes.append(entry)
    ends = {e: sum(ep.end == e for ep in eps) for e in ("success", "timeout", "lost")}
    prov = provenance([mpath, *sets], command=_cmd(command, "rollout"), seed=seed)
    report = {"format": "itmcd.rollout/1", "success_rate": ends["success"] / len(eps),
              "model": {"name": m.name, "path": str(mpath), "sha256": sha256_file(mpath)}, "sim": sim,
              "scenario": scenario, "stochastic": bool(stochastic), "time_limit_s": float(time_limit_s),
              "lost_threshold": float(threshold) if np.isfinite(threshold) else None,
              "action_limits": limits.to_dict(m.action_names) if limits is not None else None, "ends": ends,
              "episodes": episodes, "provenance": prov}
    validate(report, "rollout", "report.json")
    with output_dir(Path(out), force=force) as tmp:
        (tmp / "report.json").write_text(json.dumps(report, indent=2) + "\n")
        for ep in eps:
            np.savez_compressed(tmp / f"episode_{ep.seed}.npz", states=ep.states, actions=ep.actions,
                                phase=np.array([m.nodes[p].id for p in ep.phase], dtype=np.int64),
                                max_log_emit=ep.max_log_emit)
        if pictures:
            from itmcd_cli.io import plots

            for ep in eps:
                demo = Demo(f"{scenario}_{ep.seed}", np.arange(ep.states.shape[0]) / env.rate_hz, ep.states,
                            ep.actions)
                plots.timeline(m, demo, [m.nodes[p].id for p in ep.phase], tmp / f"timeline_{ep.seed}.png",
                               f"{m.name} on {scenario}, seed {ep.seed}: {ep.end} after {ep.steps} steps")
    return RolloutResult(Path(out), report, eps, notes)
