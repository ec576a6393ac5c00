"""Simulated pouring domain (paper §V-B): a 3-D kinematic pitcher / lid / mug scene and a
kinesthetic demonstrator.

Geometry (units: metres, seconds, radians; world z up, the table top is z = 0):

- pitcher: a cylinder of radius 0.06 and height 0.20, base centre placed on the table at about
  (0.55, -0.10) (+-4 cm per demo). It is grasped at its handle, a point 2 cm outside the wall at
  height 0.10 on the side facing away from the mug; handle width between the fingers 0.035.
  Tilting rotates the held pitcher about the grasp point, top towards the mug.
- lid: a disc 1 cm thick on top of the pitcher with a knob (width 0.025) whose top is 3 cm above the
  rim. It is removed by grasping the knob and set down on the table beside the pitcher.
- mug: a cylinder of radius 0.04 and height 0.10 at about (0.55, 0.14) (+-4 cm per demo).
- gripper: the point between the fingertips, ``e``; finger distance ``k`` in [0, 0.085] (a 2-finger
  85 mm gripper). Fingers closing on an object stop at its width; the object is then carried rigidly.

State (n = 10): ``d_gp, d_gm, d_pm`` (distances gripper-pitcher centroid, gripper-mug centroid,
pitcher-mug centroids), ``h_g, h_p, h_m`` (heights over the table of gripper, pitcher centroid, mug
centroid), ``n0, n1, n2`` (histogram over [-1, -1/3), [-1/3, 1/3), [1/3, 1] of the dot products of a
fixed set of 96 pitcher surface normals -- 72 side, 12 top, 12 bottom, roughly area-weighted -- with
the table normal; upright it is (0.125, 0.75, 0.125)), ``k``. Object centroids carry 1 mm
perception noise per frame; gripper and fingers are exact (forward kinematics).
Action (m = 4): ``v_x, v_y, v_z, v_k``, the measured gripper and finger velocities,
``(x[t+1] - x[t]) * rate``; the last row is zero.

Steps: closed lid ``reach_lid, grasp_lid, lift_lid, place_lid, release_lid`` then the pour steps
``reach_pitcher, grasp_pitcher, lift_pitcher, pour, return_pitcher, set_down, release_pitcher``;
open lid: the pour steps only. The scene refuses to tilt the pitcher while the lid is on
(:class:`LidClosedError`). 10 Hz; closed-lid demos last about 25-40 s, open-lid ones about 15-25 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .recording import Episode

__all__ = [
    "ACTION_NAMES",
    "HANDLE_WIDTH",
    "KNOB_WIDTH",
    "K_MAX",
    "LID_STEPS",
    "POUR_STEPS",
    "RATE_HZ",
    "STATE_NAMES",
    "LidClosedError",
    "Scene",
    "SimError",
    "generate",
    "normal_histogram",
    "simulate",
    "trim_to_open",
]

DOMAIN = "pour"
RATE_HZ = 10.0
DT = 1.0 / RATE_HZ

STATE_NAMES = ("d_gp", "d_gm", "d_pm", "h_g", "h_p", "h_m", "n0", "n1", "n2", "k")
ACTION_NAMES = ("v_x", "v_y", "v_z", "v_k")
LID_STEPS = ("reach_lid", "grasp_lid", "lift_lid", "place_lid", "release_lid")
POUR_STEPS = (
    "reach_pitcher",
    "grasp_pitcher",
    "lift_pitcher",
    "pour",
    "return_pitcher",
    "set_down",
    "release_pitcher",
)

PITCHER_R, PITCHER_H = 0.06, 0.20
HANDLE_OUT, HANDLE_Z, HANDLE_WIDTH = 0.02, 0.10, 0.035
LID_T, KNOB_H, KNOB_WIDTH = 0.01, 0.02, 0.025
MUG_R, MUG_H = 0.04, 0.10
K_MAX = 0.085
GRASP_TOL = 0.015
PERCEPTION_STD = 0.001
_Z = np.array([0.0, 0.0, 1.0])
_HIST_EDGES = np.array([-1.0, -1.0 / 3.0, 1.0 / 3.0, 1.0])
_N_SIDE, _N_CAP = 72, 12


class SimError(RuntimeError):
    """The demonstrator asked the scene for something physically impossible."""


class LidClosedError(SimError):
    """Tilting (pouring) the pitcher while its lid is on."""


def _rotation(axis: np.ndarray, theta: float) -> np.ndarray:
    """Rotation by ``theta`` about unit ``axis`` (Rodrigues); exactly the identity at 0."""
    if theta == 0.0:
        return np.eye(3)
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def _local_normals(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    phi = 2 * np.pi * (np.arange(_N_SIDE) + 0.5) / _N_SIDE
    side = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w
    caps = np.vstack([np.tile(_Z, (_N_CAP, 1)), np.tile(-_Z, (_N_CAP, 1))])
    return np.vstack([side, caps])


def normal_histogram(rotation: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Fractions (3,) of ``rotation @ normals`` whose dot with the table normal falls in each third
    of [-1, 1]."""
    dots = np.clip((normals @ rotation.T) @ _Z, -1.0, 1.0)
    counts, _ = np.histogram(dots, bins=_HIST_EDGES)
    return counts / counts.sum()


