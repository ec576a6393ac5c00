"""File formats: byte-identical model round trips, demo set round trips, errors naming the file and field,
and atomic output folders."""

from __future__ import annotations

import copy
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.demoset import read_demoset, write_demoset
from itmcd_cli.io.files import dump_yaml, load_yaml, output_dir
from itmcd_cli.io.model_file import model_from_dict, model_to_dict, read_model, write_model
from itmcd_cli.model.demos import Demo, DemoSet
from itmcd_cli.model.sample import example_chain

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_MODEL = ROOT / "data" / "example" / "model.yaml"


def rich_model():
    """example_chain with a GMM, policies (already there), an offset c on node 1 and awkward floats."""
    m = example_chain()
    rng = np.random.default_rng(3)
    C, p = 2, m.n + m.m
    covs = np.stack([np.eye(p) * 0.5 + 0.01 * np.ones((p, p)), np.eye(p) * 1.5])
    nodes = list(m.nodes)
    init_noise = rng.normal(size=3) * 1e-7
    G = rng.normal(size=(5, 5))  # V of node 1 over [s, a, 1]: 5 x 5
    nodes[1] = replace(nodes[1], dynamics=replace(nodes[1].dynamics, c=np.array([1 / 3, -2e-17]),
                                                  V=G @ G.T / 7 + np.eye(5) * 1e-9),
                       init=nodes[1].init + init_noise)
    m = m.with_(nodes=tuple(nodes), trained_on=({"path": "demos", "sha256": "ab" * 32},),
                provenance={"tool": "itmcd", "seed": 7},
                refit={"demos": {"path": "corr", "sha256": "cd" * 32}, "share": {0: 0.25, 1: 1 / 3}, "new": [2]})
    # the GMM goes in through the file format (its dataclass may carry more fields than these three)
    doc = model_to_dict(m)
    doc["gmm"] = {"weights": [0.3, 0.7], "means": rng.normal(size=(C, p)).tolist(), "covariances": covs.tolist()}
    return model_from_dict(doc, "rich")


def test_model_round_trip_byte_identical(tmp_path):
    m = rich_model()
    p1, p2 = tmp_path / "a.yaml", tmp_path / "b.yaml"
    write_model(p1, m)
    m2 = read_model(p1)
    write_model(p2, m2)
    assert p1.read_bytes() == p2.read_bytes()
    # and the values survive exactly
    assert m2.nodes[1].dynamics.c is not None and m2.nodes[0].dynamics.c is None
    np.testing.assert_array_equal(m2.nodes[1].dynamics.c, m.nodes[1].dynamics.c)
    assert m2.nodes[0].dynamics.V is None
    np.testing.assert_array_equal(m2.nodes[1].dynamics.V, m.nodes[1].dynamics.V)
    np.testing.assert_array_equal(m2.nodes[1].init, m.nodes[1].init)
    np.testing.assert_array_equal(m2.gmm.covariances, m.gmm.covariances)
    np.testing.assert_array_equal(m2.nodes[2].policy.k, m.nodes[2].policy.k)
    assert m2.edges == m.edges and m2.start == m.start
    assert m2.trained_on == m.trained_on and m2.provenance == m.provenance
    assert m2.refit == m.refit


@pytest.mark.parametrize(("new", "message"), [([7], "unknown node id 7"),
                                               ([1], "a refitted existing node listed as new: 1")])
def test_model_refit_new_must_name_added_nodes(new, message):
    doc = model_to_dict(rich_model())
    doc["refit"]["new"] = new
    with pytest.raises(ItmcdError) as e:
        model_from_dict(doc, "m.yaml")
    assert message in str(e.value) and "$.refit.new[0]" in str(e.value)


def test_shipped_model_round_trip_byte_identical(tmp_path):
    m = read_model(EXAMPLE_MODEL)
    out = tmp_path / "model.yaml"
    write_model(out, m)
    assert out.read_bytes() == EXAMPLE_MODEL.read_bytes()
    # reading a folder finds model.yaml in it
    assert model_to_dict(read_model(tmp_path)) == model_to_dict(m)


