"""Centralized baselines against Dec-MRTA, through the same simulator.

1. The ten 10-task flood sets with 4 robots: completion and compute time of ilp, dec
   and rnd, and the ratio of compute times ilp / dec (the paper: about 10^3).
2. The 1000-task set with 20, 50 and 100 robots: completion of the OR-Tools VRP
   against dec, and their compute times.

Prints one JSON object.

    python benchmarks/centralized.py [--vrp-time-limit 60] [--robots 20,50,100]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mission.argtypes import int_list
from mission.datasets import flood_set, load_mat
from mission.methods import make_method
from mission.simulator import simulate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--vrp-time-limit", type=float, default=60.0, help="seconds per VRP plan")
    ap.add_argument(
        "--robots", type=int_list, default=[20, 50, 100], help="fleet sizes on the 1000-task set"
    )
    ap.add_argument("--rnd-seeds", type=int, default=5, help="seeds of RND-Feas per set")
    args = ap.parse_args()
    small = [flood_set(10, k) for k in range(1, 11)]
    big = flood_set(1000, 1)
    missing = [p for p in [*small, big] if not p.exists()]
    if missing:
        print(
            f"benchmarks/centralized.py: error: data set not found: {missing[0]}", file=sys.stderr
        )
        return 2

    rows: dict[str, list[tuple[float, float]]] = {"ilp": [], "dec": [], "rnd": []}
    for path in small:
        sc = load_mat(path)
        for method in ("ilp", "dec"):
            res = simulate(sc, make_method(method), robots=4)
            rows[method].append((res.completion_rate, res.compute_time_s_total))
        for seed in range(args.rnd_seeds):
            res = simulate(sc, make_method("rnd"), robots=4, seed=seed)
            rows["rnd"].append((res.completion_rate, res.compute_time_s_total))
    small_out = {
        m: {
            "completion_rate_mean": float(np.mean([c for c, _ in v])),
            "completion_rate_min": float(np.min([c for c, _ in v])),
            "compute_time_s_total_mean": float(np.mean([t for _, t in v])),
        }
        for m, v in rows.items()
    }
    ratio = (
        small_out["ilp"]["compute_time_s_total_mean"]
        / small_out["dec"]["compute_time_s_total_mean"]
    )

    big_out = []
    sc = load_mat(big)
    for m in args.robots:
        t0 = time.perf_counter()
        dec = simulate(sc, make_method("dec"), robots=m)
        dec_wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        vrp = simulate(sc, make_method("vrp", time_limit=args.vrp_time_limit), robots=m)
        vrp_wall = time.perf_counter() - t0
        big_out.append(
            {
                "robots": m,
                "dec_completion_rate": dec.completion_rate,
                "vrp_completion_rate": vrp.completion_rate,
                "dec_compute_time_s_total": dec.compute_time_s_total,
                "vrp_compute_time_s_total": vrp.compute_time_s_total,
                "vrp_time_limit_s": args.vrp_time_limit,
                "vrp_reloads_binding": vrp.plan_info.get("reloads_binding"),
                "dec_wall_s": round(dec_wall, 2),
                "vrp_wall_s": round(vrp_wall, 2),
            }
        )
        print(f"  1000 tasks, {m} robots done", file=sys.stderr, flush=True)
    print(
        json.dumps(
            {
                "ten_task_sets_4_robots": small_out,
                "ratio_compute_ilp_over_dec": round(ratio, 1),
                "thousand_tasks": big_out,
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
