"""Pictures of a selection: AIC bar charts and segmentation timelines (matplotlib, Agg backend)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.model.task import column_scale

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:  # an extra: pip install 'itmcd[plots]'
    raise ItmcdError("pictures need matplotlib (pip install 'itmcd[plots]')", where="plots") from None


def score_bars(scores_csv: Path, out_png: Path, title: str) -> None:
    """Per model, the summed score over the demos of a select's scores.csv (inf drawn as a hatched bar)."""
    totals: dict[str, float] = {}
    for row in csv.DictReader(Path(scores_csv).open()):
        totals[row["model"]] = totals.get(row["model"], 0.0) + float(row["score"])
    names = list(totals)
    vals = np.array([totals[n] for n in names])
    finite = vals[np.isfinite(vals)]
    top = finite.max() if finite.size else 1.0
    fig, ax = plt.subplots(figsize=(max(4.0, 0.7 * len(names) + 2), 3.2))
    best = names[int(np.argmin(vals))]
    for i, (n, v) in enumerate(zip(names, vals, strict=True)):
        if math.isfinite(v):
            ax.bar(i, v, color="tab:green" if n == best else "tab:gray")
        else:
            ax.bar(i, top, color="white", edgecolor="black", hatch="//")
            ax.text(i, top, "inf", ha="center", va="bottom")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right")
    ax.set_ylabel("score (lower is better)")
    ax.set_title(title)
    ax.axhline(0, color="black", linewidth=0.5)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def phase_colours(node_ids) -> dict[int, tuple]:
    """The colour of each node id's band: tab10 in id order."""
    cmap = plt.get_cmap("tab10")
    return {i: cmap(k % 10) for k, i in enumerate(sorted(node_ids))}


def timeline(model, demo, path_ids: list[int], out: Path, title: str, *, label_names=None) -> dict:
    """Standardised state traces (solid) and action channels (dashed) over time, with the Viterbi phase of
    each transition as coloured bands (named in the legend) and, when the demo has step labels, a strip of
    them above the plot.

    Writes ``out`` (the suffix picks PNG or SVG). Returns the plot area in pixels of the PNG written at
    the figure's dpi (``{"x0", "x1", "y0", "y1"}``, y from the top) and the band colours, so a reader (or
    a test) can locate a phase's band."""
    z = (demo.states - model.features.mean) / model.features.scale
    t = demo.t
    names = {nd.id: nd.name for nd in model.nodes}
    colour = phase_colours(names)
    labels = getattr(demo, "labels", None)
    strip = labels is not None and label_names
    fig, axes = plt.subplots(2 if strip else 1, 1, figsize=(9, 3.6 if strip else 3.2), sharex=True,
                             gridspec_kw={"height_ratios": [1, 8]} if strip else None, squeeze=False)
    ax = axes[-1, 0]
    for v, a, b in _runs(path_ids):
        ax.axvspan(t[a], t[b], color=colour.get(v, (0.5, 0.5, 0.5, 1.0)), alpha=0.25, linewidth=0)
    for j, nm in enumerate(model.state_names):
        ax.plot(t, z[:, j], linewidth=0.8, label=nm)
    acts = np.asarray(demo.actions, float)  # the commands (gripper, velocities), dashed, each standardised
    if acts.size:
        mean, sd = column_scale(acts)
        za = (acts - mean) / sd
        for j, nm in enumerate(model.action_names):
            ax.plot(t, za[:, j], linewidth=0.8, linestyle="--", label=f"{nm} (action)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colour[i], alpha=0.4) for i in sorted(names)]
    leg1 = ax.legend(handles, [names[i] for i in sorted(names)], loc="upper left", fontsize=7, title="phase")
    ax.add_artist(leg1)
    ax.legend(loc="upper right", fontsize=6, ncol=2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("standardised state")
    ax.set_xlim(t[0], t[-1])
    if strip:
        top = axes[0, 0]
        lab_cmap = plt.get_cmap("Set2")
        for v, a, b in _runs(list(labels[:-1])):
            if v >= 0:
                top.axvspan(t[a], t[b], color=lab_cmap(v % 8), linewidth=0)
                top.text((t[a] + t[b]) / 2, 0.5, label_names[v], ha="center", va="center", fontsize=7)
        top.set_yticks([])
        top.set_ylabel("labels", fontsize=7)
        top.set_title(title)
    else:
        ax.set_title(title)
    fig.tight_layout()
    fig.canvas.draw()
    box = ax.get_window_extent()
    h = fig.get_figheight() * fig.dpi
    area = {"x0": box.x0, "x1": box.x1, "y0": h - box.y1, "y1": h - box.y0}
    fig.savefig(out, dpi=fig.dpi)
    plt.close(fig)
    return {"area": area, "colours": {i: tuple(c) for i, c in colour.items()}}


def _runs(seq) -> list[tuple[int, int, int]]:
    """(value, start, stop) runs of ``seq`` (as :func:`itmcd_cli.model.fsa.runs`)."""
    from itmcd_cli.model.fsa import runs

    return runs(seq)
