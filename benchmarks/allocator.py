"""Speed of one Dec-MRTA decision against networkx's matching, on mid-mission states.

Robot states come from a Dec-MRTA run of M robots on the paper's 1000-task flood set
in the simulator, frozen at --at minutes (positions, next-free times, range and
payload as they are then; ``mission.simulator.snapshot``). The tasks of an M x N
case are N tasks of the set drawn with a fixed seed, so that the largest case
(100 x 1000) has a thousand columns mid-mission. For each case it times a whole
decision (incentive graph + matching) and, on the same graph,
``networkx.max_weight_matching``; it prints one JSON object per case:
``{m, n, at_min, edges, ours_ms_median, networkx_ms_median, ratio, same_weight}``.

With 100 robots that run lasts about 105 minutes, so the default, 60, is the middle
of it; ``--at 30,60,90`` also shows the early and the late mission (late, more
robots want the same few tasks and the matching works harder).

    python benchmarks/allocator.py [--at 60[,90...]] [--repeat 200] [--nx-repeat 1]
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

from allocator import Tasks, allocate, decide, matching_weight
from mission.datasets import flood_set, load_mat
from mission.domain import Fleet
from mission.simulator import snapshot


def networkx_matching(weights: np.ndarray) -> tuple[float, float]:
    g = nx.Graph()
    rows, cols = np.nonzero(weights > 0)
    g.add_weighted_edges_from(
        (("r", int(r)), ("t", int(c)), float(weights[r, c]))
        for r, c in zip(rows, cols, strict=True)
    )
    t0 = time.perf_counter()
    pairs = nx.max_weight_matching(g)
    elapsed = time.perf_counter() - t0
    return elapsed, float(sum(g[u][v]["weight"] for u, v in pairs))


def median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--at",
        default="60",
        help="snapshot time(s), minutes, comma-separated (default 60: mid-mission)",
    )
    ap.add_argument("--repeat", type=int, default=200, help="timed decisions per case")
    ap.add_argument(
        "--nx-repeat", type=int, default=1, help="timed networkx runs per case (0: skip networkx)"
    )
    ap.add_argument("--cases", default="10x100,50x500,100x1000", help="comma-separated MxN")
    args = ap.parse_args()

    path = flood_set(1000, 1)
    if not path.exists():
        print(f"benchmarks/allocator.py: error: data set not found: {path}", file=sys.stderr)
        return 2

    try:
        times = [float(v) for v in args.at.split(",")]
    except ValueError:
        print(
            f"benchmarks/allocator.py: error: --at {args.at!r}: minutes, comma-separated",
            file=sys.stderr,
        )
        return 2
    for at in times:
        for case in args.cases.split(","):
            m, n = (int(v) for v in case.lower().split("x"))
            scenario = load_mat(path, fleet=Fleet(size=m))
            robots, _ = snapshot(scenario, robots=m, at_min=at)
            every = scenario.tasks
            idx = np.sort(np.random.default_rng(0).choice(len(every.ids), n, replace=False))
            tasks = Tasks(every.position[idx], every.deadline[idx], every.ids[idx])
            # the decider: the robot that is next free, as in the simulator
            active = np.flatnonzero(robots.payload > 0)
            decider = int(robots.ids[active[np.argmin(robots.free_time[active])]])
            ours = median_ms(lambda r=robots, t=tasks, d=decider: decide(d, r, t), args.repeat)
            alloc = allocate(robots, tasks)
            w = alloc.graph.weights
            ours_weight = matching_weight(w, alloc.task_index)
            nx_ms = same = None
            if args.nx_repeat > 0:
                runs = [networkx_matching(w) for _ in range(args.nx_repeat)]
                nx_ms = float(np.median([t for t, _ in runs]) * 1e3)
                nx_weight = runs[0][1]
                same = bool(abs(ours_weight - nx_weight) <= 1e-9 * max(1.0, nx_weight))
            print(
                json.dumps(
                    {
                        "m": m,
                        "n": n,
                        "at_min": at,
                        "edges": int(alloc.graph.feasible.sum()),
                        "ours_ms_median": round(ours, 4),
                        "networkx_ms_median": None if nx_ms is None else round(nx_ms, 2),
                        "ratio": None if nx_ms is None else round(nx_ms / ours, 1),
                        "same_weight": same,
                    }
                ),
                flush=True,
            )

    return 0


if __name__ == "__main__":
    sys.exit(main())
