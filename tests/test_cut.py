"""api.cut: a demo set with every demo truncated, written through the demo-set I/O."""

from __future__ import annotations

import numpy as np
import pytest

from itmcd_cli import api
from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.demoset import write_demoset
from itmcd_cli.model.demos import Demo, DemoSet


def _set(tmp_path, lengths=(10, 7)):
    demos = []
    for i, n in enumerate(lengths):
        t = 0.5 + np.arange(n) / 10.0
        s = np.column_stack([np.arange(n) + 100.0 * i, np.ones(n)])
        a = np.arange(n, dtype=float)[:, None]
        demos.append(Demo(f"d{i}", t, s, a, None, {"file": f"f{i}"}))
    folder = tmp_path / "set"
    folder.mkdir()
    write_demoset(folder, DemoSet(("x", "y"), ("u",), 10.0, tuple(demos)))
    return folder


def test_cut_by_steps_keeps_the_first_steps(tmp_path):
    src = _set(tmp_path)
    res = api.cut(src, out=tmp_path / "cut", end_step={"d0": 4})
    ds = api.read_demoset(tmp_path / "cut")
    assert [d.steps for d in ds.demos] == [4, 7]
    d0 = ds.demos[0]
    np.testing.assert_array_equal(d0.states[:, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(d0.actions[:, 0], [0, 1, 2, 3])
    np.testing.assert_allclose(d0.t, [0.5, 0.6, 0.7, 0.8])
    assert d0.source == {"file": "f0", "cut": {"end_step": 4, "of_steps": 10}}
    assert ds.demos[1].source == {"file": "f1"}
    assert ds.provenance["cut"] == {"d0": 4}
    assert ds.provenance["inputs"][0]["path"] == str(src)
    assert res.demoset.rate_hz == 10.0 and [d.steps for d in res.demoset.demos] == [4, 7]
    # a list in the set's order, and seconds from each demo's first sample
    api.cut(src, out=tmp_path / "cut2", end_step=[3, 5])
    assert [d.steps for d in api.read_demoset(tmp_path / "cut2").demos] == [3, 5]
    api.cut(src, out=tmp_path / "cut3", end_s=0.25)
    assert [d.steps for d in api.read_demoset(tmp_path / "cut3").demos] == [3, 3]


@pytest.mark.parametrize("kw, needle", [
    ({"end_step": {"d0": 11}}, "2..10"), ({"end_step": {"d0": 1}}, "2..10"), ({"end_step": {"zz": 3}}, "no demo"),
    ({"end_step": [3]}, "one per demo"), ({}, "exactly one"), ({"end_step": [3, 3], "end_s": 1.0}, "exactly one"),
    ({"end_step": {"d0": 2.5}}, "integer"),
])
def test_bad_ends_are_refused(tmp_path, kw, needle):
    src = _set(tmp_path)
    with pytest.raises(ItmcdError, match=needle):
        api.cut(src, out=tmp_path / "cut", **kw)
    assert not (tmp_path / "cut").exists()


def test_existing_output_needs_force(tmp_path):
    src = _set(tmp_path)
    api.cut(src, out=tmp_path / "cut", end_step=[3, 3])
    with pytest.raises(ItmcdError, match="already exists"):
        api.cut(src, out=tmp_path / "cut", end_step=[4, 4])
    api.cut(src, out=tmp_path / "cut", end_step=[4, 4], force=True)
    assert [d.steps for d in api.read_demoset(tmp_path / "cut").demos] == [4, 4]
