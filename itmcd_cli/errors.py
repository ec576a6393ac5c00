"""The project's error type: a user mistake reported as one line, exit code 2."""

from __future__ import annotations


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
