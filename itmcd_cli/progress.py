"""The one progress display: a status line on stderr, rewritten in place, only on a terminal and
unless ``quiet``; :meth:`Progress.line` leaves a permanent line (a finished candidate)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``show(text)`` rewrites the status line (at most every ``interval`` s); ``line(text)`` prints a
    line that stays; ``close()`` clears the status line. Silent when quiet or stderr is not a TTY."""

    def __init__(self, *, quiet: bool = False, stream=None, interval: float = 0.2):
        self.stream = stream or sys.stderr
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = interval
        self._last = 0.0
        self._shown = False

    def show(self, text: str) -> None:
        now = time.monotonic()
        if not self.enabled or now - self._last < self.interval:
            return
        self._last = now
        self.stream.write("\r\033[K" + text)
        self.stream.flush()
        self._shown = True

    def line(self, text: str) -> None:
        if self.enabled:
            self.stream.write("\r\033[K" + text + "\n")
            self.stream.flush()
            self._shown = False

    def close(self) -> None:
        if self._shown:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self._shown = False

    def bytes_reader(self, label: str, total: int):
        """A callback(bytes done) for reading ``total`` bytes of ``label``; ``.base`` offsets later files."""
        prog = self

        step = max(total // 200, 1 << 16)

        class _Bytes:
            base = 0
            next_at = 0

            def __call__(self, done: int) -> None:  # called per record: cheap unless a step was passed
                pos = self.base + done
                if not prog.enabled or pos < self.next_at:
                    return
                self.next_at = pos + step
                prog.show(f"itmcd: reading {label} {100.0 * pos / max(total, 1):5.1f}% "
                          f"({pos / 1e6:.1f} / {total / 1e6:.1f} MB)")

        return _Bytes()

    def candidates(self, total: int):
        """Callbacks for ``correct``: ``iteration(name)`` -> callback(it, loglik), ``done(name, entry)``."""
        return _Candidates(self, total)


class _Candidates:
    def __init__(self, progress: Progress, total: int):
        self.progress, self.total, self.count = progress, total, 0

    def iteration(self, name: str):
        def cb(it: int, ll: float) -> None:
            self.progress.show(f"[{self.count + 1}/{self.total}] {name}: EM iteration {it}, loglik {ll:.2f}")

        return cb

    def done(self, name: str, entry: dict) -> None:
        self.count += 1
        em = entry.get("em", {})
        self.progress.line(f"[{self.count}/{self.total}] {name}: loglik {em.get('loglik', float('nan')):.2f}, "
                           f"{em.get('iterations', 0)} iterations, {entry.get('runtime_s', 0):.1f}s")
