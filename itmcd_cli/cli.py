"""The command line: parses options, calls the library, prints, maps errors to exit codes.

Exit codes: 0 success, 2 bad input or usage (one line naming the file and field), 1 internal failure.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from itmcd_cli.errors import ItmcdError

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="ITMCD: correct a learned task model (an FSA of motion primitives) from a few corrective "
    "demonstrations. Stages: ingest -> init -> correct -> select -> export.",
)
sim_app = typer.Typer(no_args_is_help=True, help="Simulated domains of the paper's experiments.")
app.add_typer(sim_app, name="sim")

# ---------------------------------------------------------------- shared option types

Force = Annotated[bool, typer.Option("--force", help="Overwrite an existing output.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar on stderr.")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of every random choice.")]
ModelOpt = Annotated[Path, typer.Option("--model", "-m", help="Model file (model.yaml).")]
DemosOpt = Annotated[Path, typer.Option("--demos", "-d", help="Demo set folder.")]
OutOpt = Annotated[Path, typer.Option("--out", "-o", help="Output folder (written atomically).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")]


class Criterion(str, Enum):
    aic = "aic"
    bic = "bic"
    mixed = "mixed"


class Penalty(str, Enum):
    paper = "paper"
    refit = "refit"


def fail(message: str, code: int = 2) -> None:
    typer.echo(f"itmcd: error: {message}", err=True)
    raise typer.Exit(code)


def guarded(fn):
    """Run a command body: ItmcdError -> one line and exit 2; anything else -> one line and exit 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ItmcdError as exc:
            fail(str(exc), 2)
        except KeyboardInterrupt:
            fail("interrupted", 130)
        except typer.Exit:
            raise
        except Exception as exc:  # internal failure: say so, traceback only on request
            if os.environ.get("ITMCD_DEBUG"):
                raise
            fail(f"internal error: {exc.__class__.__name__}: {exc} (set ITMCD_DEBUG=1 for a traceback)", 1)

    return wrapper


def parse_hyper(text: str) -> dict:
    """``--hyper`` JSON: keys of the model's hyper-parameters (starhmm.DEFAULT_HYPER)."""
    from itmcd_cli.starhmm import DEFAULT_HYPER

    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ItmcdError(f"not valid JSON ({exc.msg})", where="--hyper") from None
    if not isinstance(doc, dict):
        raise ItmcdError("expected a JSON object", where="--hyper")
    unknown = sorted(set(doc) - set(DEFAULT_HYPER))
    if unknown:
        raise ItmcdError(f"unknown key {unknown[0]!r}; known: {', '.join(DEFAULT_HYPER)}", where="--hyper")
    return doc


def echo_json(obj: object) -> None:
    typer.echo(json.dumps(obj, indent=2, allow_nan=True))


# ---------------------------------------------------------------- commands


@app.command("score")
@guarded
def score_cmd(model: ModelOpt, demos: DemosOpt, json_out: JsonOpt = False) -> None:
    """Log-likelihoods, Viterbi paths, k and AIC of a model on a demo set.

    Example: itmcd score --model data/example/model.yaml --demos data/example/demos
    """
    from itmcd_cli import scoring
    from itmcd_cli.formats import read_demoset
    from itmcd_cli.model import read_model

    m = read_model(model)
    ds = read_demoset(demos)
    result = scoring.score_model(m, ds, model_path=str(model), demos_path=str(demos))
    if json_out:
        echo_json(result.to_json())
    else:
        typer.echo(result.to_text())


@app.command("export")
@guarded
def export_cmd(
    model: ModelOpt,
    out: OutOpt,
    fmt: Annotated[str, typer.Option("--format", help="Comma-separated: yaml,dot,svg,png.")] = "yaml,dot,svg",
    force: Force = False,
) -> None:
    """Write the FSA's structure as YAML and Graphviz dot (svg/png when Graphviz is installed).

    Example: itmcd export --model data/example/model.yaml --out out/export --format yaml,dot,svg
    """
    from itmcd_cli import export
    from itmcd_cli.model import read_model

    formats = [f.strip() for f in fmt.split(",") if f.strip()]
    m = read_model(model)
    notes = export.export_model(m, out, formats, force=force)
    for line in notes:
        typer.echo(line, err=True)
    typer.echo(f"wrote {out}")


