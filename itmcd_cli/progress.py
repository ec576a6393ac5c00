"""A progress display on stderr: only on a terminal and unless --quiet."""

from __future__ import annotations

import sys


class Progress:
    """Per-candidate lines with the current log-likelihood; silent when stderr is not a TTY or quiet."""

    def __init__(self, total: int, *, quiet: bool = False, stream=None):
        self.total = total
        self.count = 0
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()

    def _write(self, text: str, end: str = "") -> None:
        if self.enabled:
            self.stream.write("\r\033[K" + text + end)
            self.stream.flush()

    def iteration(self, name: str):
        """A callback(iteration, loglik) for one candidate's EM."""

        def cb(it: int, ll: float) -> None:
            self._write(f"[{self.count + 1}/{self.total}] {name}: EM iteration {it}, loglik {ll:.2f}")

        return cb

    def done(self, name: str, entry: dict) -> None:
        self.count += 1
        em = entry.get("em", {})
        self._write(f"[{self.count}/{self.total}] {name}: loglik {em.get('loglik', float('nan')):.2f}, "
                    f"{em.get('iterations', 0)} iterations, {entry.get('runtime_s', 0):.1f}s", end="\n")
