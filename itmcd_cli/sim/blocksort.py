"""Simulated block-sorting domain (paper §V-A) with a scripted, mouse-driven demonstrator.

Geometry (units: metres, seconds; top view of the table, x to the right, y away from the person)::

    y = 0.70 +----------------------------------------------+
             |   [ red ]        [ green ]        [ blue ]   |   bins: 0.16 x 0.16 squares centred at
    y = 0.52 |                                              |   (0.2, 0.6), (0.5, 0.6), (0.8, 0.6)
    y = 0.42 |  . . . . . . . pick region . . . . . . . .   |   blocks appear in x in [0.08, 0.92],
    y = 0.22 |  . . . left . . . . | . . . . right . . .    |   y in [0.22, 0.42] (left: x <= 0.48,
             |                     ( )                      |   right: x >= 0.52); gripper start area:
    y = 0.00 +----------------------------------------------+   disc of radius 0.04 at (0.5, 0.08)
           x = 0                                          x = 1

State (n = 11): ``e_x, e_y`` gripper, ``b_x, b_y`` block, ``r, g, b`` block colour in [0, 1],
``d_red, d_green, d_blue`` distance gripper-bin centre, ``d_block`` distance gripper-block.
Action (m = 3): ``de_x, de_y`` gripper displacement during the step (``e[t+1] = e[t] + de[t]``,
exactly), ``k`` = 1 while the gripper is closed.

Block physics: a closed gripper within ``GRASP_RADIUS`` of the block (or already holding it)
carries it rigidly, ``b[t+1] = b[t] + de[t]``. Opening while holding releases it: over a bin the
block drops into that bin (its position is clipped to the bin's interior and stays there), elsewhere
it stays where it was let go. Otherwise the block does not move.

Steps (labels): ``grasp`` (start area -> block, close), ``sort_<colour>`` (carry to the bin, open),
``return`` (back to the start area). Scenarios ``<colour>[-left|-right][-held]``: the block colour,
the half of the pick region the block appears in, and ``-held`` for a block that starts in the
closed gripper at the start area (steps ``sort_<colour>``, ``return``).

Demonstrator: minimum-jerk (bell-shaped speed) movements along curved paths (a seeded lateral bow),
a per-demo pace and per-movement duration variation (Fitts-like: longer moves take longer), an
occasional corrective sub-movement at the end of a reach, short pauses before closing and after
opening, and a smooth (AR(1)) hand tremor of about 0.8 mm. 10 Hz; a demo lasts about 10-20 s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .recording import Episode

__all__ = [
    "ACTION_NAMES",
    "BIN_CENTRES",
    "BIN_HALF",
    "COLOURS",
    "GRASP_RADIUS",
    "PICK_X",
    "PICK_Y",
    "RATE_HZ",
    "REGION_X",
    "SCENARIO_FORMS",
    "START_CENTRE",
    "START_RADIUS",
    "STATE_NAMES",
    "STEP_NAMES",
    "TABLE_X",
    "TABLE_Y",
    "Scenario",
    "generate",
    "over_bin",
    "parse_scenario",
    "physics_step",
    "simulate",
    "state_vectors",
]

DOMAIN = "blocksort"
RATE_HZ = 10.0
DT = 1.0 / RATE_HZ

STATE_NAMES = ("e_x", "e_y", "b_x", "b_y", "r", "g", "b", "d_red", "d_green", "d_blue", "d_block")
ACTION_NAMES = ("de_x", "de_y", "k")

TABLE_X = (0.0, 1.0)
TABLE_Y = (0.0, 0.7)
BIN_CENTRES = {"red": (0.2, 0.6), "green": (0.5, 0.6), "blue": (0.8, 0.6)}
BIN_HALF = 0.08
_BIN_INTERIOR = BIN_HALF - 0.02  # a dropped block's centre lies this close to the bin centre, at most
START_CENTRE = (0.5, 0.08)
START_RADIUS = 0.04
PICK_X = (0.08, 0.92)
PICK_Y = (0.22, 0.42)
REGION_X = {None: PICK_X, "left": (0.08, 0.48), "right": (0.52, 0.92)}
GRASP_RADIUS = 0.025

COLOURS = {
    "red": ((0.85, 0.10, 0.10), 0.05),
    "green": ((0.10, 0.80, 0.15), 0.05),
    "blue": ((0.10, 0.15, 0.85), 0.05),
}
"""Colour distributions: (mean rgb, std). Samples are truncated to mean +- 3 std and to [0, 1]."""

STEP_NAMES = ("grasp", "sort_red", "sort_green", "sort_blue", "return")
SCENARIO_FORMS = "<colour>[-left|-right][-held] with colour in red, green, blue (e.g. red, red-left, blue-held)"
_SCENARIO_RE = re.compile(r"^(red|green|blue)(?:-(left|right))?(-held)?$")
_BIN_XY = {c: np.asarray(v, dtype=float) for c, v in BIN_CENTRES.items()}


@dataclass(frozen=True)
class Scenario:
    colour: str
    region: str | None  # None (whole pick region), "left" or "right"
    held: bool

    @property
    def name(self) -> str:
        return self.colour + (f"-{self.region}" if self.region else "") + ("-held" if self.held else "")


def parse_scenario(scenario: str) -> Scenario:
    """Parse ``<colour>[-left|-right][-held]``; raises ValueError naming the valid forms."""
    m = _SCENARIO_RE.match(scenario)
    if m is None:
        raise ValueError(f"unknown blocksort scenario {scenario!r}; expected {SCENARIO_FORMS}")
    colour, region, held = m.group(1), m.group(2), m.group(3) is not None
    if held and region is not None:
        raise ValueError(
            f"blocksort scenario {scenario!r}: a held block starts in the gripper, so it has no table "
            f"region; use {colour}-held or {colour}-{region}"
        )
    return Scenario(colour, region, held)


def over_bin(xy: np.ndarray) -> str | None:
    """The colour of the bin under the point ``xy`` (shape (2,)), or None."""
    for colour, c in _BIN_XY.items():
        if np.all(np.abs(np.asarray(xy) - c) <= BIN_HALF):
            return colour
    return None


# ---------------------------------------------------------------------------------------------------
# demonstrator


def _minjerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


class _Script:
    """Accumulates the gripper path: ``points[i]`` is e_i; ``k[i]``, ``labels[i]`` belong to step i."""

    def __init__(self, start: np.ndarray, rng: np.random.Generator, pace: float):
        self.points = [np.asarray(start, dtype=float)]
        self.k: list[int] = []
        self.labels: list[str] = []
        self.rng = rng
        self.pace = pace

    @property
    def here(self) -> np.ndarray:
        return self.points[-1]

    def _segment(self, target: np.ndarray, duration: float, bow: float, k: int, label: str) -> None:
        p0 = self.here
        delta = target - p0
        n = max(2, int(round(duration * RATE_HZ)))
        s = _minjerk(np.arange(1, n + 1) / n)
        length = float(np.linalg.norm(delta))
        normal = np.array([-delta[1], delta[0]]) / length if length > 1e-9 else np.zeros(2)
        path = p0 + s[:, None] * delta + (bow * length * np.sin(np.pi * s))[:, None] * normal
        for p in path:
            self.points.append(p)
            self.k.append(k)
            self.labels.append(label)

    def reach(self, target: np.ndarray, k: int, label: str, precision: float) -> None:
        """A human aimed movement: a primary minimum-jerk stroke with a lateral bow that lands a
        little off target, then (usually) a short corrective sub-movement. ``precision`` is the
        std of the final landing error (m)."""
        rng = self.rng
        target = np.asarray(target, dtype=float)
        final = target + np.clip(rng.normal(0.0, precision, 2), -2.5 * precision, 2.5 * precision)
        delta = final - self.here
        length = float(np.linalg.norm(delta))
        unit = delta / length if length > 1e-9 else np.zeros(2)
        perp = np.array([-unit[1], unit[0]])
        duration = (1.2 + 4.5 * length) * self.pace * rng.uniform(0.85, 1.2)
        bow = rng.normal(0.0, 0.08)
        if length > 0.1 and rng.random() < 0.7:
            miss = length * rng.normal(-0.04, 0.03) * unit + rng.normal(0.0, 0.01) * perp
            self._segment(final + miss, duration, bow, k, label)
            self._segment(final, rng.uniform(0.4, 0.7) * self.pace, rng.normal(0.0, 0.05), k, label)
        else:
            self._segment(final, duration, bow, k, label)

    def pause(self, low: float, high: float, k: int, label: str) -> None:
        n = max(1, int(round(self.rng.uniform(low, high) * RATE_HZ)))
        for _ in range(n):
            self.points.append(self.here.copy())
            self.k.append(k)
            self.labels.append(label)

    def finish(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Add hand tremor and close the last sample; returns e (T, 2), k (T,), labels (T,)."""
        e = np.array(self.points)
        T = e.shape[0]
        noise = np.zeros((T, 2))
        rho, sigma = 0.8, 0.0008
        for i in range(1, T):
            noise[i] = rho * noise[i - 1] + self.rng.normal(0.0, sigma * np.sqrt(1 - rho**2), 2)
        e = clip_to_table(e + noise)
        k = np.array([*self.k, self.k[-1]], dtype=float)
        return e, k, [*self.labels, self.labels[-1]]