@app.command("inspect")
@guarded
def inspect_cmd(
    src: Annotated[Path, typer.Argument(help="An .mcap file, a rosbag2 folder, or a .csv file.")],
    json_out: JsonOpt = False,
) -> None:
    """Channels, schemas, counts, rates and numeric field paths of a recording (columns of a CSV).

    Example: itmcd inspect data/sample/red_000.mcap
    """
    from itmcd_cli import ingest

    info = ingest.inspect_source(src)
    if json_out:
        echo_json(info)
    else:
        typer.echo(ingest.format_inspect(info))


@app.command("ingest")
@guarded
def ingest_cmd(
    sources: Annotated[list[Path], typer.Argument(help="Recordings: .mcap files, rosbag2 folders, .csv files.")],
    mapping: Annotated[Path, typer.Option("--mapping", help="Mapping YAML (schemas/mapping.schema.json).")],
    out: OutOpt,
    strict: Annotated[bool, typer.Option("--strict", help="Refuse damaged recordings instead of salvaging.")] = False,
    quiet: Quiet = False,
    force: Force = False,
) -> None:
    """Turn recordings into a demo set, one demo per source, resampled onto the mapping's clock.

    Example: itmcd ingest data/sample/red_000.mcap --mapping data/sample/mapping.yaml --out out/demos
    """
    from itmcd_cli import ingest

    result = ingest.ingest(sources, mapping, out, strict=strict, quiet=quiet, force=force)
    for line in result.warnings:
        typer.echo(f"itmcd: warning: {line}", err=True)
    typer.echo(f"wrote {out}: {len(result.demoset.demos)} demos")


@app.command("correct")
@guarded
def correct_cmd(
    model: ModelOpt,
    prior: Annotated[Path, typer.Option("--prior", help="Demo set the model was trained on.")],
    corrective: Annotated[Path, typer.Option("--corrective", help="Demo set of corrective demonstrations.")],
    max_new: Annotated[int, typer.Option("--max-new", "-K", help="Largest number of new nodes K (4K+3 candidates).")],
    out: OutOpt,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Candidates fitted in parallel processes.")] = 1,
    dask: Annotated[str | None, typer.Option("--dask", help="Dask scheduler ADDRESS, or 'local'.")] = None,
    seed: Seed = 0,
    quiet: Quiet = False,
    force: Force = False,
) -> None:
    """Fit every candidate correction (node modification, K new nodes, edge addition) with EM.

    Example: itmcd correct --model M/model.yaml --prior prior --corrective corr --max-new 2 --out cands -j 2
    """
    from itmcd_cli import corrections
    from itmcd_cli.formats import output_dir, provenance, read_demoset, sha256_file
    from itmcd_cli.model import read_model
    from itmcd_cli.progress import Progress

    if jobs < 1:
        raise ItmcdError(f"must be >= 1, got {jobs}", where="--jobs")
    cands = corrections.candidates(max_new)
    m = read_model(model)
    p, c = read_demoset(prior), read_demoset(corrective)
    corrections.check_inputs(m, p, c)
    if out.exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(out))
    mpath = model / "model.yaml" if model.is_dir() else model
    prog = Progress(len(cands), quiet=quiet)
    results = corrections.correct(m, p, c, max_new, seed=seed, jobs=jobs, dask=dask, progress=prog)
    prov = provenance([mpath, prior, corrective], seed=seed)
    with output_dir(out, force=force) as tmp:
        corrections.write_candidates(tmp, m, {"path": str(mpath), "sha256": sha256_file(mpath)}, p, c, results,
                                     max_new=max_new, seed=seed, prov=prov)
    for _, entry in results:
        typer.echo(f"{entry['name']:<16} nodes {len(entry['nodes']):>2}  edges {len(entry['edges']):>2}  "
                   f"EM {entry['em']['iterations']:>3} it  loglik {entry['em']['loglik']:.2f}")
    typer.echo(f"wrote {out}: {len(results)} candidates + no-update")


