"""The fast schema check (io.files.conforms) never passes a document jsonschema rejects, and passes the
project's own files (so reading a model or a demo set does not import jsonschema)."""

from __future__ import annotations

import copy
import math
import random
from pathlib import Path

import jsonschema
import pytest

from itmcd_cli.io.files import conforms, load_yaml, schema_of
from itmcd_cli.io.model_file import model_to_dict
from itmcd_cli.model.sample import example_chain

ROOT = Path(__file__).resolve().parents[1]
FILES = {
    "model": [ROOT / "data/example/model.yaml"],
    "demoset": [ROOT / "data/example/demos/manifest.yaml"],
    "task": sorted((ROOT / "data").glob("*/tasks/*.yaml")),
    "mapping": [ROOT / "data/sample/mcap/mapping.yaml", ROOT / "data/real/door.mapping.yaml"],
}

# replacement values: wrong types, empty and boundary values, non-finite numbers, duplicates
VALUES = [None, True, False, 0, -1, 1, 2.5, -0.0, 1e308, 10 ** 400, math.nan, math.inf, "", "x", "a/b.npz",
          "itmcd.model/1", [], [1.0], ["a", "a"], ["a", "b"], [[1.0, 2.0]], {}, {"x": 1}, {1: 2}]


def _docs(schema: str) -> list:
    docs = [load_yaml(p) for p in FILES[schema]]
    if schema == "model":
        docs.append(model_to_dict(example_chain()))
    return docs


def _paths(x, prefix=()):
    yield prefix
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _paths(v, (*prefix, i))


def _mutate(doc, rng: random.Random):
    """One random change at a random place: a value replaced, a key deleted or added, an item dropped."""
    doc = copy.deepcopy(doc)
    path = rng.choice(list(_paths(doc))[1:])
    parent = doc
    for p in path[:-1]:
        parent = parent[p]
    last = path[-1]
    kind = rng.randrange(4)
    if kind == 0 or not isinstance(parent, dict | list):
        parent[last] = copy.deepcopy(rng.choice(VALUES))
    elif kind == 1:
        del parent[last]
    elif kind == 2 and isinstance(parent, dict):
        parent[rng.choice(["extra", "nme", 7])] = rng.choice(VALUES)
    else:
        parent[last] = copy.deepcopy(parent[last]) if not isinstance(parent[last], list) else parent[last][:-1]
    return doc


@pytest.mark.parametrize("schema", list(FILES))
def test_fast_check_never_passes_an_invalid_document(schema):
    validator = jsonschema.Draft202012Validator(schema_of(schema))
    rng = random.Random(schema)
    passed_invalid, n_invalid = [], 0
    for doc in _docs(schema):
        assert validator.is_valid(doc)
        for _ in range(400):
            bad = _mutate(doc, rng)
            valid = validator.is_valid(bad)
            n_invalid += not valid
            if conforms(bad, schema) and not valid:
                passed_invalid.append(bad)
    assert not passed_invalid
    assert n_invalid > 50  # the mutations do reach invalid documents


@pytest.mark.parametrize("schema", ["model", "demoset", "task"])
def test_fast_check_passes_the_projects_files(schema):
    for doc in _docs(schema):
        assert conforms(doc, schema)


def test_fast_check_decides_nothing_for_keywords_it_does_not_know():
    assert not conforms(load_yaml(FILES["mapping"][0]), "mapping")  # $ref, oneOf: jsonschema decides