def test_demoset_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    demos = []
    for i, T in enumerate((5, 9)):
        demos.append(Demo(f"d{i}", np.arange(T) * 0.05, rng.normal(size=(T, 2)), rng.normal(size=(T, 3)),
                          rng.integers(-1, 2, size=T), source={"path": f"r{i}.mcap", "sha256": "0" * 64}))
    ds = DemoSet(("x", "y"), ("u", "v", "k"), 20.0, tuple(demos), label_names=("grasp", "sort"),
                 provenance={"seed": 1})
    folder = tmp_path / "set"
    with output_dir(folder) as tmp:
        write_demoset(tmp, ds)
    back = read_demoset(folder)
    assert back.state_names == ds.state_names and back.action_names == ds.action_names
    assert back.rate_hz == 20.0
    assert back.label_names == ("grasp", "sort")
    assert back.provenance == {"seed": 1}
    assert [d.id for d in back.demos] == ["d0", "d1"]
    for a, b in zip(ds.demos, back.demos, strict=True):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert np.issubdtype(b.labels.dtype, np.integer)
        assert b.source == a.source
        assert b.steps == len(a.t)
    assert back.sha256 and len(back.sha256) == 64
    # written again, the manifest is identical
    folder2 = tmp_path / "set2"
    folder2.mkdir()
    write_demoset(folder2, back)
    assert (folder2 / "manifest.yaml").read_text() == (folder / "manifest.yaml").read_text()


def test_demoset_without_labels(tmp_path):
    ds = DemoSet(("x",), (), 10.0, (Demo("a", np.arange(3.0), np.ones((3, 1)), np.zeros((3, 0))),))
    write_demoset(tmp_path, ds)
    back = read_demoset(tmp_path)
    assert back.label_names is None and back.demos[0].labels is None
    assert back.demos[0].actions.shape == (3, 0)


# ---------------------------------------------------------------- model errors


def model_doc() -> dict:
    return yaml.safe_load(EXAMPLE_MODEL.read_text())


def error_of(tmp_path, doc_or_text) -> str:
    """Write the doc, read it as a model, return the one-line error (which must be an ItmcdError)."""
    p = tmp_path / "bad.yaml"
    p.write_text(doc_or_text if isinstance(doc_or_text, str) else dump_yaml(doc_or_text))
    with pytest.raises(ItmcdError) as exc:
        read_model(p)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def assert_names(msg: str, tmp_path, field: str) -> None:
    """``FILE: FIELD: message`` with a non-empty message."""
    prefix = f"{tmp_path / 'bad.yaml'}: {field}: "
    assert msg.startswith(prefix), msg
    assert len(msg) > len(prefix)


def test_error_wrong_length_init(tmp_path):
    doc = model_doc()
    doc["nodes"][0]["init"] = [1.0, 2.0]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[0].init")
    assert "3" in msg


def test_error_wrong_length_term_other_node(tmp_path):
    doc = model_doc()
    doc["nodes"][2]["term"] = [1.0, 2.0, 3.0, 4.0]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[2].term")


