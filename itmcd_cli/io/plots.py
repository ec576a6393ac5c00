"""Pictures of a selection: AIC bar charts and segmentation timelines (matplotlib, Agg backend)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError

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


def timeline(model, demo, path_ids: list[int], out_png: Path, title: str) -> None:
    """State traces (standardised) with the Viterbi phase of each step as coloured bands."""
    z = (demo.states - model.features.mean) / model.features.scale
    t = demo.t
    names = {nd.id: nd.name for nd in model.nodes}
    ids = sorted(names)
    cmap = plt.get_cmap("tab10")
    colour = {i: cmap(k % 10) for k, i in enumerate(ids)}
    fig, ax = plt.subplots(figsize=(9, 3.2))
    start = 0
    for k in range(1, len(path_ids) + 1):
        if k == len(path_ids) or path_ids[k] != path_ids[start]:
            ax.axvspan(t[start], t[k], color=colour[path_ids[start]], alpha=0.25, linewidth=0)
            start = k
    for j, nm in enumerate(model.state_names):
        ax.plot(t, z[:, j], linewidth=0.8, label=nm)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colour[i], alpha=0.4) for i in ids]
    leg1 = ax.legend(handles, [names[i] for i in ids], loc="upper left", fontsize=7, title="phase")
    ax.add_artist(leg1)
    ax.legend(loc="upper right", fontsize=6, ncol=2)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("standardised state")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