@dataclass
class Scene:
    """Kinematic pitcher / lid / mug / gripper scene, advanced one sample at a time by :meth:`step`.

    ``u`` is the horizontal unit vector from the pitcher towards the mug: the handle is on the ``-u``
    side, and tilting by ``theta`` turns the pitcher's top towards ``u`` about the horizontal axis
    ``w = z x u`` through the grasp point. ``lid`` is ``None`` (open pitcher, no lid in the scene),
    ``"seated"``, ``"held"`` or ``"table"``.
    """

    pitcher_base: np.ndarray
    mug_base: np.ndarray
    u: np.ndarray
    e: np.ndarray
    k: float = K_MAX
    theta: float = 0.0
    lid: str | None = "seated"
    lid_knob: np.ndarray | None = None  # knob top when the lid is on the table
    held: str | None = None
    _offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # held reference point minus e

    def __post_init__(self) -> None:
        self.u = np.asarray(self.u, float) / np.linalg.norm(self.u)
        self.w = np.cross(_Z, self.u)
        self.normals = _local_normals(self.u, self.w)

    # geometry -------------------------------------------------------------------------------------
    def rotation(self, theta: float | None = None) -> np.ndarray:
        return _rotation(self.w, self.theta if theta is None else theta)

    def base(self, e: np.ndarray | None = None, theta: float | None = None) -> np.ndarray:
        if self.held == "pitcher":
            return (self.e if e is None else e) + self.rotation(theta) @ self._offset
        return self.pitcher_base

    def pitcher_centroid(self) -> np.ndarray:
        return self.base() + self.rotation() @ (_Z * PITCHER_H / 2)

    def mug_centroid(self) -> np.ndarray:
        return self.mug_base + _Z * MUG_H / 2

    def mug_top(self) -> np.ndarray:
        return self.mug_base + _Z * MUG_H

    def handle(self) -> np.ndarray:
        """Grasp point of the pitcher's handle."""
        return self.base() + self.rotation() @ (-(PITCHER_R + HANDLE_OUT) * self.u + HANDLE_Z * _Z)

    def spout(self) -> np.ndarray:
        """Rim point of the pitcher towards the mug."""
        return self.base() + self.rotation() @ (PITCHER_R * self.u + PITCHER_H * _Z)

    def lid_seat(self) -> np.ndarray:
        """Where the knob top is when the lid sits on the pitcher."""
        return self.base() + self.rotation() @ (_Z * (PITCHER_H + LID_T + KNOB_H))

    def knob(self) -> np.ndarray | None:
        if self.lid is None:
            return None
        if self.lid == "seated":
            return self.lid_seat()
        if self.lid == "held":
            return self.e + self._offset
        return self.lid_knob

    def lid_on(self) -> bool:
        """The lid sits on the pitcher (a grasped lid counts until it is 1 cm off its seat)."""
        if self.lid == "seated":
            return True
        return self.lid == "held" and float(np.linalg.norm(self.knob() - self.lid_seat())) < 0.01

    def histogram(self) -> np.ndarray:
        return normal_histogram(self.rotation(), self.normals)

    def _lowest_held_z(self, e: np.ndarray, theta: float) -> float:
        if self.held == "pitcher":
            R = self.rotation(theta)
            axis = R @ _Z
            c0 = e + R @ self._offset
            rim = PITCHER_R * np.sqrt(max(0.0, 1.0 - axis[2] ** 2))
            return float(min(c0[2], c0[2] + PITCHER_H * axis[2]) - rim)
        if self.held == "lid":
            return float(e[2] + self._offset[2] - (LID_T + KNOB_H))
        return float(e[2])

    # dynamics -------------------------------------------------------------------------------------
    def step(self, e_cmd: np.ndarray, k_cmd: float, theta_cmd: float) -> None:
        """Move the gripper to ``e_cmd``, command the fingers to ``k_cmd`` and the wrist tilt to
        ``theta_cmd``. A held object never goes through the table (the gripper is stopped above)."""
        theta_cmd = float(theta_cmd)
        if theta_cmd != 0.0:
            if self.lid_on():
                raise LidClosedError("cannot tilt (pour) the pitcher while its lid is on")
            if self.held != "pitcher":
                raise SimError("cannot tilt the pitcher without holding it")
        e = np.array(e_cmd, dtype=float)
        e[2] = max(e[2], 0.0)
        deficit = -self._lowest_held_z(e, theta_cmd)
        if deficit > 0:
            e[2] += deficit
        self.e, self.theta = e, theta_cmd

        targets = {"pitcher": (self.handle(), HANDLE_WIDTH)}
        if self.lid in ("seated", "held", "table"):
            targets["lid"] = (self.knob(), KNOB_WIDTH)
        lo = 0.0
        for name, (point, width) in targets.items():
            at = float(np.linalg.norm(self.e - point)) <= GRASP_TOL
            if self.held == name or (self.held is None and at and self.k >= width - 1e-12):
                lo = max(lo, width)
        self.k = float(np.clip(k_cmd, lo, K_MAX))

        if self.held is None:
            for name, (point, width) in targets.items():
                if float(np.linalg.norm(self.e - point)) <= GRASP_TOL and self.k <= width + 1e-9:
                    self._grasp(name)
                    break
        else:
            width = HANDLE_WIDTH if self.held == "pitcher" else KNOB_WIDTH
            if self.k > width + 0.003:
                self._release()

    def _grasp(self, name: str) -> None:
        if name == "pitcher":
            if self.lid == "held":
                raise SimError("cannot grasp the pitcher while holding the lid")
            self._offset = self.pitcher_base - self.e
        else:
            self._offset = self.knob() - self.e
            self.lid = "held"
        self.held = name

    def _release(self) -> None:
        if self.held == "pitcher":
            if self.theta != 0.0:
                raise SimError("cannot let go of a tilted pitcher")
            base = self.base()
            self.pitcher_base = np.array([base[0], base[1], 0.0])
        else:
            knob = self.knob()
            seat = self.lid_seat()
            if np.linalg.norm(knob[:2] - seat[:2]) < 0.015 and abs(knob[2] - seat[2]) < 0.02:
                self.lid, self.lid_knob = "seated", None
            else:
                self.lid, self.lid_knob = "table", np.array([knob[0], knob[1], LID_T + KNOB_H])
        self.held = None
        self._offset = np.zeros(3)


