"""Speed of the mission simulator (prints one JSON object).

- the static 1000-task run with 100 robots (Dec-MRTA), target <= 1 s wall (issue 15),
  with the time spent inside scipy's linear_sum_assignment in one more such run (the
  part of the wall time no change around the matching can remove);
- the whole scalability sweep (1..100 robots, dec and rnd), target <= 60 s;
- a 200-task, 20-robot run with the matching done by networkx's
  max_weight_matching instead of the allocator's, in the same process: the ratio
  of the two wall times, and whether they complete the same tasks;
- a fixed reference computation, timed in the same run as the static one (best of
  --repeat): 200 raw ``linear_sum_assignment`` solves of seeded 100 x 500 uniform
  weights, about what the static run hands the solver. ``static_over_reference``
  compares runs made under different load (other work on the cores slows both).

Uses the paper's 1000-task set when present, else the generator's (seed 0).
Run: python benchmarks/simulate.py [--repeat K]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import networkx as nx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import allocator.matching
from allocator import incentive_graph
from mission.datasets import flood_set, load_mat
from mission.experiments import SWEEP
from mission.generator import generate
from mission.methods import Method
from mission.simulator import simulate


class DecMRTANetworkx(Method):
    """Dec-MRTA with the bigraph matched by networkx (the reference code's library)."""

    name = "dec-networkx"

    def decide(self, robot_id, robots, tasks, params):
        g = incentive_graph(robots, tasks, params)
        rows, cols = np.nonzero(g.weights > 0)
        graph = nx.Graph()
        graph.add_weighted_edges_from(
            (("r", int(r)), ("t", int(c)), float(g.weights[r, c]))
            for r, c in zip(rows, cols, strict=True)
        )
        me = ("r", int(np.flatnonzero(robots.ids == robot_id)[0]))
        for a, b in nx.max_weight_matching(graph):
            if me in (a, b):
                other = b if a == me else a
                return int(tasks.ids[other[1]])
        return None


def _best(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def _assignment_time(fn) -> tuple[float, int, float]:
    """CPU seconds inside linear_sum_assignment while `fn` runs, its calls, and all
    CPU seconds of the run."""
    inner = allocator.matching.linear_sum_assignment
    spent, calls = [0.0], [0]

    def timed(*args, **kwargs):
        t0 = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[0] += time.process_time() - t0
            calls[0] += 1

    allocator.matching.linear_sum_assignment = timed
    try:
        t0 = time.process_time()
        fn()
        total = time.process_time() - t0
    finally:
        allocator.matching.linear_sum_assignment = inner
    return spent[0], calls[0], total


def _reference() -> None:
    """The fixed computation the static run is compared with (seeded)."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(0)
    for _ in range(200):
        linear_sum_assignment(rng.random((100, 500)), maximize=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="best of K runs (default: 3)")
    args = ap.parse_args()
    path = flood_set(1000, 1)
    big = load_mat(path) if path.exists() else generate(1000, 0)

    static_s, res = _best(lambda: simulate(big, "dec", robots=100), args.repeat)
    reference_s, _ = _best(_reference, args.repeat)
    lsa_cpu, lsa_calls, run_cpu = _assignment_time(lambda: simulate(big, "dec", robots=100))

    t0 = time.perf_counter()
    for m in SWEEP:
        for method in ("dec", "rnd"):
            simulate(big, method, robots=m)
    sweep_s = time.perf_counter() - t0

    small = generate(200, 1)
    fast_s, fast = _best(lambda: simulate(small, "dec", robots=20), args.repeat)
    slow_s, slow = _best(lambda: simulate(small, DecMRTANetworkx(), robots=20), 1)

    print(
        json.dumps(
            {
                "scenario": big.name,
                "static_1000_tasks_100_robots": {
                    "wall_s": round(static_s, 3),
                    "target_s": 1.0,
                    "ok": static_s <= 1.0,
                    "reference_s": round(reference_s, 3),
                    "static_over_reference": round(static_s / reference_s, 3),
                    "cpu_s": round(run_cpu, 3),
                    "linear_sum_assignment_cpu_s": round(lsa_cpu, 3),
                    "linear_sum_assignment_calls": lsa_calls,
                    "tasks_done": res.tasks_done,
                    "decisions": res.decisions,
                    "decision_time_ms_median": round(res.decision_time_ms_median, 3),
                },
                "scalability_sweep": {
                    "robots": list(SWEEP),
                    "methods": ["dec", "rnd"],
                    "wall_s": round(sweep_s, 3),
                    "target_s": 60.0,
                    "ok": sweep_s <= 60.0,
                },
                "networkx_matching_200_tasks_20_robots": {
                    "allocator_wall_s": round(fast_s, 4),
                    "networkx_wall_s": round(slow_s, 4),
                    "ratio_networkx_over_allocator": round(slow_s / fast_s, 1),
                    "tasks_done_allocator": fast.tasks_done,
                    "tasks_done_networkx": slow.tasks_done,
                },
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