def _sample_colour(colour: str, rng: np.random.Generator) -> np.ndarray:
    mean, std = COLOURS[colour]
    mean = np.asarray(mean)
    c = np.clip(mean + rng.normal(0.0, std, 3), mean - 3 * std, mean + 3 * std)
    return np.clip(c, 0.0, 1.0)


def _sample_in_start(rng: np.random.Generator) -> np.ndarray:
    r = 0.6 * START_RADIUS * np.sqrt(rng.random())
    a = rng.uniform(0, 2 * np.pi)
    return np.asarray(START_CENTRE) + r * np.array([np.cos(a), np.sin(a)])


def physics_step(e: np.ndarray, e_next: np.ndarray, k: float, b: np.ndarray, holding: bool
                 ) -> tuple[np.ndarray, bool, str | None]:
    """The block over one step: gripper ``e (2,)`` -> ``e_next (2,)`` with command ``k``, block at ``b (2,)``.

    Returns the block's next position, whether the gripper holds it after the step, and the colour of the
    bin it was dropped into during the step (None: not dropped into a bin). The one physics of the domain:
    the demonstrator (:func:`simulate`) and the environment (:class:`itmcd_cli.sim.env.BlockSortEnv`) both
    step through it.
    """
    if k >= 0.5 and (holding or np.linalg.norm(e - b) <= GRASP_RADIUS):
        return b + (e_next - e), True, None
    if holding:
        colour = over_bin(e)
        if colour is not None:
            c = _BIN_XY[colour]
            return np.clip(b, c - _BIN_INTERIOR, c + _BIN_INTERIOR), False, colour
    return b.copy(), False, None


