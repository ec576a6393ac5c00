"""A steppable block-sorting environment: the demonstrator's physics (:func:`blocksort.physics_step`), driven
by actions from outside (an executor).

    env = BlockSortEnv()
    s = env.reset("red-left", seed=3)          # state (11,), blocksort.STATE_NAMES
    s = env.step(np.array([0.01, 0.02, 0.0]))   # action (3,): de_x, de_y, k
    env.success, env.timeout, env.t

Per step: the gripper moves by (de_x, de_y), kept on the table; the block follows
:func:`blocksort.physics_step` (closing on it within ``GRASP_RADIUS`` attaches it, opening over a bin
drops it in). Success (every scenario): the block lies in the bin of its colour (dropped there and not
picked up again) and the gripper is back in the start area (a disc of ``START_RADIUS`` around
``START_CENTRE``) with the gripper open, within ``time_limit_s`` (default 40 s, 400 steps at 10 Hz; the
demonstrator takes 10-20 s).
"""

from __future__ import annotations

import numpy as np

from . import blocksort as bs

TIME_LIMIT_S = 40.0


class BlockSortEnv:
    """The block-sorting domain as an environment (see the module docstring)."""

    domain = "blocksort"
    state_names = bs.STATE_NAMES
    action_names = bs.ACTION_NAMES
    rate_hz = bs.RATE_HZ

    def __init__(self, time_limit_s: float = TIME_LIMIT_S):
        self.time_limit_s = float(time_limit_s)
        self.max_steps = int(round(self.time_limit_s * bs.RATE_HZ))
        self.scenario: bs.Scenario | None = None

    @staticmethod
    def check_scenario(scenario: str) -> bs.Scenario:
        """Parse ``<colour>[-left|-right][-held]``; ValueError naming the valid forms."""
        return bs.parse_scenario(scenario)

    def reset(self, scenario: str, seed: int) -> np.ndarray:
        """A new episode of ``scenario``: block colour, gripper start and block position drawn from ``seed``
        as the demonstrator draws them (colour around the scenario's mean, gripper in the start area, block
        in the scenario's half of the pick region, or in the closed gripper for ``-held``)."""
        sc = bs.parse_scenario(scenario)
        rng = np.random.default_rng(seed)
        self.scenario = sc
        self.colour = bs._sample_colour(sc.colour, rng)
        self.e = bs._sample_in_start(rng)
        if sc.held:
            self.b, self.holding = self.e + rng.normal(0.0, 0.004, 2), True
            self.k = 1.0
        else:
            x_lo, x_hi = bs.REGION_X[sc.region]
            self.b, self.holding = np.array([rng.uniform(x_lo, x_hi), rng.uniform(*bs.PICK_Y)]), False
            self.k = 0.0
        self.bin: str | None = None
        self.t = 0
        return self.state

    @classmethod
    def from_conditions(cls, scenario: str, e0: np.ndarray, b0: np.ndarray, colour: np.ndarray,
                        time_limit_s: float = TIME_LIMIT_S) -> BlockSortEnv:
        """An episode starting from given positions (to replay a recording)."""
        env = cls(time_limit_s)
        env.reset(scenario, 0)
        env.e, env.b, env.colour = np.array(e0, float), np.array(b0, float), np.array(colour, float)
        env.holding = env.scenario.held
        return env

    @property
    def state(self) -> np.ndarray:
        return bs.state_vectors(self.e[None], self.b[None], self.colour)[0]

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply ``action = (de_x, de_y, k)``; returns the next state."""
        a = np.asarray(action, float)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise ValueError(f"action must be 3 finite numbers (de_x, de_y, k), got {a!r}")
        e_next = bs.clip_to_table(self.e + a[:2])
        self.b, self.holding, dropped = bs.physics_step(self.e, e_next, float(a[2]), self.b, self.holding)
        if dropped is not None:
            self.bin = dropped
        elif self.holding:
            self.bin = None
        self.e, self.k = e_next, float(a[2])
        self.t += 1
        return self.state

    @property
    def in_start_area(self) -> bool:
        return bool(np.linalg.norm(self.e - np.asarray(bs.START_CENTRE)) <= bs.START_RADIUS)

    @property
    def sorted(self) -> bool:
        """The block lies in the bin of its colour."""
        return self.scenario is not None and self.bin == self.scenario.colour and not self.holding

    @property
    def success(self) -> bool:
        return self.sorted and self.in_start_area and self.k < 0.5 and self.t <= self.max_steps

    @property
    def timeout(self) -> bool:
        return self.t >= self.max_steps and not self.success


ENVIRONMENTS = {"blocksort": BlockSortEnv}