@app.command("select")
@guarded
def select_cmd(
    demos: DemosOpt,
    out: OutOpt,
    candidates: Annotated[Path | None, typer.Option("--candidates", "-c", help="Output folder of `correct`.")] = None,
    models: Annotated[list[Path] | None, typer.Option("--model", "-m", help="Model file(s) to compare.")] = None,
    criterion: Annotated[Criterion, typer.Option(
        "--criterion", help="aic, bic, or mixed (AIC for the parameters a model brought, BIC for those learned "
                            "from these demos).")] = Criterion.aic,
    penalty: Annotated[Penalty, typer.Option("--penalty", help="paper: k of eq. 12; refit: also count existing "
                                             "nodes' parameters refitted on these demos.")] = Penalty.refit,
    force: Force = False,
) -> None:
    """Score models with Viterbi under their FSA and pick the lowest AIC (or BIC).

    Example: itmcd select --candidates cands --demos corr --out sel
    """
    from itmcd_cli import selection
    from itmcd_cli.formats import output_dir, provenance, read_demoset
    from itmcd_cli.model import read_model

    all_models = selection.load_candidates(candidates) if candidates else []
    all_models += [read_model(p) for p in (models or [])]
    if not all_models:
        raise ItmcdError("give --candidates DIR and/or --model FILE", where="select")
    ds = read_demoset(demos)
    if not ds.demos:
        raise ItmcdError("no demos", where=f"{demos}/manifest.yaml", field="$.demos")
    table = selection.score_table(all_models, ds, f"{demos}/manifest.yaml", penalty=penalty.value)
    if out.exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(out))
    with output_dir(out, force=force) as tmp:
        selection.write_selection(tmp, table, all_models, criterion.value)
        inputs = [demos, *([candidates] if candidates else []), *(models or [])]
        (tmp / "provenance.json").write_text(json.dumps(
            provenance(inputs, criterion=criterion.value, penalty=penalty.value), indent=2) + "\n")
    typer.echo(selection.markdown(table, criterion.value), nl=False)
    for line in selection.decision_lines(table, criterion.value):
        typer.echo(line)


class Method(str, Enum):
    user = "user"
    gmm = "gmm"


@app.command("init")
@guarded
def init_cmd(
    demos: DemosOpt,
    name: Annotated[str, typer.Option("--name", help="Model name (shown in AIC tables).")],
    out: OutOpt,
    method: Annotated[Method, typer.Option("--method", help="user: one node per task-spec step; gmm: automated "
                                           "(an (s, a) GMM segments the demos).")] = Method.user,
    task: Annotated[Path | None, typer.Option("--task", help="Task spec YAML (schemas/task.schema.json).")] = None,
    components: Annotated[str, typer.Option("--components", help="gmm: number of GMM components, or 'auto' "
                                            "(BIC over 2..12).")] = "auto",
    min_duration: Annotated[float | None, typer.Option("--min-duration", help="gmm: shortest segment in seconds "
                                                      "(default 0.3).")] = None,
    structure: Annotated[str, typer.Option("--structure", help="gmm: transitions EM may use, 'all' (paper) or "
                                           "'forward' (left to right: the FSA has no loop).")] = "all",
    unrolled: Annotated[bool, typer.Option("--unrolled", help="gmm: each occurrence of a GMM component in a demo "
                                           "is its own segment type.")] = False,
    no_refine: Annotated[bool, typer.Option("--no-refine", help="Skip the EM fine-tuning.")] = False,
    hyper: Annotated[str, typer.Option("--hyper", help='JSON of hyper-parameters, e.g. \'{"ridge": 0.01}\'.')] = "{}",
    seed: Seed = 0,
    force: Force = False,
) -> None:
    """Build an initial model from demonstrations (writes OUT/model.yaml).

    Example: itmcd init --method user --demos demos --task task.yaml --name R --out models/R

    Example: itmcd init --method gmm --demos demos --components auto --name G --out models/G
    """
    import numpy as np

    from itmcd_cli.formats import output_dir, provenance, read_demoset
    from itmcd_cli.model import write_model

    if method == Method.gmm:
        from itmcd_cli.init_gmm import parse_components, run_init

        run_init(demos, name, out, parse_components(components), min_duration, seed=seed, force=force, echo=typer.echo,
                 hyper=parse_hyper(hyper), structure=structure, unrolled=unrolled)
        return
    if task is None:
        raise ItmcdError("--method user needs --task SPEC", where="--task")
    from itmcd_cli.init_user import init_user, read_task

    spec = read_task(task)
    ds = read_demoset(demos)
    if out.exists() and not force:
        raise ItmcdError("already exists (use --force to overwrite)", where=str(out))
    model, notes, summary = init_user(ds, spec, name, rng=np.random.default_rng(seed), refine=not no_refine,
                                      hyper=parse_hyper(hyper), where=f"{demos}/manifest.yaml")
    model = model.with_(provenance=provenance([demos, task], seed=seed, method=method.value,
                                              refine=summary or None))
    for line in notes:
        typer.echo(f"itmcd: warning: {line}", err=True)
    with output_dir(out, force=force) as tmp:
        write_model(tmp / "model.yaml", model)
    typer.echo(f"wrote {out}/model.yaml: {model.kappa} nodes, {len(model.edges)} edges"
               + (f", EM {summary['iterations']} iterations" if summary else ""))


