"""Model files (``itmcd.model/1``): a :class:`~itmcd_cli.model.task.Model` to and from YAML, validated.

Errors name the file and the field (``FILE: $.nodes[2].dynamics.Sigma: not positive definite``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.files import dump_yaml, read_validated, validate
from itmcd_cli.model.task import GMM, Dynamics, Features, Heading, Model, Node, Policy, check_likelihood


def _arr(x) -> list:
    return np.asarray(x, dtype=float).tolist()


def model_to_dict(model: Model) -> dict:
    """Plain data in the order of the file format (``itmcd.model/1``)."""
    nodes = []
    for nd in model.nodes:
        dyn = {"A": _arr(nd.dynamics.A), "B": _arr(nd.dynamics.B), "Sigma": _arr(nd.dynamics.Sigma)}
        if nd.dynamics.c is not None:
            dyn["c"] = _arr(nd.dynamics.c)
        if nd.dynamics.V is not None:
            dyn["V"] = _arr(nd.dynamics.V)
        entry = {"id": int(nd.id), "name": nd.name, "init": _arr(nd.init), "term": _arr(nd.term), "dynamics": dyn}
        for key in ("policy", "controller"):
            pol = getattr(nd, key)
            if pol is not None:
                entry[key] = {"K": _arr(pol.K), "k": _arr(pol.k), "Sigma": _arr(pol.Sigma)}
        if nd.heading is not None:
            h = nd.heading
            entry["heading"] = {"channels": list(h.channels), "K": _arr(h.K), "k": _arr(h.k), "spread": float(h.spread)}
        nodes.append(entry)
    doc = {
        "format": "itmcd.model/1",
        "name": model.name,
        "state_names": list(model.state_names),
        "action_names": list(model.action_names),
    }
    if model.rate_hz is not None:
        doc["rate_hz"] = float(model.rate_hz)
    if model.pace is not None:
        doc["pace"] = [float(v) for v in model.pace]
    if model.constants:
        doc["constants"] = list(model.constants)
    doc |= {
        "features": {"mean": _arr(model.features.mean), "scale": _arr(model.features.scale)},
        "nodes": nodes,
        "edges": [[int(a), int(b)] for a, b in model.edges],
        "start": [int(s) for s in model.start],
    }
    if model.gmm is not None:
        g = model.gmm
        doc["gmm"] = {"weights": _arr(g.weights), "means": _arr(g.means), "covariances": _arr(g.covariances)}
        doc["gmm"]["center"] = _arr(g.center)
        doc["gmm"]["scale"] = _arr(g.scale)
    doc["trained_on"] = [dict(t) for t in model.trained_on]
    doc["hyper"] = dict(model.hyper)
    if model.refit:
        doc["refit"] = {"demos": dict(model.refit["demos"]),
                        "share": [{"id": int(k), "share": float(v)} for k, v in model.refit["share"].items()]}
        if model.refit.get("new"):
            doc["refit"]["new"] = [int(i) for i in model.refit["new"]]
    doc["provenance"] = dict(model.provenance)
    return doc


def _matrix(doc: dict, key: str, shape: tuple[int, ...], where: str, fld: str) -> np.ndarray:
    value = doc[key]
    try:
        arr = np.asarray(value, dtype=float)
    except ValueError:
        raise ItmcdError(f"expected a {'x'.join(map(str, shape))} array (ragged rows)", where=where,
                         field=f"{fld}.{key}") from None
    if arr.shape != shape:
        what = f"{shape[0]} numbers" if len(shape) == 1 else f"a {'x'.join(map(str, shape))} matrix"
        raise ItmcdError(f"expected {what}, got shape {arr.shape}", where=where, field=f"{fld}.{key}")
    return arr


def _check_pd(S: np.ndarray, where: str, fld: str) -> np.ndarray:
    if not np.allclose(S, S.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(S).max(initial=0.0))):
        raise ItmcdError("not symmetric", where=where, field=fld)
    try:
        np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise ItmcdError("not positive definite", where=where, field=fld) from None
    return S


def _covariance(doc: dict, key: str, size: int, where: str, fld: str) -> np.ndarray:
    return _check_pd(_matrix(doc, key, (size, size), where, fld), where, f"{fld}.{key}")


def _inverse_gram(doc: dict, size: int, constants: list[int], where: str, fld: str) -> np.ndarray:
    """``V``: positive definite over the regressors, but for the rows and columns of the model's constants
    (state indices), which are 0 (not regressors: docs/choices.md 40)."""
    V = _matrix(doc, "V", (size, size), where, fld)
    if constants and (np.any(V[constants]) or np.any(V[:, constants])):
        raise ItmcdError("rows and columns of the model's constants must be 0", where=where, field=f"{fld}.V")
    keep = np.setdiff1d(np.arange(size), constants)
    _check_pd(V[np.ix_(keep, keep)], where, f"{fld}.V")
    return V


def _heading(hd: dict, n: int, m: int, where: str, fld: str) -> Heading:
    """A node's heading: distinct action channels in range, K (j, n), k (j,) (the schema and :func:`validate`
    have already made the spread a positive finite number)."""
    ch = [int(c) for c in hd["channels"]]
    if len(set(ch)) != len(ch) or len(ch) < 2 or any(not 0 <= c < m for c in ch):
        raise ItmcdError(f"expected at least 2 distinct action channels in 0..{m - 1}, got {ch}", where=where,
                         field=f"{fld}.channels")
    return Heading(tuple(ch), _matrix(hd, "K", (len(ch), n), where, fld), _matrix(hd, "k", (len(ch),), where, fld),
                   float(hd["spread"]))


def model_from_dict(doc: dict, where: str = "<model>") -> Model:
    """Validate (schema, then shapes, ids and covariances) and build a :class:`Model`."""
    validate(doc, "model", where)
    n, m = len(doc["state_names"]), len(doc["action_names"])
    d = n + 1
    for j, name in enumerate(doc.get("constants", ())):
        if name not in doc["state_names"]:
            raise ItmcdError(f"{name!r} is not one of the state names", where=where, field=f"$.constants[{j}]")
    constants = [doc["state_names"].index(name) for name in doc.get("constants", ())]
    mean = _matrix(doc["features"], "mean", (n,), where, "$.features")
    scale = _matrix(doc["features"], "scale", (n,), where, "$.features")
    nodes = []
    ids: set[int] = set()
    for i, nd in enumerate(doc["nodes"]):
        fld = f"$.nodes[{i}]"
        if nd["id"] in ids:
            raise ItmcdError(f"duplicate node id {nd['id']}", where=where, field=f"{fld}.id")
        ids.add(nd["id"])
        init = _matrix(nd, "init", (d,), where, fld)
        term = _matrix(nd, "term", (d,), where, fld)
        dd, dfld = nd["dynamics"], f"{fld}.dynamics"
        dyn = Dynamics(
            A=_matrix(dd, "A", (n, n), where, dfld),
            B=_matrix(dd, "B", (n, m), where, dfld),
            Sigma=_covariance(dd, "Sigma", n, where, dfld),
            c=_matrix(dd, "c", (n,), where, dfld) if "c" in dd else None,
            V=_inverse_gram(dd, n + m + ("c" in dd), constants, where, dfld) if "V" in dd else None,
        )
        pols = {}
        for key in ("policy", "controller"):
            if key in nd:
                pd, pfld = nd[key], f"{fld}.{key}"
                pols[key] = Policy(_matrix(pd, "K", (m, n), where, pfld), _matrix(pd, "k", (m,), where, pfld),
                                   _covariance(pd, "Sigma", m, where, pfld) if m else np.zeros((0, 0)))
        heading = _heading(nd["heading"], n, m, where, f"{fld}.heading") if "heading" in nd else None
        nodes.append(Node(int(nd["id"]), nd["name"], init, term, dyn, pols.get("policy"), pols.get("controller"),
                          heading))
    for j, (a, b) in enumerate(doc["edges"]):
        for x in (a, b):
            if x not in ids:
                raise ItmcdError(f"edge refers to unknown node id {x}", where=where, field=f"$.edges[{j}]")
    for j, s in enumerate(doc["start"]):
        if s not in ids:
            raise ItmcdError(f"unknown node id {s}", where=where, field=f"$.start[{j}]")
    gmm = None
    if "gmm" in doc:
        g = doc["gmm"]
        C = len(g["weights"])
        if "center" in g and "scale" in g:
            center = _matrix(g, "center", (n + m,), where, "$.gmm")
            gscale = _matrix(g, "scale", (n + m,), where, "$.gmm")
        else:  # written without its standardisation: the state features and unscaled actions
            center, gscale = np.r_[mean, np.zeros(m)], np.r_[scale, np.ones(m)]
        covs = _matrix(g, "covariances", (C, n + m, n + m), where, "$.gmm")
        for c in range(C):
            _check_pd(covs[c], where, f"$.gmm.covariances[{c}]")
        gmm = GMM(_matrix(g, "weights", (C,), where, "$.gmm"), _matrix(g, "means", (C, n + m), where, "$.gmm"),
                  covs, center, gscale)
    model = Model(
        name=doc["name"],
        state_names=tuple(doc["state_names"]),
        action_names=tuple(doc["action_names"]),
        features=Features(mean, scale),
        nodes=tuple(nodes),
        edges=tuple((int(a), int(b)) for a, b in doc["edges"]),
        start=tuple(int(s) for s in doc["start"]),
        gmm=gmm,
        trained_on=tuple(dict(t) for t in doc.get("trained_on", [])),
        rate_hz=float(doc["rate_hz"]) if "rate_hz" in doc else None,
        pace=(float(doc["pace"][0]), float(doc["pace"][1])) if "pace" in doc else None,
        constants=tuple(doc.get("constants", ())),
        hyper=dict(doc.get("hyper") or {}),
        refit=_refit(doc, ids, where),
        provenance=dict(doc.get("provenance") or {}),
    )
    check_likelihood(model, where)
    return model


def _refit(doc: dict, ids: set[int], where: str) -> dict:
    if "refit" not in doc:
        return {}
    share = {int(e["id"]): float(e["share"]) for e in doc["refit"]["share"]}
    for j, e in enumerate(doc["refit"]["share"]):
        if e["id"] not in ids:
            raise ItmcdError(f"unknown node id {e['id']}", where=where, field=f"$.refit.share[{j}].id")
    new = [int(i) for i in doc["refit"].get("new", [])]
    for j, i in enumerate(new):
        if i not in ids or i in share:
            what = "unknown node id" if i not in ids else "a refitted existing node listed as new:"
            raise ItmcdError(f"{what} {i}", where=where, field=f"$.refit.new[{j}]")
    return {"demos": dict(doc["refit"]["demos"]), "share": share, **({"new": new} if new else {})}


def read_model(path: Path) -> Model:
    """Read and validate a model file; errors name the file and the field."""
    path = Path(path)
    if path.is_dir() and (path / "model.yaml").exists():
        path = path / "model.yaml"
    return model_from_dict(read_validated(path, "model"), str(path))


def model_yaml(model: Model) -> str:
    return dump_yaml(model_to_dict(model))


def write_model(path: Path, model: Model) -> None:
    Path(path).write_text(model_yaml(model))
