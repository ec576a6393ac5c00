"""`make bench`: run every benchmark section in its own process and write results/bench.json.

Each section prints one JSON object; ratios compare against a reference measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SECTIONS = [
    ("kernel", [str(HERE / "bench_kernel.py")]),
    ("em", [str(HERE / "bench_em.py"), "em"]),
    ("memory", [str(HERE / "bench_em.py"), "memory"]),
    ("ingest", [str(HERE / "bench_ingest.py")]),
    ("ingest_hdf5", [str(HERE / "bench_ingest_hdf5.py")]),
    ("correct", [str(HERE / "bench_correct.py")]),
    ("score_process", [str(HERE / "bench_score.py")]),
    ("tracker", [str(HERE / "bench_track.py")]),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/bench.json"))
    ap.add_argument("--only", nargs="*", help="section names")
    a = ap.parse_args()
    result: dict = {}
    for name, cmd in SECTIONS:
        if a.only and name not in a.only:
            continue
        print(f"bench: {name} ...", file=sys.stderr, flush=True)
        proc = subprocess.run([sys.executable, *cmd], capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return proc.returncode
        text = proc.stdout
        result.update(json.loads(text[text.index("{"):]))
    if a.only and a.out.exists():  # a partial run updates its sections and keeps the others' keys
        result = {**json.loads(a.out.read_text()), **result}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
