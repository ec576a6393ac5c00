"""Ingest throughput against the floor: a bare loop of mcap-ros2-support's decoding of the same file.

Generates a ROS 2 MCAP of about one million messages into a temp folder (a state topic with a header
and six float64 fields at 100 Hz, an action topic with three at 100 Hz, a std_msgs/String step topic),
then times, each in a fresh subprocess:

- floor: ``make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=False)``
  with nothing done per message (the cheapest way the library offers);
- itmcd: ``ingest`` of the file with a mapping of all nine fields and the labels, written to a demo set
  (CRC validation on, resampled at 20 Hz).

``python benchmarks/bench_ingest.py [--messages N]`` prints the result as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

STATE_DEF = """std_msgs/Header header
float64 e_x
float64 e_y
float64 b_x
float64 b_y
float64 r
float64 g
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
"""
ACTION_DEF = """std_msgs/Header header
float64 de_x
float64 de_y
float64 k
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
"""

STATE_FIELDS = ("e_x", "e_y", "b_x", "b_y", "r", "g")
ACTION_FIELDS = ("de_x", "de_y", "k")
MAPPING = (
    "format: itmcd.mapping/1\nclock: {rate_hz: 20.0, time: log}\nstate:\n"
    + "".join(f"  - {{name: {n}, path: /bench/state.{n}}}\n" for n in STATE_FIELDS)
    + "action:\n"
    + "".join(f"  - {{name: {n}, path: /bench/action.{n}, interpolate: hold}}\n" for n in ACTION_FIELDS)
    + "labels: {path: /bench/step.data}\n"
)


def generate(path: Path, messages: int) -> int:
    """Write the benchmark recording; returns the number of messages written."""
    import math

    from mcap_ros2.writer import Writer

    n_steps = messages // 2
    t0 = 1_700_000_000_000_000_000
    written = 0
    with open(path, "wb") as f:
        w = Writer(f)
        s_schema = w.register_msgdef("bench_msgs/msg/State", STATE_DEF)
        a_schema = w.register_msgdef("bench_msgs/msg/Action", ACTION_DEF)
        l_schema = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for i in range(n_steps):
            t = t0 + i * 10_000_000
            stamp = {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}, "frame_id": "table"}
            x = 0.001 * i
            w.write_message(
                "/bench/state",
                s_schema,
                {
                    "header": stamp,
                    "e_x": math.sin(x),
                    "e_y": math.cos(x),
                    "b_x": x,
                    "b_y": -x,
                    "r": 1.0,
                    "g": 0.0,
                },
                log_time=t,
            )
            w.write_message(
                "/bench/action",
                a_schema,
                {"header": stamp, "de_x": math.cos(x), "de_y": -math.sin(x), "k": float(i % 200 < 100)},
                log_time=t + 1_000_000,
            )
            written += 2
            if i % 1000 == 0:
                w.write_message("/bench/step", l_schema, {"data": f"step{(i // 1000) % 7}"}, log_time=t)
                written += 1
        w.finish()
    return written


FLOOR = """
import json, resource, sys, time
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
t = time.perf_counter()
n = 0
with open(sys.argv[1], "rb") as f:
    for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=False):
        n += 1
dt = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": dt, "messages": n, "rss_mb": rss}))
"""

ITMCD = """
import json, resource, sys, time
from pathlib import Path
from itmcd_cli.ingest.source import ingest
t = time.perf_counter()
r = ingest([Path(sys.argv[1])], Path(sys.argv[2]), Path(sys.argv[3]), strict=True, quiet=True, force=True)
dt = time.perf_counter() - t
steps = sum(d.steps for d in r.demoset.demos)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": dt, "steps": steps, "rss_mb": rss}))
"""


def _timed(script: str, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script), *args], check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(messages: int = 1_000_000) -> dict:
    """Generate, time floor and itmcd; ``{"ingest": {...}}`` with messages/s, ratio and peak RSS."""
    with tempfile.TemporaryDirectory(prefix="itmcd-bench-") as tmp:
        tmp = Path(tmp)
        rec, mapping, out = tmp / "bench.mcap", tmp / "mapping.yaml", tmp / "set"
        n = generate(rec, messages)
        mapping.write_text(MAPPING)
        floor = _timed(FLOOR, str(rec))
        ours = _timed(ITMCD, str(rec), str(mapping), str(out))
        size_mb = rec.stat().st_size / 1e6
    floor_rate = n / floor["seconds"]
    our_rate = n / ours["seconds"]
    return {
        "ingest": {
            "messages": n,
            "file_mb": round(size_mb, 1),
            "itmcd_msgs_per_s": round(our_rate),
            "floor_msgs_per_s": round(floor_rate),
            "ratio": round(our_rate / floor_rate, 3),
            "itmcd_seconds": round(ours["seconds"], 2),
            "floor_seconds": round(floor["seconds"], 2),
            "peak_rss_mb": round(ours["rss_mb"], 1),
            "floor_peak_rss_mb": round(floor["rss_mb"], 1),
            "steps": ours["steps"],
        }
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=1_000_000)
    print(json.dumps(run(ap.parse_args().messages), indent=2))
