"""The project's error type: a user mistake reported as one line, exit code 2."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class ItmcdError(Exception):
    """Bad input or usage, shown to the user as ``FILE: $.field: what was expected``.

    ``where`` is the file (or option) at fault, ``field`` a JSON-path-like location inside it
    (``$.nodes[2].dynamics.Sigma``), ``message`` what was expected or found.
    """

    def __init__(self, message: str, *, where: str | None = None, field: str | None = None):
        self.message = message
        self.where = where
        self.field = field
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.where, self.field) if p]
        return ": ".join([*parts, self.message])


def nearest(target: str, candidates: Iterable[str], n: int = 3, *, fallback: bool = True,
            cutoff: float = 0.4) -> list[str]:
    """Candidates closest to ``target`` (difflib ratio >= ``cutoff``), best first: the "did you mean" of an
    error; with ``fallback`` and none that close, the closest ones anyway."""
    cands = list(dict.fromkeys(candidates))
    near = difflib.get_close_matches(target, cands, n=n, cutoff=cutoff)
    if not near and fallback:
        near = difflib.get_close_matches(target, cands, n=n, cutoff=0.0)
    return near