# ---------------------------------------------------------------------------------------------------
# demonstrator


def _minjerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


class _Demonstrator:
    """Kinesthetic teacher: plans each movement from what the scene looks like now and executes it
    sample by sample, with a smooth hand tremor (AR(1), about 1 mm) on the gripper."""

    def __init__(self, scene: Scene, rng: np.random.Generator, pace: float):
        self.scene, self.rng, self.pace = scene, rng, pace
        self.e_plan = scene.e.copy()
        self.k_plan = scene.k
        self.theta_plan = 0.0
        self.tremor = np.zeros(3)
        self.samples = [self._snapshot()]
        self.labels: list[str] = []
        self.lid_off_index: int | None = None

    def _snapshot(self) -> dict[str, np.ndarray | float]:
        s = self.scene
        return {"e": s.e.copy(), "k": s.k, "p": s.pitcher_centroid(), "m": s.mug_centroid(), "h": s.histogram()}

    def _emit(self, label: str) -> None:
        rho, sigma = 0.85, 0.001
        self.tremor = rho * self.tremor + self.rng.normal(0.0, sigma * np.sqrt(1 - rho**2), 3)
        self.scene.step(self.e_plan + self.tremor, self.k_plan, self.theta_plan)
        self.samples.append(self._snapshot())
        self.labels.append(label)
        if self.lid_off_index is None and self.scene.lid is not None and not self.scene.lid_on():
            self.lid_off_index = len(self.samples) - 1

    def _n(self, duration: float) -> int:
        return max(2, int(round(duration * RATE_HZ)))

    def duration(self, length: float) -> float:
        return (1.1 + 4.0 * length) * self.pace * self.rng.uniform(0.85, 1.2)

    def move(
        self, target: np.ndarray, label: str, *, duration: float | None = None, bow: float = 0.06, up: float = 0.0
    ) -> None:
        """Minimum-jerk move of the planned gripper to ``target`` along a bowed path (random lateral
        bow of std ``bow`` x length, plus ``up`` x length of upward bulge)."""
        p0 = self.e_plan.copy()
        delta = np.asarray(target, float) - p0
        length = float(np.linalg.norm(delta))
        if duration is None:
            duration = self.duration(length)
        n = self._n(duration)
        side = np.zeros(3)
        if length > 1e-9:
            unit = delta / length
            raw = np.cross(unit, _Z) * bow * self.rng.normal() + _Z * (up + bow * self.rng.normal())
            side = (raw - unit * (raw @ unit)) * length
        for s in _minjerk(np.arange(1, n + 1) / n):
            self.e_plan = p0 + s * delta + np.sin(np.pi * s) * side
            self._emit(label)

    def fingers(self, target: float, label: str, duration: float) -> None:
        k0 = self.scene.k
        n = self._n(duration * self.pace)
        for s in _minjerk(np.arange(1, n + 1) / n):
            self.k_plan = k0 + s * (target - k0)
            self._emit(label)

    def tilt(self, target: float, label: str, duration: float, drift: np.ndarray) -> None:
        th0, p0 = self.theta_plan, self.e_plan.copy()
        n = self._n(duration * self.pace)
        for s in _minjerk(np.arange(1, n + 1) / n):
            self.theta_plan = float(th0 + s * (target - th0)) if s < 1.0 else float(target)
            self.e_plan = p0 + s * drift
            self._emit(label)

    def hold_tilt(self, label: str, duration: float, wobble: float) -> None:
        th0 = self.theta_plan
        n = self._n(duration)
        phase = self.rng.uniform(0, 2 * np.pi)
        for i in range(1, n + 1):
            self.theta_plan = float(th0 + wobble * np.sin(np.pi * i / n) * np.sin(phase + 2.5 * i * DT))
            self._emit(label)
        self.theta_plan = th0

    def pause(self, low: float, high: float, label: str) -> None:
        for _ in range(self._n(self.rng.uniform(low, high))):
            self._emit(label)

    def near(self, point: np.ndarray, std: float) -> np.ndarray:
        return np.asarray(point) + np.clip(self.rng.normal(0.0, std, 3), -2.5 * std, 2.5 * std)

    # the task -------------------------------------------------------------------------------------
    def remove_lid(self, lid_spot: np.ndarray) -> None:
        s, rng = self.scene, self.rng
        knob = s.knob()
        self.move(knob + np.r_[rng.normal(0, 0.01, 2), rng.uniform(0.06, 0.10)], "reach_lid", up=0.1)
        self.move(self.near(knob, 0.003), "reach_lid", duration=rng.uniform(0.9, 1.4) * self.pace, bow=0.02)
        self.pause(0.2, 0.5, "grasp_lid")
        self.fingers(KNOB_WIDTH - 0.01, "grasp_lid", rng.uniform(0.7, 1.1))
        self.pause(0.2, 0.4, "grasp_lid")
        self.move(self.e_plan + np.r_[rng.normal(0, 0.01, 2), rng.uniform(0.08, 0.15)], "lift_lid", bow=0.03)
        knob_to_e = s.e - s.knob()
        above = lid_spot + np.r_[0.0, 0.0, rng.uniform(0.04, 0.08)] + knob_to_e
        self.move(above, "place_lid", up=0.1)
        self.move(
            lid_spot + knob_to_e + np.r_[0, 0, 0.002], "place_lid", duration=rng.uniform(0.9, 1.4) * self.pace, bow=0.02
        )
        self.fingers(rng.uniform(0.07, K_MAX), "release_lid", rng.uniform(0.6, 1.0))
        self.pause(0.2, 0.5, "release_lid")
        if s.lid != "table":
            raise SimError("pour demonstrator failed to put the lid on the table")  # pragma: no cover

    def pour(self, tilt_max: float) -> None:
        s, rng = self.scene, self.rng
        handle = s.handle()
        pre = handle - s.u * rng.uniform(0.06, 0.10) + np.r_[0.0, 0.0, rng.uniform(0.02, 0.05)]
        self.move(pre, "reach_pitcher", up=0.1)
        self.move(self.near(handle, 0.003), "reach_pitcher", duration=rng.uniform(1.0, 1.5) * self.pace, bow=0.02)
        self.pause(0.2, 0.5, "grasp_pitcher")
        self.fingers(HANDLE_WIDTH - 0.01, "grasp_pitcher", rng.uniform(0.7, 1.1))
        self.pause(0.2, 0.4, "grasp_pitcher")
        if s.held != "pitcher":
            raise SimError("pour demonstrator missed the handle")  # pragma: no cover
        home_base = s.base().copy()

        # where the gripper must be so that, tilted by tilt_max, the spout is over the mug
        R = s.rotation(tilt_max)
        spout_rel = R @ (s.spout() - s.e)
        clearance = rng.uniform(0.03, 0.06)
        pour_pose = s.mug_top() + np.r_[rng.normal(0, 0.008, 2), clearance] - spout_rel
        lift = rng.uniform(0.06, 0.12)
        self.move(
            self.e_plan + np.r_[rng.normal(0, 0.01, 2), lift],
            "lift_pitcher",
            duration=rng.uniform(1.0, 1.6) * self.pace,
            bow=0.02,
        )
        self.move(pour_pose, "lift_pitcher", up=0.05)

        drift = np.r_[0.015 * s.u[:2] * rng.uniform(-1, 1), -rng.uniform(0.0, 0.02)]
        self.tilt(tilt_max, "pour", rng.uniform(1.5, 2.5), drift)
        self.hold_tilt("pour", rng.uniform(0.8, 2.0), np.deg2rad(rng.uniform(1.0, 4.0)))
        self.tilt(0.0, "pour", rng.uniform(1.2, 2.0), -drift * rng.uniform(0.3, 1.0))

        set_base = home_base + np.r_[rng.normal(0, 0.012, 2), 0.0]
        e_to_base = s.base() - s.e
        above = set_base - e_to_base + np.r_[0.0, 0.0, rng.uniform(0.03, 0.06)]
        self.move(above, "return_pitcher", up=0.05)
        self.move(
            set_base - e_to_base + np.r_[0.0, 0.0, 0.002],
            "set_down",
            duration=rng.uniform(1.2, 2.0) * self.pace,
            bow=0.02,
        )
        self.fingers(rng.uniform(0.07, K_MAX), "release_pitcher", rng.uniform(0.6, 1.0))
        self.pause(0.3, 0.6, "release_pitcher")
        if s.held is not None:
            raise SimError("pour demonstrator did not let go of the pitcher")  # pragma: no cover