def _physics(e: np.ndarray, k: np.ndarray, b0: np.ndarray, held0: bool) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Block positions (T, 2) and holding flags (T,) for gripper path ``e`` and commands ``k``."""
    T = e.shape[0]
    b = np.empty((T, 2))
    holding = np.zeros(T, dtype=bool)
    b[0], holding[0] = b0, held0
    dropped_in: str | None = None
    for t in range(T - 1):
        b[t + 1], holding[t + 1], colour = physics_step(e[t], e[t + 1], k[t], b[t], bool(holding[t]))
        dropped_in = colour or dropped_in
    return b, holding, dropped_in


def clip_to_table(e: np.ndarray) -> np.ndarray:
    """Gripper positions ``(..., 2)`` kept on the table."""
    e = np.array(e, dtype=float)
    e[..., 0] = np.clip(e[..., 0], TABLE_X[0], TABLE_X[1])
    e[..., 1] = np.clip(e[..., 1], TABLE_Y[0], TABLE_Y[1])
    return e


def state_vectors(e: np.ndarray, b: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """States ``(T, 11)`` (:data:`STATE_NAMES`) from gripper ``e (T, 2)``, block ``b (T, 2)``, colour (3,)."""
    e, b = np.atleast_2d(e), np.atleast_2d(b)
    T = e.shape[0]
    d_bins = [np.linalg.norm(e - _BIN_XY[c], axis=1) for c in ("red", "green", "blue")]
    d_block = np.linalg.norm(e - b, axis=1)
    return np.column_stack([e, b, np.tile(colour, (T, 1)), *d_bins, d_block])


def simulate(scenario: str, rng: np.random.Generator) -> Episode:
    """One demonstration of ``scenario`` (see the module docstring), drawn from ``rng``.

    ``meta`` holds scenario, colour, region, held, rate_hz, units, the initial block position and
    the bin the block ended in; :func:`generate` adds id, seed and index.
    """
    sc = parse_scenario(scenario)
    pace = rng.uniform(0.85, 1.25)  # this person's overall speed for this demo
    colour = _sample_colour(sc.colour, rng)
    start = _sample_in_start(rng)
    sort_label = f"sort_{sc.colour}"
    bin_xy = _BIN_XY[sc.colour]
    drop_at = bin_xy + rng.uniform(-0.03, 0.03, 2)

    if sc.held:
        offset = rng.normal(0.0, 0.004, 2)
        b0, held0 = start + offset, True
        script = _Script(start, rng, pace)
        script.pause(0.2, 0.6, 1, sort_label)
    else:
        x_lo, x_hi = REGION_X[sc.region]
        b0 = np.array([rng.uniform(x_lo, x_hi), rng.uniform(*PICK_Y)])
        held0 = False
        script = _Script(start, rng, pace)
        script.pause(0.2, 0.8, 0, "grasp")
        script.reach(b0, 0, "grasp", precision=0.004)
        script.pause(0.2, 0.6, 0, "grasp")  # settle over the block before clicking
        script.pause(0.1, 0.1, 1, "grasp")  # the click: gripper closes
    script.reach(drop_at, 1, sort_label, precision=0.006)
    script.pause(0.1, 0.4, 1, sort_label)
    script.pause(0.1, 0.1, 0, sort_label)  # release
    script.pause(0.2, 0.6, 0, sort_label)  # watch the block drop
    script.reach(_sample_in_start(rng), 0, "return", precision=0.006)
    script.pause(0.3, 0.8, 0, "return")
    e, k, labels = script.finish()

    b, holding, dropped_in = _physics(e, k, b0, held0)
    if not sc.held and not holding[np.argmax(k >= 0.5) + 1]:
        raise RuntimeError("blocksort demonstrator missed the block")  # pragma: no cover - a sim bug
    if dropped_in != sc.colour:
        raise RuntimeError(f"blocksort demonstrator dropped the block in {dropped_in!r}")  # pragma: no cover

    T = e.shape[0]
    states = state_vectors(e, b, colour)
    de = np.zeros((T, 2))
    de[:-1] = np.diff(e, axis=0)
    actions = np.column_stack([de, k])
    meta = {
        "domain": DOMAIN,
        "scenario": sc.name,
        "colour": sc.colour,
        "region": sc.region,
        "held": sc.held,
        "rate_hz": RATE_HZ,
        "units": {"length": "m", "time": "s", "colour": "rgb in [0, 1]"},
        "block_start": [float(v) for v in b0],
        "block_end": [float(v) for v in b[-1]],
        "bin": dropped_in,
        "duration_s": float((T - 1) * DT),
    }
    return Episode(
        t=np.arange(T) * DT,
        states=states,
        actions=actions,
        labels=labels,
        state_names=STATE_NAMES,
        action_names=ACTION_NAMES,
        meta=meta,
    )


def generate(scenario: str, n: int, seed: int) -> list[Episode]:
    """``n`` demos of ``scenario``; demo ``i`` (id ``<scenario>_<iii>``, ``-`` -> ``_``) is drawn from
    child ``i`` of ``np.random.default_rng(seed).spawn(n)``, so it depends only on (seed, i)."""
    sc = parse_scenario(scenario)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    children = np.random.default_rng(seed).spawn(n)
    out = []
    for i, child in enumerate(children):
        ep = simulate(sc.name, child)
        meta = dict(ep.meta, id=f"{sc.name.replace('-', '_')}_{i:03d}", seed=int(seed), index=i)
        out.append(Episode(ep.t, ep.states, ep.actions, ep.labels, ep.state_names, ep.action_names, meta))
    return out
