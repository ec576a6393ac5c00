"""HDF5 ingest throughput (MuJoCo kinematics) against the floor: a bare loop of ``mj_kinematics`` over the same states.

On the shipped robosuite Lift file (``data/real/lift.hdf5``: 3 demos, 1,384 steps) with its mapping
(``data/real/lift.mapping.yaml``: end-effector site, cube body, finger joints, a distance, 7 actions),
each in a fresh subprocess, the median of ``--repeat`` runs after one warm-up:

- floor: the states read and each demo's model compiled beforehand, then only
  ``data.qpos[:] = states[k, 1:1+nq]; mujoco.mj_kinematics(model, data)`` for every step;
- floor with compile: the same plus ``MjModel.from_xml_string`` of each demo's (cleaned) MJCF, which
  any MuJoCo-based reader of this file has to do once per demo (the models differ: object sizes);
- itmcd: ``ingest`` of the file, written to a demo set (open, clean and compile the models,
  kinematics, resampling onto 20 Hz, writing);
- itmcd kinematics alone: ``Kinematics.positions`` (the part of ingest that grows with the steps) for
  the mapping's site and body over the same states, models compiled beforehand (``fk_ratio``).

``python benchmarks/bench_ingest_hdf5.py [--repeat N]`` prints the result as JSON (key ``ingest_hdf5``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "data" / "real" / "lift.hdf5"
MAPPING = ROOT / "data" / "real" / "lift.mapping.yaml"

FLOOR = """
import json, statistics, sys, time
import h5py, mujoco
from itmcd_cli.ingest.mujoco_model import clean_mjcf
repeat = int(sys.argv[2])
with h5py.File(sys.argv[1], "r") as f:
    demos = [(clean_mjcf(f["data"][k].attrs["model_file"]), f["data"][k]["states"][()]) for k in f["data"]]
from itmcd_cli.ingest.mujoco_model import load_kinematics
kins = []
with h5py.File(sys.argv[1], "r") as f:
    for k in f["data"]:
        kin = load_kinematics(f["data"][k].attrs["model_file"])
        kins.append((kin, [kin.id("site", "gripper0_grip_site")], [kin.id("body", "cube_main")]))
loop, compile_, fk = [], [], []
for r in range(repeat + 1):
    t = time.perf_counter()
    models = [mujoco.MjModel.from_xml_string(x) for x, _ in demos]
    tc = time.perf_counter() - t
    pairs = [(m, mujoco.MjData(m), s[:, 1:1 + m.nq]) for m, (_, s) in zip(models, demos)]
    t = time.perf_counter()
    for m, d, qpos in pairs:
        q = d.qpos
        for row in qpos:
            q[:] = row
            mujoco.mj_kinematics(m, d)
    tl = time.perf_counter() - t
    t = time.perf_counter()
    for (kin, sites, bodies), (_, s) in zip(kins, demos):
        kin.positions(s[:, 1:1 + kin.nq], sites, bodies)
    tf = time.perf_counter() - t
    if r:
        loop.append(tl)
        compile_.append(tc)
        fk.append(tf)
med = statistics.median
print(json.dumps({"loop_seconds": med(loop), "compile_seconds": med(compile_), "fk_seconds": med(fk),
                  "steps": sum(s.shape[0] for _, s in demos)}))
"""

ITMCD = """
import json, statistics, sys, time
from pathlib import Path
from itmcd_cli.ingest.source import ingest
repeat = int(sys.argv[4])
times = []
for r in range(repeat + 1):
    t = time.perf_counter()
    res = ingest([Path(sys.argv[1])], Path(sys.argv[2]), Path(sys.argv[3]), quiet=True, force=True)
    if r:
        times.append(time.perf_counter() - t)
print(json.dumps({"seconds": statistics.median(times), "steps": sum(d.steps for d in res.demoset.demos)}))
"""


def _timed(script: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script), *args], check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(repeat: int = 5) -> dict:
    """Time the floor and itmcd; ``{"ingest_hdf5": {...}}`` with steps/s and the ratios."""
    with tempfile.TemporaryDirectory(prefix="itmcd-bench-") as tmp:
        floor = _timed(FLOOR, str(SRC), str(repeat))
        ours = _timed(ITMCD, str(SRC), str(MAPPING), str(Path(tmp) / "set"), str(repeat))
    steps = floor["steps"]
    assert ours["steps"] == steps, (ours, floor)  # 20 Hz data at 20 Hz: one sample per stored step
    floor_rate = steps / floor["loop_seconds"]
    floor_c_rate = steps / (floor["loop_seconds"] + floor["compile_seconds"])
    our_rate = steps / ours["seconds"]
    return {
        "ingest_hdf5": {
            "file": str(SRC.relative_to(ROOT)),
            "steps": steps,
            "itmcd_steps_per_s": round(our_rate),
            "floor_steps_per_s": round(floor_rate),
            "floor_with_compile_steps_per_s": round(floor_c_rate),
            "ratio": round(our_rate / floor_rate, 3),
            "ratio_with_compile": round(our_rate / floor_c_rate, 3),
            "fk_steps_per_s": round(steps / floor["fk_seconds"]),
            "fk_ratio": round(floor["loop_seconds"] / floor["fk_seconds"], 3),
            "itmcd_seconds": round(ours["seconds"], 4),
            "floor_seconds": round(floor["loop_seconds"], 4),
            "compile_seconds": round(floor["compile_seconds"], 4),
            "repeat": repeat,
            "load_average_1min": round(os.getloadavg()[0], 2),
        }
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    print(json.dumps(run(ap.parse_args().repeat), indent=2))
