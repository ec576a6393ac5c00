"""Unit tests of the message-path language and the resampler."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from itmcd_cli.ingest.message_path import PathError, compile_getter, evaluate, list_paths, parse, parse_steps
from itmcd_cli.ingest.resample import find_gap, grid, hold, linear, shared_range, sort_dedupe


class Msg(SimpleNamespace):
    __slots__ = ()


def _js():
    return SimpleNamespace(name=["j2", "j1"], position=[2.0, 1.0], velocity=[], header=SimpleNamespace(seq=3))


def test_parse_topic_and_steps():
    p = parse('/arm/joint_states.position[name=="j1"]', ["/arm", "/arm/joint_states", "/x"])
    assert p.topic == "/arm/joint_states" and [s.kind for s in p.steps] == ["field", "match"]
    assert p.steps[1].key == "name" and p.steps[1].value == "j1"
    assert [s.index for s in parse_steps(".a[3][-1]") if s.kind == "index"] == [3, -1]
    assert parse_steps(".tf[:]{child=='base'}.x")[1].kind == "filter"
    with pytest.raises(PathError, match="nearest: /arm/joint_states"):
        parse("/arm/joint_state.position", ["/arm/joint_states", "/zzz"])
    for bad in (".a..b", ".a[", ".a[x]", ".a[name=j1]", "a"):
        with pytest.raises(PathError):
            parse_steps(bad)


def test_evaluate_objects_dicts_and_errors():
    js = _js()
    assert evaluate(js, parse_steps('.position[name=="j1"]')) == 1.0
    assert evaluate(js, parse_steps(".position[-1]")) == 1.0
    d = {"joints": [{"name": "a", "v": 1}, {"name": "b", "v": 2}]}
    assert evaluate(d, parse_steps('.joints[name=="b"].v')) == 2
    assert evaluate(d, parse_steps('.joints[:]{name=="a"}.v')) == 1
    with pytest.raises(PathError, match="'j9' not in name"):
        evaluate(js, parse_steps('.position[name=="j9"]'))
    with pytest.raises(PathError, match="no field 'nope'"):
        evaluate(js, parse_steps(".header.nope"))
    with pytest.raises(PathError, match="index 5 outside"):
        evaluate(js, parse_steps(".position[5]"))
    with pytest.raises(PathError, match="not an array"):
        evaluate(js, parse_steps(".header[0]"))


def test_compiled_getters_match_evaluate():
    js = _js()
    for text in (".header.seq", ".position[0]", '.position[name=="j2"]'):
        steps = parse_steps(text)
        assert compile_getter(steps, "attr")(js) == evaluate(js, steps)
    d = {"a": {"b": [5, 6]}}
    assert compile_getter(parse_steps(".a.b[1]"), "item")(d) == 6
    with pytest.raises(PathError):
        compile_getter(parse_steps(".a.c"), "item")(d)


def test_list_paths_uses_joint_names():
    paths = dict(list_paths(_js(), "/js"))
    assert paths['/js.position[name=="j1"]'] == "float" and paths["/js.header.seq"] == "int"
    assert "/js.velocity[]" in paths
    big = dict(list_paths({"data": list(range(100))}, "/img"))
    assert big == {"/img.data[0..99]": "int array"}


def test_sort_dedupe_keeps_last_and_sorts():
    s = sort_dedupe(np.array([3, 1, 2, 2, 5]), np.array([30.0, 10.0, 20.0, 21.0, 50.0]))
    assert list(s.t_ns) == [1, 2, 3, 5] and list(s.values) == [10.0, 21.0, 30.0, 50.0]
    assert s.duplicates == 1 and s.reordered


@pytest.mark.parametrize("rate", [3.0, 20.0, 100.0])
def test_linear_and_hold_on_analytic_signals(rate):
    t_ns = np.arange(0, 2_000_000_001, 10_000_000)  # 100 Hz over 2 s
    sig = sort_dedupe(t_ns, np.cos(t_ns / 1e9))
    at = grid(0, int(t_ns[-1]), rate)
    assert at.size == int(2 * rate) + 1 and at[-1] <= t_ns[-1]
    lin = linear(sig, at)[:, 0]
    assert np.max(np.abs(lin - np.cos(at / 1e9))) <= 0.01**2 / 8 + 1e-12
    held = hold(sig, at)[:, 0]  # the last sample at or before each grid time
    assert np.array_equal(held, np.cos((at // 10_000_000) * 10_000_000 / 1e9))
    assert np.array_equal(hold(sig, t_ns[1:] - 1)[:, 0], np.cos(t_ns[:-1] / 1e9))  # 1 ns early: previous one


def test_ranges_and_gaps():
    assert shared_range({"/a": (0, 10), "/b": (3, 12)}) == (3, 10)
    with pytest.raises(ValueError, match="/a ends before /b starts"):
        shared_range({"/a": (0, 10), "/b": (11, 12)})
    t = np.array([0, 100, 900, 1000]) * 1_000_000
    g = find_gap(t, 0, int(t[-1]), 0.5)
    assert g.start_ns == 100_000_000 and g.length_s == pytest.approx(0.8)
    assert find_gap(t, 950_000_000, int(t[-1]), 0.5) is None  # outside the shared range


class _Tty:
    def __init__(self, tty: bool):
        self.text, self.tty = "", tty

    def isatty(self) -> bool:
        return self.tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass


def test_progress_line_only_on_a_terminal_and_unless_quiet():
    from itmcd_cli.progress import Progress

    for tty, quiet, shown in ((True, False, True), (False, False, False), (True, True, False)):
        stream = _Tty(tty)
        p = Progress(quiet=quiet, stream=stream, interval=0.0)
        reader = p.bytes_reader("big.mcap", 10_000_000)
        reader(5_000_000)
        cands = p.candidates(3)
        cands.done("mod", {"em": {"loglik": -1.5, "iterations": 4}, "runtime_s": 0.5})
        p.close()
        assert ("\r\033[Kitmcd: reading big.mcap  50.0% (5.0 / 10.0 MB)" in stream.text) == shown
        assert ("[1/3] mod: loglik -1.50, 4 iterations, 0.5s\n" in stream.text) == shown
        assert shown or stream.text == ""
