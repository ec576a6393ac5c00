"""The command line (typer only): parses options, calls :mod:`itmcd_cli.api`, prints, maps errors to exit codes.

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

from itmcd_cli import api
from itmcd_cli.errors import ItmcdError


class _PipelineOrder(typer.core.TyperGroup):
    """``itmcd --help`` lists the commands in pipeline order, not alphabetically."""

    def list_commands(self, ctx):
        return list(self.commands)


app = typer.Typer(
    cls=_PipelineOrder,
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

# ---------------------------------------------------------------- shared option types

Force = Annotated[bool, typer.Option("--force", metavar="", help="Overwrite an existing output.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", metavar="", help="No progress bar on stderr.")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of every random choice.")]
ModelOpt = Annotated[Path, typer.Option("--model", "-m", help="Model file (model.yaml).")]
DemosOpt = Annotated[Path, typer.Option("--demos", "-d", help="Demo set folder.")]
OutOpt = Annotated[Path, typer.Option("--out", "-o", help="Output folder (written atomically).")]
JsonOpt = Annotated[bool, typer.Option("--json", metavar="", help="Print JSON for scripts.")]
HyperOpt = Annotated[list[str] | None, typer.Option(
    "--hyper", help='Hyper-parameters on top of the preset\'s: a JSON object (\'{"ridge": 0.01}\') or KEY=VALUE, '
                    'repeatable; keys: itmcd_cli.model.starhmm.DEFAULT_HYPER.')]


class PresetName(str, Enum):
    recommended = "recommended"
    paper = "paper"


PresetOpt = Annotated[PresetName | None, typer.Option(
    "--preset", help="recommended (default: ridge 0.01, min_phase 1 s, anomaly_margin 50 nats; select by mixed "
                     "with the refit penalty) or paper (the paper's exact settings: ridge 1e-6, no minimum phase, "
                     "no margin; AIC with eq. 12's k).")]


def _name(p: PresetName | None) -> str | None:
    return None if p is None else p.value


class Criterion(str, Enum):
    aic = "aic"
    bic = "bic"
    mixed = "mixed"


class Penalty(str, Enum):
    paper = "paper"
    refit = "refit"
    laplace = "laplace"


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
        except BrokenPipeError:  # the reader went away (`itmcd track ... | head`): stop quietly, as cat does
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(141) from None
        except typer.Exit:
            raise
        except Exception as exc:  # internal failure: say so, traceback only on request
            if _interrupted(exc):  # Ctrl-C inside compiled code surfaces as e.g. SystemError from numba
                fail("interrupted", 130)
            if os.environ.get("ITMCD_DEBUG"):
                raise
            fail(f"internal error: {exc.__class__.__name__}: {exc} (set ITMCD_DEBUG=1 for a traceback)", 1)

    return wrapper


def _interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among the causes or contexts of ``exc``."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def command_line() -> str:
    """The command as typed, for provenance."""
    return " ".join(["itmcd", *sys.argv[1:]])


def version_callback(value: bool) -> None:
    if value:
        from itmcd_cli import __version__

        typer.echo(f"itmcd {__version__}")
        raise typer.Exit()


@app.callback()
def root(version: Annotated[bool, typer.Option("--version", "-V", metavar="", callback=version_callback, is_eager=True,
                                               help="Print the version and exit.")] = False) -> None:
    """ITMCD: correct a learned task model (an FSA of motion primitives) from a few corrective
    demonstrations. Stages: ingest -> init -> correct -> select -> export."""


def candidate_line(entry: dict) -> str:
    """One candidate of ``correct``: its FSA's size, EM's iterations and whether it converged, and for new
    nodes how many anomalous corrective steps seeded them and how many the FSA update kept."""
    em = entry["em"]
    conv = "" if em["converged"] else (" (max_iter, not converged)" if em["iterations"] >= em.get("max_iter", 0)
                                       else " (not converged)")
    line = (f"{entry['name']:<16} nodes {len(entry['nodes']):>2}  edges {len(entry['edges']):>2}  "
            f"EM {em['iterations']:>3} it{conv}  loglik {em['loglik']:.2f}")
    init = entry.get("new_node_init")
    if init:
        line += (f"  new nodes kept {init.get('new_nodes_kept', '?')}/{entry['n_new']}; "
                 f"{init['anomalous_steps']} of {init['corrective_steps']} corrective steps anomalous")
    return line


def warn(lines) -> None:
    for line in lines:
        typer.echo(f"itmcd: warning: {line}", err=True)


def echo_json(obj: object) -> None:
    """JSON on one line (long paths make an indented dump slow and long), written as it is: typer.echo would
    scan it for ANSI codes to strip (~15 ms for a 200,000-step path)."""
    sys.stdout.write(json.dumps(obj, allow_nan=True) + "\n")


# ---------------------------------------------------------------- commands, in pipeline order


@app.command("inspect")
@guarded
def inspect_cmd(
    src: Annotated[Path, typer.Argument(
        help="An .mcap file, a rosbag2 folder (mcap or sqlite3), a ROS 1 .bag file, a .csv file, or an .hdf5 file "
             "(FILE.hdf5#demo_N: one demo).")],
    json_out: JsonOpt = False,
) -> None:
    """Channels, schemas, counts, rates and numeric field paths of a recording (columns of a CSV; demos,
    datasets and MuJoCo sites, bodies, joints of an HDF5 file).

    Reads MCAP, rosbag2 folders (mcap or sqlite3 storage, from metadata.yaml), ROS 1 .bag files and CSV.

    Example: itmcd inspect data/sample/mcap/red_000.mcap
    """
    info = api.inspect(src)
    if json_out:
        echo_json(info)
    else:
        typer.echo(api.format_inspect(info))


@app.command("ingest")
@guarded
def ingest_cmd(
    sources: Annotated[list[Path], typer.Argument(
        help="Recordings: .mcap files, rosbag2 folders, ROS 1 .bag files, .csv files, .hdf5 files "
             "(FILE.hdf5#demo_N: one demo).")],
    mapping: Annotated[Path, typer.Option("--mapping", help="Mapping YAML (schemas/mapping.schema.json).")],
    out: OutOpt,
    strict: Annotated[bool, typer.Option("--strict", metavar="",
                                         help="Refuse damaged recordings instead of salvaging.")] = False,
    quiet: Quiet = False,
    force: Force = False,
) -> None:
    """Turn recordings into a demo set, one demo per source (per data/demo_N of an HDF5 file), resampled onto
    the mapping's clock.

    Sources: MCAP, rosbag2 folders (mcap or sqlite3 storage), ROS 1 .bag (the same message paths), CSV.

    Example: itmcd ingest data/sample/mcap/red_000.mcap --mapping data/sample/mcap/mapping.yaml --out out/demos
    """
    res = api.ingest(sources, mapping=mapping, out=out, strict=strict, quiet=quiet, force=force,
                     command=command_line())
    warn(res.warnings)
    typer.echo(f"wrote {out}: {len(res.demoset.demos)} demos")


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
    unrolled: Annotated[bool, typer.Option("--unrolled", metavar="", help="gmm: each occurrence of a GMM component "
                                           "in a demo is its own segment type.")] = False,
    no_refine: Annotated[bool, typer.Option("--no-refine", metavar="", help="Skip the EM fine-tuning.")] = False,
    preset: PresetOpt = None,
    hyper: HyperOpt = None,
    seed: Seed = 0,
    force: Force = False,
) -> None:
    """Build an initial model from demonstrations (writes OUT/model.yaml, with its hyper-parameters).

    Example: itmcd init --method user --demos out/demos --task data/blocksort/tasks/R.yaml --name R --out out/R

    Example: itmcd init --method gmm --demos out/demos --components 3 --name G --out out/G
    """
    res = api.init(demos, out=out, name=name, method=method.value, task=task, preset=_name(preset), hyper=hyper,
                   seed=seed,
                   refine=not no_refine, components=components, min_duration=min_duration, structure=structure,
                   unrolled=unrolled, force=force, command=command_line())
    warn(res.warnings)
    m, s = res.model, res.summary
    tail = ""
    if method == Method.gmm:
        rng = s.get("components_range")
        searched = f" of {rng[0]}..{rng[1]} by BIC" if rng else ""
        merged = f", {s['segments_nodes']} after merging primitives" if s.get("merges") else ""
        tail = (f" (GMM {s['components']} components{searched}; {s['segment_types']} segment types{merged}, "
                f"{m.kappa} nodes in the FSA; EM {s['iterations']} iterations"
                f"{'' if s['converged'] else ', not converged'})")
    elif s:
        tail = f", EM {s['iterations']} iterations"
    typer.echo(f"wrote {res.path}: {m.kappa} nodes, {len(m.edges)} edges{tail}")


@app.command("score")
@guarded
def score_cmd(model: ModelOpt, demos: DemosOpt, json_out: JsonOpt = False) -> None:
    """Log-likelihoods, Viterbi paths, k and AIC of a model on a demo set.

    Example: itmcd score --model data/example/model.yaml --demos data/example/demos
    """
    result = api.score(model, demos)
    if json_out:
        echo_json(result.to_json())
    else:
        typer.echo(result.to_text())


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
    preset: Annotated[PresetName | None, typer.Option(
        "--preset", help="Replace the model's hyper-parameters (default: keep those init recorded) by a preset's: "
                         "recommended or paper.")] = None,
    hyper: HyperOpt = None,
    seed: Seed = 0,
    resume: Annotated[bool, typer.Option("--resume", metavar="", help="Reuse the candidates an interrupted run "
                                         "with the same inputs finished (kept in .OUT.partial/).")] = False,
    quiet: Quiet = False,
    force: Force = False,
) -> None:
    """Fit every candidate correction (node modification, K new nodes, edge addition) with EM.

    Example: itmcd correct -m data/example/model.yaml --prior data/example/demos
    --corrective data/example/demos -K 1 -o out/cands -j 2
    """
    res = api.correct(model, prior=prior, corrective=corrective, out=out, max_new=max_new, jobs=jobs, dask=dask,
                      seed=seed, preset=_name(preset), hyper=hyper, resume=resume, quiet=quiet, force=force,
                      command=command_line())
    warn(res.warnings)
    for entry in res.candidates:
        typer.echo(candidate_line(entry))
    if res.heldout_flagged is not None:
        typer.echo(f"the new-node anomaly rule flags {100 * res.heldout_flagged:.1f}% of held-out prior steps "
                   "(leave one demo out; far above 1% means the mixture over-fits its demos)")
    typer.echo(f"wrote {out}: {len(res.candidates)} candidates + no-update")


@app.command("select")
@guarded
def select_cmd(
    demos: DemosOpt,
    out: OutOpt,
    candidates: Annotated[Path | None, typer.Option("--candidates", "-c", help="Output folder of `correct`.")] = None,
    models: Annotated[list[Path] | None, typer.Option("--model", "-m", help="Model file(s) to compare.")] = None,
    preset: PresetOpt = None,
    criterion: Annotated[Criterion | None, typer.Option(
        "--criterion", help="aic, bic, or mixed (AIC for the parameters a model brought, BIC for those learned "
                            "from these demos); default: the preset's (recommended: mixed; paper: aic).")] = None,
    penalty: Annotated[Penalty | None, typer.Option(
        "--penalty", help="paper: k of eq. 12; refit: also count existing nodes' parameters refitted on these "
                          "demos (their share); laplace: as refit, but mixed prices a refit by its precision's "
                          "growth; default: the preset's (recommended: refit; paper: paper).")] = None,
    force: Force = False,
) -> None:
    """Score models with Viterbi under their FSA and pick the lowest AIC (or BIC, or mixed).

    Example: itmcd select --candidates out/cands --demos data/example/demos --out out/sel
    """
    res = api.select(demos, out=out, candidates=candidates, models=models or (), preset=_name(preset),
                     criterion=criterion and criterion.value, penalty=penalty and penalty.value, force=force,
                     command=command_line())
    warn(res.warnings)
    typer.echo(res.markdown(), nl=False)
    for line in res.decision_lines():
        typer.echo(line)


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
    res = api.export(model, out=out, formats=fmt, force=force, command=command_line())
    warn(res.warnings)
    typer.echo(f"wrote {out}")


@app.command("plot")
@guarded
def plot_cmd(
    demos: DemosOpt,
    out: OutOpt,
    model: Annotated[Path | None, typer.Option("--model", "-m", help="Model whose segmentation to draw.")] = None,
    select_dir: Annotated[Path | None, typer.Option("--select", help="A select output: its selected model's "
                                                    "segmentations and the score chart.")] = None,
    fmt: Annotated[str, typer.Option("--format", help="Comma-separated: png,svg.")] = "png",
    force: Force = False,
) -> None:
    """Draw each demo's segmentation (states over time, the Viterbi phases as bands, labels when present)
    and, for a select output, the score chart (needs matplotlib: pip install 'itmcd[plots]').

    Example: itmcd plot --model data/example/model.yaml --demos data/example/demos --out out/plots
    """
    files = api.plot(out=out, demos=demos, model=model, select_dir=select_dir, formats=fmt, force=force)
    typer.echo(f"wrote {len(files)} pictures to {out}")


@app.command("track")
@guarded
def track_cmd(
    model: ModelOpt,
    src: Annotated[Path, typer.Argument(help="A demo set folder, or a recording (.mcap, rosbag2 folder, .bag, .csv, "
                                             ".hdf5) read with --mapping.")],
    mapping: Annotated[Path | None, typer.Option("--mapping", help="Mapping YAML for a recording.")] = None,
    json_out: Annotated[bool, typer.Option("--json", metavar="", help="One JSON object per step (JSON lines): "
                                           "phase, filtered and predictive probabilities, termination "
                                           "probabilities, loglik, leverage.")] = False,
) -> None:
    """Replay demos through the online phase tracker: one line per step with the most probable phase given the
    data up to that step (the forward pass's filtered probability of the emission `score` uses, the policy
    density too under score_policy; for a model with min_phase, over the paths whose phases last that long, as
    its segmentation), the phase predicted before the step's action, the
    current phase's termination probability and the step's log-likelihood (marked `extrapolating` where the
    step's leverage under that phase's dynamics exceeds 1: outside what the node was fitted on); then, per demo,
    how often the filtered phase agrees with the offline Viterbi path (the same min_phase).

    Example: itmcd track --model out/R/model.yaml data/sample/mcap/red_000.mcap --mapping data/sample/mcap/mapping.yaml
    """
    res = api.track(model, src, mapping=mapping)
    if json_out:
        for row in res.rows():
            echo_json(row)
    else:
        for line in res.lines():
            typer.echo(line)


@app.command("rollout")
@guarded
def rollout_cmd(
    model: ModelOpt,
    scenario: Annotated[str, typer.Option("--scenario", help="<colour>[-left|-right][-held], e.g. red, red-left.")],
    out: OutOpt,
    sim: Annotated[str, typer.Option("--sim", help="Environment: blocksort.")] = "blocksort",
    n: Annotated[int, typer.Option("--n", "-n", help="Episodes (seeds SEED .. SEED+N-1).")] = 20,
    seed: Seed = 0,
    stochastic: Annotated[bool, typer.Option("--stochastic", metavar="", help="Sample each action from the "
                                             "node's policy (default: its mean).")] = False,
    time_limit: Annotated[float, typer.Option("--time-limit", help="Seconds per episode.")] = 40.0,
    demos: Annotated[Path | None, typer.Option("--demos", "-d", help="Demo set calibrating 'lost' (default: "
                                               "the sets the model was trained on).")] = None,
    lost_margin: Annotated[float, typer.Option("--lost-margin", help="Nats below the worst training step's best "
                                               "node emission (in sample or with its demo left out) at which "
                                               "a step is 'lost' (and the acting node, whose own emission of "
                                               "the step is below it, is left).")] = api.LOST_MARGIN,
    raw_actions: Annotated[bool, typer.Option("--raw-actions", metavar="", help="Execute the policy's output "
                                              "as it is (default: clip each action channel to the training "
                                              "demos' range, threshold binary 0/1 channels at 0.5).")] = False,
    force: Force = False,
) -> None:
    """Execute a model in a simulator: the tracker's predicted first phase acts with its node's controller
    until it has converged, then hands over to the FSA child with something to do that the model most probably
    enters there; an episode ends on success, on the time limit, or lost (no node explains the observed
    transition).
    Writes OUT/report.json (success rate, per episode seed, steps, end), a timeline picture and the
    trajectory (npz) per episode.

    Example: itmcd rollout --model out/R/model.yaml --sim blocksort --scenario red --n 2 --seed 0 --out out/rollout
    """
    res = api.rollout(model, scenario=scenario, n=n, seed=seed, out=out, sim=sim, stochastic=stochastic,
                      time_limit_s=time_limit, demos=demos, lost_margin=lost_margin, raw_actions=raw_actions,
                      force=force,
                      command=command_line())
    warn(res.warnings)
    for ep in res.report["episodes"]:
        phases = " ".join(f"{p['name']}x{p['steps']}" for p in ep["phases"])
        typer.echo(f"seed {ep['seed']:>4}  {ep['end']:<8} {ep['steps']:>4} steps  {phases}")
    ends = res.report["ends"]
    typer.echo(f"success rate {res.success_rate:.2f} ({ends['success']} success, {ends['timeout']} timeout, "
               f"{ends['lost']} lost); wrote {out}")


class SimFormat(str, Enum):
    mcap = "mcap"
    csv = "csv"


def _sim(domain: str, variant: str, n: int, seed: int, out: Path, fmt: SimFormat, force: bool) -> None:
    api.simulate(domain, variant, n=n, seed=seed, out=out, fmt=fmt.value, force=force)
    typer.echo(f"wrote {out}: {n} {domain} recordings ({fmt.value}) and mapping.yaml")


sim_app = typer.Typer(no_args_is_help=True, help="Simulated domains of the paper's experiments.")
app.add_typer(sim_app, name="sim")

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

    Example: itmcd sim blocksort --scenario red --n 4 --seed 0 --out out/rec/red
    """
    _sim("blocksort", scenario, n, seed, out, fmt, force)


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

    Example: itmcd sim pour --lid closed --n 2 --seed 0 --out out/rec/closed
    """
    _sim("pour", lid, n, seed, out, fmt, force)


@sim_app.command("push")
@guarded
def sim_push_cmd(
    scenario: Annotated[str, typer.Option("--scenario", help="<operator>[-press], operator alice, bob or carol; "
                                          "e.g. alice, bob-press.")],
    out: OutOpt,
    n: SimN = 1,
    seed: Seed = 0,
    fmt: SimFmt = SimFormat.mcap,
    force: Force = False,
) -> None:
    """Planar pushing: reach -> push -> retract by operators of different styles (-press: a button press
    before retracting).

    Example: itmcd sim push --scenario alice --n 2 --seed 0 --out out/rec/alice
    """
    _sim("push", scenario, n, seed, out, fmt, force)


def main() -> None:
    """Console entry point."""
    try:
        app()
    except BrokenPipeError:  # e.g. `itmcd score ... | head`
        sys.exit(0)