class SimFormat(str, Enum):
    mcap = "mcap"
    csv = "csv"


def _sim(domain: str, variant: str, where: str, n: int, seed: int, out: Path, fmt: SimFormat, force: bool) -> None:
    """Generate ``n`` demos of a simulated domain and write them (with their mapping) atomically."""
    from itmcd_cli.formats import output_dir
    from itmcd_cli.sim import DOMAINS, write_dataset

    try:
        episodes = DOMAINS[domain].generate(variant, n, seed)
    except ValueError as exc:
        raise ItmcdError(str(exc), where=where) from None
    with output_dir(out, force=force) as tmp:
        write_dataset(tmp, episodes, domain=domain, fmt=fmt.value)
    typer.echo(f"wrote {out}: {len(episodes)} {domain} recordings ({fmt.value}) and mapping.yaml")


SimN = Annotated[int, typer.Option("--n", "-n", min=1, help="Number of demonstrations.")]
SimFmt = Annotated[SimFormat, typer.Option("--format", help="mcap (ROS 2) or csv.")]


@sim_app.command("blocksort")
@guarded
def sim_blocksort_cmd(
    scenario: Annotated[str, typer.Option("--scenario", help="<colour>[-left|-right][-held], e.g. red, red-left.")],
    out: OutOpt,
    n: SimN = 1,
    seed: Seed = 0,
    fmt: SimFmt = SimFormat.mcap,
    force: Force = False,
) -> None:
    """Block sorting (paper §V-A): a scripted mouse demonstrator sorts blocks into bins.

    Example: itmcd sim blocksort --scenario red --n 4 --seed 0 --out rec/red
    """
    _sim("blocksort", scenario, "--scenario", n, seed, out, fmt, force)


@sim_app.command("pour")
@guarded
def sim_pour_cmd(
    lid: Annotated[str, typer.Option("--lid", help="open or closed.")],
    out: OutOpt,
    n: SimN = 1,
    seed: Seed = 0,
    fmt: SimFmt = SimFormat.mcap,
    force: Force = False,
) -> None:
    """Pouring (paper §V-B): a kinesthetic demonstrator (removes the lid, then) pours into a mug.

    Example: itmcd sim pour --lid closed --n 5 --seed 0 --out rec/closed
    """
    _sim("pour", lid, "--lid", n, seed, out, fmt, force)


def main() -> None:
    """Console entry point."""
    try:
        app()
    except BrokenPipeError:  # e.g. `itmcd score ... | head`
        sys.exit(0)