def test_error_wrong_shape_A(tmp_path):
    doc = model_doc()
    doc["nodes"][1]["dynamics"]["A"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[1].dynamics.A")
    assert "2x2" in msg


def test_error_wrong_shape_B(tmp_path):
    doc = model_doc()
    doc["nodes"][0]["dynamics"]["B"] = [[1.0], [0.0]]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[0].dynamics.B")


def test_error_dynamics_v_shape_and_definiteness(tmp_path):
    """V is (n + m (+ 1 with c))^2: 4 x 4 for the example's nodes (n = m = 2, no c), and positive definite."""
    doc = model_doc()
    doc["nodes"][1]["dynamics"]["V"] = np.eye(5).tolist()
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[1].dynamics.V")
    assert "4x4" in msg
    doc["nodes"][1]["dynamics"]["V"] = (-np.eye(4)).tolist()
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[1].dynamics.V")
    doc["nodes"][1]["dynamics"]["V"] = np.eye(4).tolist()
    assert model_from_dict(doc, "good.yaml").nodes[1].dynamics.V.shape == (4, 4)


def test_error_non_pd_sigma(tmp_path):
    doc = model_doc()
    doc["nodes"][2]["dynamics"]["Sigma"] = [[1.0, 2.0], [2.0, 1.0]]  # eigenvalues 3, -1
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[2].dynamics.Sigma")
    assert "positive definite" in msg


def test_error_asymmetric_sigma(tmp_path):
    doc = model_doc()
    doc["nodes"][0]["dynamics"]["Sigma"] = [[1.0, 0.5], [0.0, 1.0]]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[0].dynamics.Sigma")


def test_error_non_pd_policy_sigma(tmp_path):
    doc = model_doc()
    doc["nodes"][1]["policy"]["Sigma"] = [[0.0, 0.0], [0.0, 1.0]]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[1].policy.Sigma")


def test_error_ragged_matrix(tmp_path):
    doc = model_doc()
    doc["nodes"][0]["dynamics"]["A"] = [[1.0, 0.0], [0.0]]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[0].dynamics.A")
    assert "ragged" in msg


def test_error_unknown_format_tag(tmp_path):
    doc = model_doc()
    doc["format"] = "itmcd.model/9"
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.format")
    assert "itmcd.model/9" in msg and "itmcd.model/1" in msg
    doc["format"] = "itmcd.demoset/1"
    assert_names(error_of(tmp_path, doc), tmp_path, "$.format")
    del doc["format"]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.format")


def test_error_missing_required_key(tmp_path):
    doc = model_doc()
    del doc["nodes"][1]["term"]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[1]")
    assert "'term'" in msg
    doc = model_doc()
    del doc["nodes"][0]["dynamics"]["Sigma"]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.nodes[0].dynamics")
    assert "Sigma" in msg
    doc = model_doc()
    del doc["start"]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$")
    assert "'start'" in msg


def test_error_wrong_type(tmp_path):
    doc = model_doc()
    doc["nodes"][0]["init"][1] = "zero"
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[0].init[1]")


@pytest.mark.parametrize("token", [".nan", ".inf", "-.inf", ".NaN"])
def test_error_non_finite_in_yaml(tmp_path, token):
    text = EXAMPLE_MODEL.read_text()
    # the first node's init is `init: [3.0, 0.0, 0.0]`; put the token in its second slot
    new = text.replace("init: [3.0, 0.0, 0.0]", f"init: [3.0, {token}, 0.0]", 1)
    assert new != text
    msg = error_of(tmp_path, new)
    assert_names(msg, tmp_path, "$.nodes[0].init[1]")
    assert "finite" in msg


def test_error_non_finite_in_sigma(tmp_path):
    doc = model_doc()
    doc["nodes"][1]["dynamics"]["Sigma"][1][1] = float("inf")
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[1].dynamics.Sigma[1][1]")


def test_error_unknown_node_in_edges_and_start(tmp_path):
    doc = model_doc()
    doc["edges"].append([1, 9])
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.edges[2]")
    assert "9" in msg
    doc = model_doc()
    doc["start"] = [0, 5]
    msg = error_of(tmp_path, doc)
    assert_names(msg, tmp_path, "$.start[1]")
    assert "5" in msg


def test_error_duplicate_node_id(tmp_path):
    doc = model_doc()
    doc["nodes"][2]["id"] = 0
    assert_names(error_of(tmp_path, doc), tmp_path, "$.nodes[2].id")


def test_error_features_length(tmp_path):
    doc = model_doc()
    doc["features"]["scale"] = [1.0]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.features.scale")
    doc = model_doc()
    doc["features"]["scale"] = [1.0, 0.0]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.features.scale[1]")


def test_error_gmm_shape(tmp_path):
    doc = model_to_dict(rich_model())
    doc["gmm"]["means"] = [row[:-1] for row in doc["gmm"]["means"]]
    assert_names(error_of(tmp_path, doc), tmp_path, "$.gmm.means")


def test_invalid_yaml(tmp_path):
    msg = error_of(tmp_path, "format: itmcd.model/1\nnodes: [1, 2\nname: x\n")
    assert msg.startswith(f"{tmp_path / 'bad.yaml'}: not valid YAML")
    assert re.search(r"line \d+", msg)


def test_not_a_mapping(tmp_path):
    assert_names(error_of(tmp_path, "- 1\n- 2\n"), tmp_path, "$")


def test_missing_model_file(tmp_path):
    with pytest.raises(ItmcdError) as exc:
        read_model(tmp_path / "nope.yaml")
    assert str(exc.value) == f"{tmp_path / 'nope.yaml'}: file not found"
    with pytest.raises(ItmcdError):
        load_yaml(tmp_path)  # a folder is not readable as a file


def test_model_from_dict_does_not_modify_input():
    doc = model_doc()
    before = copy.deepcopy(doc)
    model_from_dict(doc, "x")
    assert doc == before


# ---------------------------------------------------------------- demo set errors


def write_set(folder: Path, T: int = 6) -> None:
    rng = np.random.default_rng(1)
    ds = DemoSet(("x", "y"), ("u",), 10.0, (
        Demo("a", np.arange(T) * 0.1, rng.normal(size=(T, 2)), rng.normal(size=(T, 1))),
        Demo("b", np.arange(T) * 0.1, rng.normal(size=(T, 2)), rng.normal(size=(T, 1))),
    ))
    folder.mkdir(parents=True, exist_ok=True)
    write_demoset(folder, ds)


def demo_error(folder: Path) -> str:
    with pytest.raises(ItmcdError) as exc:
        read_demoset(folder)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_demoset_nan_in_states(tmp_path):
    write_set(tmp_path)
    z = dict(np.load(tmp_path / "b.npz"))
    z["states"][3, 1] = np.nan
    np.savez(tmp_path / "b.npz", **z)
    msg = demo_error(tmp_path)
    assert msg.startswith(f"{tmp_path / 'b.npz'}: states: ")
    assert "row 3" in msg and "(y)" in msg


def test_demoset_inf_in_actions(tmp_path):
    write_set(tmp_path)
    z = dict(np.load(tmp_path / "a.npz"))
    z["actions"][0, 0] = -np.inf
    np.savez(tmp_path / "a.npz", **z)
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'a.npz'}: actions: ")


