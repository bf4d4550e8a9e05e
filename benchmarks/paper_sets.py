"""Completion of dec and dec-plus on the paper's flood sets (validation, not tuning).

Static tasks, no latency, as the paper's scalability figures: n1000_run_1 at 10, 20,
50 and 100 robots, n350_run_1 at 5/10/20, n150_run_1 at 3/5, and the ten runs each of
n100 (20 robots) and n50 (10 robots), the compare experiment's sizes. Prints one
JSON object per case: tasks done by each method and a digest of dec's routes (two
code versions that give the same digest flew the same missions).

A change of the matching's tie-break is checked by running this before and after
it and comparing the figures side by side.

    python benchmarks/paper_sets.py [--methods dec,dec-plus] [--quick]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.datasets import flood_set, load_mat
from mission.simulator import simulate

CASES = (
    *((1000, 1, m) for m in (10, 20, 50, 100)),
    *((350, 1, m) for m in (5, 10, 20)),
    *((150, 1, m) for m in (3, 5)),
    *((100, run, 20) for run in range(1, 11)),
    *((50, run, 10) for run in range(1, 11)),
)


def digest(result) -> str:
    """Short hash of every robot's stops (task, arrival time rounded to 1e-6 min)."""
    h = hashlib.sha256()
    for route in result.routes:
        for s in route:
            h.update(f"{s.task}:{s.arrive_min:.6f};".encode())
        h.update(b"|")
    return h.hexdigest()[:12]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="dec,dec-plus", help="(default: dec,dec-plus)")
    ap.add_argument(
        "--quick", action="store_true", help="only run 1 of n100 and n50 (default: all ten)"
    )
    args = ap.parse_args()
    methods = args.methods.split(",")
    for n, run, m in CASES:
        if args.quick and n in (100, 50) and run > 1:
            continue
        path = flood_set(n, run)
        if not path.exists():
            print(f"benchmarks/paper_sets.py: error: data set not found: {path}", file=sys.stderr)
            return 2
        sc = load_mat(path)
        row: dict = {"set": f"n{n}_run_{run}", "robots": m, "tasks": len(sc.tasks)}
        for method in methods:
            t0 = time.perf_counter()
            res = simulate(sc, method, robots=m)
            row[f"{method}_done"] = res.tasks_done
            row[f"{method}_digest"] = digest(res)
            row[f"{method}_s"] = round(time.perf_counter() - t0, 2)
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
