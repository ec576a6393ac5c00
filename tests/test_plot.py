"""Pictures: `itmcd plot` writes a timeline per demo (and the score chart for a select output); the phase
bands are where the segmentation puts them, read back from the PNG's pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cli_helpers import itmcd

from itmcd_cli.io.model_file import read_model
from itmcd_cli.model.demos import Demo

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "data" / "example" / "model.yaml"
DEMOS = ROOT / "data" / "example" / "demos"


def test_band_pixels_have_the_phase_colour(tmp_path):
    from matplotlib.image import imread

    from itmcd_cli.io import plots

    model = read_model(MODEL)
    T = 101
    flat = np.tile(model.features.mean, (T, 1))  # standardised states all 0: one flat line mid-plot
    demo = Demo("flat", np.arange(T) * 0.1, flat, np.zeros((T, model.m)))
    first, second = model.nodes[0].id, model.nodes[2].id
    path = [first] * 50 + [second] * 50
    info = plots.timeline(model, demo, path, tmp_path / "t.png", "test")
    img = imread(tmp_path / "t.png")[:, :, :3]
    a = info["area"]
    y = int(a["y0"] + 0.9 * (a["y1"] - a["y0"]))  # low in the plot: below the line, away from the legends
    for frac, node in ((0.25, first), (0.75, second)):
        x = int(a["x0"] + frac * (a["x1"] - a["x0"]))
        want = 0.25 * np.array(info["colours"][node][:3]) + 0.75  # alpha 0.25 over white
        np.testing.assert_allclose(img[y, x], want, atol=0.02)
    # the two bands differ, so the check above can tell them apart
    assert np.abs(np.array(info["colours"][first][:3]) - np.array(info["colours"][second][:3])).max() > 0.2


def test_plot_command_writes_png_and_svg(tmp_path):
    r = itmcd("plot", "--model", MODEL, "--demos", DEMOS, "--out", tmp_path / "p", "--format", "png,svg")
    assert r.returncode == 0, r.stderr
    ids = sorted(p.stem for p in DEMOS.glob("*.npz"))
    for i in ids:
        for fmt in ("png", "svg"):
            f = tmp_path / "p" / f"timeline_{i}.{fmt}"
            assert f.exists() and f.stat().st_size > 5000, f
    r = itmcd("plot", "--model", MODEL, "--demos", DEMOS, "--out", tmp_path / "p")
    assert r.returncode == 2 and "already exists" in r.stderr


@pytest.mark.parametrize("args, needle", [(["--format", "jpg"], "--format"), ([], "--model M or --select")])
def test_plot_bad_input_is_one_line(tmp_path, args, needle):
    extra = ["--model", MODEL] if args else []
    r = itmcd("plot", *extra, "--demos", DEMOS, "--out", tmp_path / "q", *args)
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "q").exists()