def test_demoset_wrong_shape(tmp_path):
    write_set(tmp_path)
    z = dict(np.load(tmp_path / "a.npz"))
    z["states"] = z["states"][:, :1]
    np.savez(tmp_path / "a.npz", **z)
    msg = demo_error(tmp_path)
    assert msg.startswith(f"{tmp_path / 'a.npz'}: states: ")
    assert "(6, 2)" in msg and "(6, 1)" in msg


def test_demoset_steps_disagree_with_manifest(tmp_path):
    write_set(tmp_path)
    text = (tmp_path / "manifest.yaml").read_text().replace("steps: 6", "steps: 7", 1)
    (tmp_path / "manifest.yaml").write_text(text)
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'a.npz'}: t: ")


def test_demoset_missing_npz(tmp_path):
    write_set(tmp_path)
    (tmp_path / "b.npz").unlink()
    msg = demo_error(tmp_path)
    assert msg.startswith(f"{tmp_path / 'b.npz'}: ")
    assert "not found" in msg


def test_demoset_damaged_npz(tmp_path):
    write_set(tmp_path)
    (tmp_path / "a.npz").write_bytes(b"not a zip file")
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'a.npz'}: ")


def test_demoset_missing_folder_and_manifest(tmp_path):
    assert demo_error(tmp_path / "none").startswith(f"{tmp_path / 'none'}: ")
    (tmp_path / "empty").mkdir()
    msg = demo_error(tmp_path / "empty")
    assert msg.startswith(f"{tmp_path / 'empty' / 'manifest.yaml'}: ") and "not found" in msg


def test_demoset_invalid_yaml_manifest(tmp_path):
    write_set(tmp_path)
    (tmp_path / "manifest.yaml").write_text("format: itmcd.demoset/1\nstate_names: [x, y\n")
    msg = demo_error(tmp_path)
    assert msg.startswith(f"{tmp_path / 'manifest.yaml'}: not valid YAML")