def _initial_scene(lid: str, rng: np.random.Generator) -> tuple[Scene, np.ndarray]:
    pitcher_xy = np.array([0.55, -0.10]) + rng.uniform(-0.04, 0.04, 2)
    mug_xy = np.array([0.55, 0.14]) + rng.uniform(-0.04, 0.04, 2)
    u = np.r_[mug_xy - pitcher_xy, 0.0]
    home = np.array([0.35, 0.0, 0.30]) + rng.normal(0.0, 0.015, 3)
    scene = Scene(
        pitcher_base=np.r_[pitcher_xy, 0.0],
        mug_base=np.r_[mug_xy, 0.0],
        u=u,
        e=home,
        k=float(rng.uniform(0.07, K_MAX)),
        lid="seated" if lid == "closed" else None,
    )
    lid_spot = np.r_[pitcher_xy + np.array([-0.05, -0.18]) + rng.uniform(-0.03, 0.03, 2), LID_T + KNOB_H]
    return scene, lid_spot


def simulate(lid: str, rng: np.random.Generator, *, remove_lid: bool = True) -> Episode:
    """One kinesthetic pouring demo with the lid ``"open"`` or ``"closed"``, drawn from ``rng``.

    ``remove_lid=False`` makes the demonstrator skip the lid steps (only for exercising the scene's
    lid constraint: with a closed lid this raises :class:`LidClosedError` when it starts to pour).

    ``meta`` includes ``reach_pitcher_index`` (first sample of ``reach_pitcher``: trim a closed-lid
    demo there to get its open-lid part, see :func:`trim_to_open`), ``lid_off_index`` (first sample
    with the lid off the pitcher; closed lid only), ``step_starts`` ({step: first sample}),
    ``pour_index``, the object placements and the tilt / lift parameters.
    """
    if lid not in ("open", "closed"):
        raise ValueError(f"unknown pour scenario {lid!r}; expected 'open' or 'closed'")
    pace = rng.uniform(0.85, 1.2)
    tilt_max = float(np.deg2rad(rng.uniform(70.0, 105.0)))
    scene, lid_spot = _initial_scene(lid, rng)
    initial = {"pitcher_xy": scene.pitcher_base[:2].tolist(), "mug_xy": scene.mug_base[:2].tolist()}
    demo = _Demonstrator(scene, rng, pace)
    demo.pause(0.3, 0.8, LID_STEPS[0] if lid == "closed" and remove_lid else POUR_STEPS[0])
    if lid == "closed" and remove_lid:
        demo.remove_lid(lid_spot)
    demo.pour(tilt_max)
    demo.labels.append(demo.labels[-1])

    samples = demo.samples
    T = len(samples)
    e = np.array([s["e"] for s in samples])
    k = np.array([s["k"] for s in samples])
    p = np.array([s["p"] for s in samples]) + rng.normal(0.0, PERCEPTION_STD, (T, 3))
    m = np.array([s["m"] for s in samples]) + rng.normal(0.0, PERCEPTION_STD, (T, 3))
    hist = np.array([s["h"] for s in samples])
    states = np.column_stack(
        [
            np.linalg.norm(e - p, axis=1),
            np.linalg.norm(e - m, axis=1),
            np.linalg.norm(p - m, axis=1),
            e[:, 2],
            p[:, 2],
            m[:, 2],
            hist,
            k,
        ]
    )
    actions = np.zeros((T, 4))
    actions[:-1, :3] = np.diff(e, axis=0) * RATE_HZ
    actions[:-1, 3] = np.diff(k) * RATE_HZ
    labels = demo.labels
    starts: dict[str, int] = {}
    for i, lab in enumerate(labels):
        starts.setdefault(lab, i)
    meta = {
        "domain": DOMAIN,
        "scenario": lid,
        "lid": lid,
        "rate_hz": RATE_HZ,
        "units": {"length": "m", "time": "s", "velocity": "m/s", "angle": "rad"},
        "reach_pitcher_index": starts["reach_pitcher"],
        "pour_index": starts["pour"],
        "step_starts": starts,
        "tilt_max_rad": tilt_max,
        "pace": float(pace),
        "duration_s": float((T - 1) * DT),
        **initial,
    }
    if lid == "closed" and remove_lid:
        meta["lid_off_index"] = demo.lid_off_index
        meta["lid_spot_xy"] = lid_spot[:2].tolist()
    return Episode(
        t=np.arange(T) * DT,
        states=states,
        actions=actions,
        labels=labels,
        state_names=STATE_NAMES,
        action_names=ACTION_NAMES,
        meta=meta,
    )


