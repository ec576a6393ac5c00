"""Simulated planar pushing domain: reach -> push -> retract, by operators of different styles.

Geometry (units: metres, seconds; top view of the table, x to the right, y away from the person)::

    y = 0.70 +----------------------------------------------+
             |                                              |
    y = 0.50 |            . . object region . .    (G)      |   goal G: disc of radius 0.02 around
             |            .                   .             |   (0.80, 0.45) (a demo's goal is drawn
    y = 0.25 |            . . . . . . . . . . .             |   in it); objects appear in
             |   (H)                  [B]                   |   x in [0.32, 0.52], y in [0.25, 0.50]
    y = 0.00 +----------------------------------------------+   home H: disc of radius 0.03 at
           x = 0                                          x = 1  (0.15, 0.10); button B at (0.55, 0.12)

State (n = 9): ``e_x, e_y`` gripper, ``o_x, o_y`` object centre, ``d_obj = |e - o|``,
``d_goal = |o - goal|``, ``d_home = |e - home|``, ``d_button = |e - button|`` (button: the top of the
plunger at rest), ``btn`` the plunger's depression (all m). Action (m = 2): ``de_x, de_y`` gripper
displacement during the step (``e[t+1] = e[t] + de[t]``, exactly, m). There is deliberately no "press
command" channel: a 0/1 command that is 0 throughout the base task would let an existing primitive
absorb the plunger as a lag driven by it (its coefficients are free there); the plunger follows the
gripper, so its law involves ``de``, whose coefficients the base task pins to 0.

Physics (the same for every operator and scenario):

- contact: at step t the gripper pushes the object when ``|e_t - o_t| <= CONTACT`` (0.04 m: object
  radius 0.025 + gripper radius 0.015) and it moves towards the object, within 60 degrees of the
  direction to its centre (``de_t . (o_t - e_t) > PUSH_COS |de_t| |o_t - e_t|``, PUSH_COS = 0.5, a
  friction cone); then the object is carried along, ``o[t+1] = o[t] + de[t]`` (exactly); otherwise
  ``o[t+1] = o[t]``.
- button: a spring-loaded plunger whose top rests at ``BUTTON`` and is pressed in -y. While the
  gripper is on it (``|e_x - BUTTON_x| <= BUTTON_HALF`` and ``e_y < BUTTON_y``) it is held down to the
  gripper, ``btn = min(BUTTON_y - e_y, BUTTON_TRAVEL)`` (so ``btn[t+1] = btn[t] - de_y[t]`` while it is
  pressed); otherwise the spring returns it, ``btn[t+1] = BUTTON_LAG * btn[t]`` (0.5).

Steps (labels): ``reach`` (home -> a stand-off point behind the object, on the line goal -> object),
``push`` (advance to contact, push the object onto the goal), ``retract`` (back to the home disc).
Scenario ``<operator>-press`` inserts ``press`` after ``push``: the gripper moves over the button,
pushes the plunger 3 cm in, holds it there for about 1.5 s and lets it back up, then
retracts. In the base task ``btn`` is always 0 while the gripper moves freely, so every
primitive of it has learned that ``btn`` does not follow ``de``: no primitive of the base task explains
the plunger's dynamics. Every step lasts at least ``MIN_STEP_S`` = 1.5 s (the recommended preset drops
phases shorter than 1 s).

Operators (:data:`OPERATORS`): same physics, different policies. Each has a pace (movement durations
x0.65 (bob) .. x1.45 (carol), each demo x0.92..1.08 of it), a signed lateral bow of the strokes (path
curvature), a stand-off distance behind the object before pushing, pause lengths, a probability of a
corrective sub-movement at the end of an aimed movement, and a hand-tremor amplitude (smooth AR(1)).
Movements are minimum-jerk strokes (bell-shaped speed). 10 Hz; a demo lasts about 8-20 s.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .recording import Episode

__all__ = [
    "ACTION_NAMES",
    "BUTTON",
    "BUTTON_HALF",
    "BUTTON_TRAVEL",
    "CONTACT",
    "GOAL",
    "HOME",
    "MIN_STEP_S",
    "OBJECT_X",
    "OBJECT_Y",
    "OPERATORS",
    "PUSH_COS",
    "RATE_HZ",
    "SCENARIO_FORMS",
    "STATE_NAMES",
    "STEP_NAMES",
    "Operator",
    "Scenario",
    "generate",
    "parse_scenario",
    "physics",
    "simulate",
]

DOMAIN = "push"
RATE_HZ = 10.0
DT = 1.0 / RATE_HZ

STATE_NAMES = ("e_x", "e_y", "o_x", "o_y", "d_obj", "d_goal", "d_home", "d_button", "btn")
ACTION_NAMES = ("de_x", "de_y")
STEP_NAMES = ("reach", "push", "press", "retract")

TABLE_X = (0.0, 1.0)
TABLE_Y = (0.0, 0.7)
HOME = (0.15, 0.10)
HOME_RADIUS = 0.03
GOAL = (0.80, 0.45)
GOAL_RADIUS = 0.02
BUTTON = (0.55, 0.12)
BUTTON_HALF = 0.02    # half width of the plunger (m)
BUTTON_TRAVEL = 0.04  # the plunger bottoms out this far in (m)
PRESS_DEPTH = 0.03    # how far the demonstrator pushes it in (m)
OBJECT_X = (0.32, 0.52)
OBJECT_Y = (0.25, 0.50)
CONTACT = 0.04
BUTTON_LAG = 0.5
MIN_STEP_S = 1.5
PUSH_COS = 0.5  # the gripper pushes when it moves within 60 degrees of the direction to the object


@dataclass(frozen=True)
class Operator:
    """A demonstrator's style: pace (duration factor), bow (signed lateral bow, fraction of the stroke
    length), standoff (m behind the object before pushing), pause (s, (low, high)), p_correct
    (probability of a corrective sub-movement), tremor (m, std of the smooth hand tremor)."""

    pace: float
    bow: float
    standoff: float
    pause: tuple[float, float]
    p_correct: float
    tremor: float


OPERATORS = {
    "alice": Operator(pace=1.0, bow=0.04, standoff=0.07, pause=(0.2, 0.5), p_correct=0.3, tremor=0.0006),
    "bob": Operator(pace=0.65, bow=0.16, standoff=0.10, pause=(0.0, 0.2), p_correct=0.1, tremor=0.0010),
    "carol": Operator(pace=1.45, bow=-0.10, standoff=0.06, pause=(0.6, 1.2), p_correct=0.8, tremor=0.0015),
}
SUBTASKS = ("press",)
SCENARIO_FORMS = "<operator>[-press] with operator in " + ", ".join(OPERATORS) + " (e.g. alice, bob-press)"
_SCENARIO_RE = re.compile(r"^([a-z]+)(?:-(press))?$")


@dataclass(frozen=True)
class Scenario:
    operator: str
    subtask: str | None  # None (the base task) or "press"

    @property
    def name(self) -> str:
        return self.operator + (f"-{self.subtask}" if self.subtask else "")

    @property
    def steps(self) -> tuple[str, ...]:
        return ("reach", "push", *([self.subtask] if self.subtask else []), "retract")


def parse_scenario(scenario: str) -> Scenario:
    """Parse ``<operator>[-press]``; raises ValueError naming the valid forms."""
    m = _SCENARIO_RE.match(str(scenario))
    if m is None or m.group(1) not in OPERATORS:
        raise ValueError(f"unknown push scenario {scenario!r}; expected {SCENARIO_FORMS}")
    return Scenario(m.group(1), m.group(2))


# ---------------------------------------------------------------------------------------------------
# demonstrator


def _minjerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


class _Script:
    """The planned gripper path: ``points[i]`` is e_i; ``labels[i]`` belongs to step i."""

    def __init__(self, start: np.ndarray, rng: np.random.Generator, op: Operator, pace: float):
        self.points = [np.asarray(start, dtype=float)]
        self.labels: list[str] = []
        self.rng, self.op, self.pace = rng, op, pace

    @property
    def here(self) -> np.ndarray:
        return self.points[-1]

    def stroke(self, target, duration: float, bow: float, label: str) -> None:
        """A minimum-jerk stroke to ``target`` over ``duration`` s, bowed sideways by ``bow`` x length."""
        p0 = self.here
        delta = np.asarray(target, dtype=float) - p0
        n = max(2, int(round(duration * RATE_HZ)))
        s = _minjerk(np.arange(1, n + 1) / n)
        length = float(np.linalg.norm(delta))
        normal = np.array([-delta[1], delta[0]]) / length if length > 1e-9 else np.zeros(2)
        for q in p0 + s[:, None] * delta + (bow * length * np.sin(np.pi * s))[:, None] * normal:
            self.points.append(q)
            self.labels.append(label)

    def aimed(self, target, label: str, base_s: float, precision: float) -> None:
        """An aimed movement: a primary stroke (Fitts-like duration, the operator's bow) that may land a
        little short and off the line, then a corrective sub-movement."""
        rng, op = self.rng, self.op
        target = np.asarray(target, dtype=float)
        final = target + np.clip(rng.normal(0.0, precision, 2), -2.5 * precision, 2.5 * precision)
        delta = final - self.here
        length = float(np.linalg.norm(delta))
        unit = delta / length if length > 1e-9 else np.zeros(2)
        duration = (base_s + 2.5 * length) * self.pace * rng.uniform(0.92, 1.08)
        bow = op.bow + rng.normal(0.0, 0.02)
        if length > 0.1 and rng.random() < op.p_correct:
            miss = length * rng.uniform(-0.08, -0.03) * unit + rng.normal(0.0, 0.008) * np.array([-unit[1], unit[0]])
            self.stroke(final + miss, duration, bow, label)
            self.stroke(final, rng.uniform(0.5, 0.8) * self.pace, 0.0, label)
        else:
            self.stroke(final, duration, bow, label)

    def pause(self, seconds: float, label: str) -> None:
        for _ in range(int(round(seconds * RATE_HZ))):
            self.points.append(self.here.copy())
            self.labels.append(label)

    def op_pause(self, label: str, scale: float = 1.0) -> None:
        self.pause(scale * self.rng.uniform(*self.op.pause), label)

    def hold_until(self, label: str, seconds: float, *, final: bool = False) -> None:
        """Stand still until step ``label`` has lasted ``seconds`` (the ``final`` step's last point starts no
        step): a fast operator's short step is held, so that none is shorter than :data:`MIN_STEP_S`."""
        have = sum(lab == label for lab in self.labels) - (1 if final else 0)
        for _ in range(int(np.ceil(seconds * RATE_HZ - 1e-9)) - have):
            self.points.append(self.here.copy())
            self.labels.append(label)

    def finish(self) -> tuple[np.ndarray, list[str]]:
        """Add the operator's hand tremor; returns e (T, 2), labels (T,)."""
        e = np.array(self.points)
        T = e.shape[0]
        noise = np.zeros((T, 2))
        rho, sigma = 0.8, self.op.tremor
        for i in range(1, T):
            noise[i] = rho * noise[i - 1] + self.rng.normal(0.0, sigma * np.sqrt(1 - rho**2), 2)
        e = e + noise
        e[:, 0] = np.clip(e[:, 0], *TABLE_X)
        e[:, 1] = np.clip(e[:, 1], *TABLE_Y)
        return e, [*self.labels, self.labels[-1]]


def _in_disc(centre, radius: float, rng: np.random.Generator) -> np.ndarray:
    r = radius * np.sqrt(rng.random())
    a = rng.uniform(0, 2 * np.pi)
    return np.asarray(centre, dtype=float) + r * np.array([np.cos(a), np.sin(a)])


def physics(e: np.ndarray, o0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object positions (T, 2), contact flags (T,) (step t pushes) and plunger depression (T,) for the
    gripper path ``e (T, 2)`` (see the module docstring)."""
    T = e.shape[0]
    o = np.empty((T, 2))
    btn = np.zeros(T)
    contact = np.zeros(T, dtype=bool)
    o[0] = o0
    bx, by = BUTTON
    for t in range(T - 1):
        de = e[t + 1] - e[t]
        rel = o[t] - e[t]
        dist, speed = float(np.linalg.norm(rel)), float(np.linalg.norm(de))
        contact[t] = bool(dist <= CONTACT and float(de @ rel) > PUSH_COS * dist * speed)
        o[t + 1] = o[t] + de if contact[t] else o[t]
        if abs(e[t + 1, 0] - bx) <= BUTTON_HALF and e[t + 1, 1] < by:
            btn[t + 1] = min(by - e[t + 1, 1], BUTTON_TRAVEL)
        else:
            btn[t + 1] = BUTTON_LAG * btn[t]
    return o, contact, btn


def simulate(scenario: str, rng: np.random.Generator) -> Episode:
    """One demonstration of ``scenario`` (see the module docstring), drawn from ``rng``.

    ``meta`` holds scenario, operator, subtask, rate_hz, units, object start/end, goal, and each step's
    duration; :func:`generate` adds id, seed and index.
    """
    sc = parse_scenario(scenario)
    op = OPERATORS[sc.operator]
    pace = op.pace * rng.uniform(0.92, 1.08)
    home0 = _in_disc(HOME, 0.6 * HOME_RADIUS, rng)
    goal = _in_disc(GOAL, GOAL_RADIUS, rng)
    o0 = np.array([rng.uniform(*OBJECT_X), rng.uniform(*OBJECT_Y)])
    u = (goal - o0) / np.linalg.norm(goal - o0)  # push direction
    standoff = op.standoff * rng.uniform(0.9, 1.1)

    s = _Script(home0, rng, op, pace)
    s.op_pause("reach", 0.5)
    s.aimed(o0 - standoff * u, "reach", base_s=1.9, precision=0.004)
    s.op_pause("reach")
    s.hold_until("reach", MIN_STEP_S)
    # push: advance to contact (along the line to the object's centre), then carry it onto the goal
    to_obj = o0 - s.here
    contact_at = o0 - CONTACT * to_obj / np.linalg.norm(to_obj)
    s.stroke(contact_at, max(0.4, 6.0 * (standoff - CONTACT)) * pace, 0.0, "push")
    offset = contact_at - o0
    s.stroke(goal + offset, (1.6 + 2.5 * float(np.linalg.norm(goal - o0))) * pace * rng.uniform(0.92, 1.08),
             0.3 * op.bow + rng.normal(0.0, 0.01), "push")
    s.op_pause("push")
    s.hold_until("push", MIN_STEP_S)
    if sc.subtask == "press":
        above = np.asarray(BUTTON) + np.array([rng.normal(0.0, 0.003), 0.012])
        s.aimed(above, "press", base_s=1.2, precision=0.002)
        s.op_pause("press", 0.5)                                           # settle over the button
        s.stroke(above - [0.0, 0.012 + PRESS_DEPTH], rng.uniform(0.8, 1.1) * pace, 0.0, "press")  # push in
        s.pause(rng.uniform(1.4, 1.7), "press")                            # hold it down
        s.stroke(above, rng.uniform(0.6, 0.8) * pace, 0.0, "press")        # let it back up
        s.hold_until("press", MIN_STEP_S)
    s.aimed(_in_disc(HOME, 0.6 * HOME_RADIUS, rng), "retract", base_s=1.8, precision=0.005)
    s.op_pause("retract")
    s.pause(0.3, "retract")
    s.hold_until("retract", MIN_STEP_S, final=True)
    e, labels = s.finish()

    o, contact, btn = physics(e, o0)
    durations = {}
    for lab in labels[:-1]:
        durations[lab] = durations.get(lab, 0.0) + DT
    if [k for k in durations] != list(sc.steps) or min(durations.values()) < MIN_STEP_S - 1e-9:
        raise RuntimeError(f"push demonstrator: steps {durations}")  # pragma: no cover - a sim bug
    if np.linalg.norm(o[-1] - goal) > 0.02:
        raise RuntimeError("push demonstrator missed the goal")  # pragma: no cover - a sim bug
    first_push = labels.index("push")
    if np.any(contact[:first_push]):
        raise RuntimeError("push demonstrator touched the object while reaching")  # pragma: no cover

    T = e.shape[0]
    states = np.column_stack([
        e, o, np.linalg.norm(e - o, axis=1), np.linalg.norm(o - goal, axis=1),
        np.linalg.norm(e - np.asarray(HOME), axis=1), np.linalg.norm(e - np.asarray(BUTTON), axis=1), btn,
    ])
    de = np.zeros((T, 2))
    de[:-1] = np.diff(e, axis=0)
    actions = de
    meta = {
        "domain": DOMAIN,
        "scenario": sc.name,
        "operator": sc.operator,
        "subtask": sc.subtask,
        "rate_hz": RATE_HZ,
        "units": {"length": "m", "time": "s", "btn": "m (plunger depression)"},
        "pace": float(pace),
        "goal": [float(v) for v in goal],
        "object_start": [float(v) for v in o0],
        "object_end": [float(v) for v in o[-1]],
        "step_durations_s": {k: round(v, 6) for k, v in durations.items()},
        "duration_s": float((T - 1) * DT),
    }
    return Episode(t=np.arange(T) * DT, states=states, actions=actions, labels=labels,
                   state_names=STATE_NAMES, action_names=ACTION_NAMES, meta=meta)


def generate(scenario: str, n: int, seed: int) -> list[Episode]:
    """``n`` demos of ``scenario``; demo ``i`` (id ``<scenario>_<iii>``, ``-`` -> ``_``) is drawn from
    child ``i`` of ``np.random.default_rng(seed).spawn(n)``, so it depends only on (seed, i)."""
    sc = parse_scenario(scenario)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out = []
    for i, child in enumerate(np.random.default_rng(seed).spawn(n)):
        ep = simulate(sc.name, child)
        meta = dict(ep.meta, id=f"{sc.name.replace('-', '_')}_{i:03d}", seed=int(seed), index=i)
        out.append(Episode(ep.t, ep.states, ep.actions, ep.labels, ep.state_names, ep.action_names, meta))
    return out