def test_demoset_schema_error_names_field(tmp_path):
    write_set(tmp_path)
    doc = yaml.safe_load((tmp_path / "manifest.yaml").read_text())
    doc["demos"][1]["steps"] = 1
    (tmp_path / "manifest.yaml").write_text(dump_yaml(doc))
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'manifest.yaml'}: $.demos[1].steps: ")
    doc["demos"][1]["steps"] = 6
    doc["format"] = "itmcd.model/1"
    (tmp_path / "manifest.yaml").write_text(dump_yaml(doc))
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'manifest.yaml'}: $.format: ")
    doc["format"] = "itmcd.demoset/1"
    doc["rate_hz"] = float("nan")
    (tmp_path / "manifest.yaml").write_text(dump_yaml(doc))
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'manifest.yaml'}: $.rate_hz: ")


def test_demoset_duplicate_id(tmp_path):
    write_set(tmp_path)
    doc = yaml.safe_load((tmp_path / "manifest.yaml").read_text())
    doc["demos"][1]["id"] = "a"
    (tmp_path / "manifest.yaml").write_text(dump_yaml(doc))
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'manifest.yaml'}: $.demos[1].id: ")


def test_demoset_label_out_of_range(tmp_path):
    ds = DemoSet(("x",), ("u",), 10.0, (Demo("a", np.arange(3.0), np.ones((3, 1)), np.ones((3, 1)),
                                              np.array([0, 1, 2])),), label_names=("p", "q"))
    write_demoset(tmp_path, ds)
    assert demo_error(tmp_path).startswith(f"{tmp_path / 'a.npz'}: labels: ")


# ---------------------------------------------------------------- atomic output folders


def siblings(parent: Path) -> set[str]:
    return {p.name for p in parent.iterdir()}


def test_output_dir_success(tmp_path):
    target = tmp_path / "sub" / "out"
    with output_dir(target) as tmp:
        assert not target.exists()
        (tmp / "f.txt").write_text("x")
    assert (target / "f.txt").read_text() == "x"
    assert siblings(target.parent) == {"out"}


def test_output_dir_refuses_existing_without_force(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("old")
    entered = []
    with pytest.raises(ItmcdError) as exc:
        with output_dir(target):
            entered.append(1)
    assert not entered
    assert str(exc.value).startswith(f"{target}: ") and "--force" in str(exc.value)
    assert (target / "keep.txt").read_text() == "old"
    assert siblings(tmp_path) == {"out"}


def test_output_dir_force_replaces(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with output_dir(target, force=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert siblings(target) == {"new.txt"}
    assert siblings(tmp_path) == {"out"}


def test_output_dir_leaves_nothing_when_body_raises(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with output_dir(target) as tmp:
            (tmp / "half.txt").write_text("half")
            raise RuntimeError("boom")
    assert siblings(tmp_path) == set()


def test_output_dir_force_keeps_old_when_body_raises(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(ItmcdError):
        with output_dir(target, force=True) as tmp:
            (tmp / "half.txt").write_text("half")
            raise ItmcdError("bad")
    assert siblings(target) == {"old.txt"}
    assert siblings(tmp_path) == {"out"}


def test_task_unknown_keys_name_the_nearest_known_key():
    from itmcd_cli.io.files import validate

    doc = yaml.safe_load((ROOT / "data" / "blocksort" / "tasks" / "R.yaml").read_text())
    assert validate(copy.deepcopy(doc), "task", "t.yaml") == doc
    doc["steps"][1]["label"] = doc["steps"][1].pop("labels")
    with pytest.raises(ItmcdError, match=r"^t\.yaml: \$\.steps\[1\]\.label: unknown key 'label' "
                       r"\(did you mean 'labels'\?\)"):
        validate(doc, "task", "t.yaml")
    doc["steps"][1]["labels"] = doc["steps"][1].pop("label")
    doc["edge"] = doc.pop("edges")
    with pytest.raises(ItmcdError, match=r"^t\.yaml: \$\.edge: unknown key 'edge' \(did you mean 'edges'\?\)"):
        validate(doc, "task", "t.yaml")