def trim_to_open(episode: Episode) -> Episode:
    """The open-lid part of a closed-lid demo (paper §V-B-3): samples from ``reach_pitcher`` on,
    time re-based to 0; id ``closed_iii`` becomes ``trimmed_iii`` and ``meta["trimmed_from"]`` names
    the source."""
    if episode.meta.get("lid") != "closed":
        raise ValueError(f"episode {episode.id} is not a closed-lid pour demo")
    start = int(episode.meta["reach_pitcher_index"])
    new_id = episode.id.replace("closed", "trimmed", 1) if "closed" in episode.id else f"{episode.id}_trimmed"
    return episode.segment(
        start,
        id=new_id,
        trimmed_from=episode.id,
        trim_start=start,
        scenario="open",
        lid="open",
        reach_pitcher_index=0,
        pour_index=int(episode.meta["pour_index"]) - start,
        step_starts={k: v - start for k, v in episode.meta["step_starts"].items() if v >= start},
        duration_s=float(episode.t[-1] - episode.t[start]),
    )


def generate(lid: str, n: int, seed: int) -> list[Episode]:
    """``n`` demos (ids ``<lid>_000``...); demo ``i`` is drawn from child ``i`` of
    ``np.random.default_rng(seed).spawn(n)``, so it depends only on (seed, i)."""
    if lid not in ("open", "closed"):
        raise ValueError(f"unknown pour scenario {lid!r}; expected 'open' or 'closed'")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    out = []
    for i, child in enumerate(np.random.default_rng(seed).spawn(n)):
        ep = simulate(lid, child)
        meta = dict(ep.meta, id=f"{lid}_{i:03d}", seed=int(seed), index=i)
        out.append(Episode(ep.t, ep.states, ep.actions, ep.labels, ep.state_names, ep.action_names, meta))
    return out
