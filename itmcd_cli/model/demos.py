"""Demonstrations as arrays: a :class:`Demo` and a :class:`DemoSet` (no file I/O here)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Demo:
    """One demonstration: ``t (T,)`` seconds, ``states (T, n)``, ``actions (T, m)``, ``labels (T,)`` int."""

    id: str
    t: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    labels: np.ndarray | None = None
    source: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.states.shape[0])


@dataclass(frozen=True)
class DemoSet:
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    rate_hz: float
    demos: tuple[Demo, ...]
    label_names: tuple[str, ...] | None = None
    provenance: dict = field(default_factory=dict)
    path: str | None = None
    sha256: str | None = None

    def ref(self) -> dict:
        """``{path, sha256}`` of the folder this set was read from."""
        return {"path": self.path, "sha256": self.sha256}
