"""CSV sources: the clock column t, holes, labels, and every kind of bad file."""

from __future__ import annotations

import numpy as np
import pytest
from test_ingest_support import write_mapping

from itmcd_cli.errors import ItmcdError
from itmcd_cli.ingest.inspect import format_inspect, inspect_source
from itmcd_cli.ingest.source import ingest
from itmcd_cli.io.demoset import read_demoset


def _csv(path, rows, header="t,x,k,step"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def _good_rows(n=41, dt=0.025):
    rows = []
    for i in range(n):
        t = i * dt
        step = "reach" if i == 0 else ("grasp" if i == 20 else "")
        rows.append(f"{t:.6f},{np.sin(t):.12f},{i // 10},{step}")
    return rows


def _mapping(tmp_path, **kw):
    return write_mapping(
        tmp_path / "m.yaml", state=[("x", "x")], action=[("k", "k", "hold")], labels="step", **kw
    )


def test_csv_round_trip(tmp_path):
    src = _csv(tmp_path / "demo.csv", _good_rows())
    ingest([src], _mapping(tmp_path), tmp_path / "set", quiet=True)
    ds = read_demoset(tmp_path / "set")
    d = ds.demos[0]
    assert d.id == "demo" and d.steps == 21 and np.allclose(d.t, np.arange(21) * 0.05)
    assert np.max(np.abs(d.states[:, 0] - np.sin(d.t))) < 1e-4
    assert list(d.actions[:, 0]) == [i * 2 // 10 for i in range(21)]
    assert ds.label_names == ("reach", "grasp")
    assert list(d.labels) == [0] * 10 + [1] * 11
    assert d.source["kind"] == "csv" and d.source["rows"] == 41
    info = inspect_source(src)
    assert info["rows"] == 41 and [c["name"] for c in info["columns"]] == ["t", "x", "k", "step"]
    assert "column (mapping path)" in format_inspect(info)


def test_csv_nan_and_empty_cells_are_holes(tmp_path):
    rows = _good_rows()
    rows[5] = rows[5].replace(rows[5].split(",")[1], "nan")
    rows[6] = ",".join([rows[6].split(",")[0], "", *rows[6].split(",")[2:]])
    ingest([_csv(tmp_path / "d.csv", rows)], _mapping(tmp_path), tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert np.max(np.abs(d.states[:, 0] - np.sin(d.t))) < 1e-3  # interpolated across the 3-row hole


def test_csv_duplicate_times_keep_the_last(tmp_path):
    rows = _good_rows()
    t4 = rows[4].split(",")[0]
    rows.insert(5, f"{t4},5.0,0,")
    res = ingest([_csv(tmp_path / "d.csv", rows)], _mapping(tmp_path), tmp_path / "set", quiet=True)
    d = read_demoset(tmp_path / "set").demos[0]
    assert d.states[2, 0] == pytest.approx(5.0)  # t = 0.1 s is row 4, replaced by the later duplicate
    assert any("repeat the previous time" in w for w in res.warnings)


@pytest.mark.parametrize(
    "rows, header, pattern",
    [
        (None, "t,x,k,step", r"\$\.state\[0\]\.path: no column 'x'"),
        (["0,1.0,0,a", "0.1,abc,0,", "0.2,2,0,"], None, r"line 3: column 'x': expected a number, got 'abc'"),
        (["0,1.0,0,a", "0.1,inf,0,", "0.2,2,0,"], None, r"line 3: column 'x': infinite value"),
        (["0,1,0,a", "0.2,1,0,", "0.1,1,0,"], None, r"line 4: column t goes backwards"),
        (["0,1,0,a", "x,1,0,", "0.1,1,0,"], None, r"line 3: column t: expected a finite time"),
        (["0,1,0,a", "0.1,1,0"], None, r"line 3: 3 cells, the header has 4"),
        ([], None, r"no data rows"),
        (["0,1,0,a", "0.01,1,0,"], None, r"fewer than 2 samples"),
        (["0,1,0,a", "1.0,1,0,"], None, r"x: gap of 1\.000 s"),
        (["0,,0,a", "0.1,nan,0,"], None, r"column 'x' has no numbers"),
    ],
)
def test_csv_bad_files(tmp_path, rows, header, pattern):
    if rows is None:  # missing column
        src = _csv(tmp_path / "d.csv", ["0,1,0,a", "0.1,2,0,"], header="t,y,k,step")
    else:
        src = _csv(tmp_path / "d.csv", rows)
    with pytest.raises(ItmcdError, match=pattern):
        ingest([src], _mapping(tmp_path), tmp_path / "set", quiet=True)
    assert not (tmp_path / "set").exists()


def test_csv_empty_file_and_no_clock(tmp_path):
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(ItmcdError, match="empty CSV file"):
        ingest([tmp_path / "e.csv"], _mapping(tmp_path), tmp_path / "set", quiet=True)
    with pytest.raises(ItmcdError, match="empty CSV file"):
        inspect_source(tmp_path / "e.csv")
    src = _csv(tmp_path / "n.csv", ["0,1,0,a"], header="time,x,k,step")
    with pytest.raises(ItmcdError, match="no clock column 't'"):
        ingest([src], _mapping(tmp_path), tmp_path / "set", quiet=True)
