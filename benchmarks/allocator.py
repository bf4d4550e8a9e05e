"""Speed of one Dec-MRTA decision against raw scipy assignment and networkx, on mid-mission states.

Robot states come from a Dec-MRTA run of M robots on the paper's 1000-task flood set
in the simulator, frozen at --at minutes (positions, next-free times, range and
payload as they are then; ``mission.simulator.snapshot``). The tasks of an M x N
case are N tasks of the set drawn with a fixed seed, so that the largest case
(100 x 1000) has a thousand columns mid-mission.

From that state the benchmark replays --repeat decisions as the simulator makes
them: the robot next free decides, takes its task (its next-free state moves there,
the task leaves the open set), and the next one decides. Each decision is timed
twice, interleaved with the reference on the same state:

- ``ours_ms``: ``decide`` as the simulator calls it, after the previous decision
  (the weight rows of robots that did not move are reused, ``allocator.weight_cache``);
- ``cold_ms``: the same decision with every cached row marked stale first (every
  weight computed, as when every robot has moved since the last decision);
- ``ours_in_solver_ms``: of a decision, the time inside linear_sum_assignment (on the
  rows that take part and the columns that can hold the matching), in another pass;
- ``lsa_ms``: raw ``scipy.optimize.linear_sum_assignment(w, maximize=True)`` alone on
  the weights w of that state's whole bigraph (``incentive_graph``), the floor the
  issue compares against; ``ratio = ours / lsa`` (medians, same run);
- ``plus_ms``: ``decide_plus`` (dec-plus) as the simulator calls it, on the same
  states after its own cache was cleared; ``plus_over_ours`` = plus / ours (issue 12
  allows 1.5 at 100 x 1000);
- ``networkx_ms``: ``networkx.max_weight_matching`` on the first state's graph, and
  whether its weight equals ours.

It prints one JSON object per case. With 100 robots the run lasts about 105 minutes,
so the default, 60, is the middle of it; ``--at 30,60,90`` also shows the early and
the late mission.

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

from scipy.optimize import linear_sum_assignment

import allocator.decision_plus
import allocator.matching
from allocator import Robots, Tasks, allocate, decide, incentive_graph, matching_weight
from allocator.sortie_mode import SortieBook
from allocator.weight_cache import thread_cache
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


def replay(robots: Robots, tasks: Tasks, count: int) -> list[tuple[int, Robots, Tasks]]:
    """`count` successive decision states from (robots, tasks), as the simulator
    makes them with no latency: the next-free robot with payload decides and moves
    to its task, which leaves the open set; a robot sent home stops deciding."""
    states = []
    out = np.zeros(len(robots), dtype=bool)
    pos, free = robots.position.copy(), robots.free_time.copy()
    rng, pay = robots.range_left.copy(), robots.payload.copy()
    while len(states) < count:
        ok = np.flatnonzero((pay > 0) & ~out)
        if ok.size == 0 or len(tasks) == 0:
            break
        r = int(ok[np.argmin(free[ok])])
        now = Robots(pos.copy(), free.copy(), rng.copy(), pay.copy(), robots.speed, robots.depot)
        states.append((r, now, tasks))
        d = decide(r, now, tasks)
        if d.task_id is None:
            out[r] = True
            continue
        i = int(np.flatnonzero(tasks.ids == d.task_id)[0])
        km = float(np.hypot(*(tasks.position[i] - pos[r])))
        pos[r], free[r], rng[r], pay[r] = tasks.position[i], d.finish_time, rng[r] - km, pay[r] - 1
        tasks = tasks.subset(np.arange(len(tasks)) != i)
    return states


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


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
            states = replay(robots, tasks, args.repeat)
            cache = thread_cache()
            ours, cold, raw = [], [], []
            for r, rob, tk in states:
                w = incentive_graph(rob, tk).weights
                raw.append(timed(lambda w=w: linear_sum_assignment(w, maximize=True)))
                cache.invalidate()
                cold.append(timed(lambda r=r, rob=rob, tk=tk: decide(r, rob, tk)))
            cache.clear()
            for r, rob, tk in states:
                ours.append(timed(lambda r=r, rob=rob, tk=tk: decide(r, rob, tk)))
            # once more, the solver timed inside the decision (the rest is ours)
            inner, spent = allocator.matching.linear_sum_assignment, []

            def solver(*a, inner=inner, spent=spent, **k):
                t0 = time.perf_counter()
                out = inner(*a, **k)
                spent.append(time.perf_counter() - t0)
                return out

            allocator.matching.linear_sum_assignment = solver
            inside = []
            try:
                cache.clear()
                for r, rob, tk in states:
                    spent.clear()
                    decide(r, rob, tk)
                    inside.append(sum(spent))
            finally:
                allocator.matching.linear_sum_assignment = inner
            allocator.decision_plus._local.cache.clear()
            # each robot with its book of sorties, cut once from the tasks (as the
            # simulator's dec-plus does at the start, outside any decision)
            first = SortieBook.cut(
                tasks, robots.depot[0], scenario.fleet.capacity, speed=scenario.fleet.speed
            )
            books = {r: first.for_robot() for r in range(m)}
            plus = [
                timed(
                    lambda r=r, rob=rob, tk=tk, b=books: allocator.decision_plus.decide_plus(
                        r, rob, tk, book=b[r]
                    )
                )
                for r, rob, tk in states
            ]
            plus_ms = float(np.median(plus) * 1e3)
            ours_ms, cold_ms, lsa_ms = (float(np.median(v) * 1e3) for v in (ours, cold, raw))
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
                        "decisions": len(states),
                        "ours_ms_median": round(ours_ms, 4),
                        "cold_ms_median": round(cold_ms, 4),
                        "ours_in_solver_ms_median": round(float(np.median(inside)) * 1e3, 4),
                        "lsa_ms_median": round(lsa_ms, 4),
                        "ratio_ours_over_lsa": round(ours_ms / lsa_ms, 3),
                        "ratio_cold_over_lsa": round(cold_ms / lsa_ms, 3),
                        # the target, set for 100 x 1000
                        "target_ms": round(min(0.5, 1.2 * lsa_ms), 4),
                        "ok": ours_ms <= min(0.5, 1.2 * lsa_ms) if (m, n) == (100, 1000) else None,
                        "plus_ms_median": round(plus_ms, 4),
                        "plus_over_ours": round(plus_ms / ours_ms, 3),
                        "plus_ok": plus_ms <= 1.5 * ours_ms if (m, n) == (100, 1000) else None,
                        "networkx_ms_median": None if nx_ms is None else round(nx_ms, 2),
                        "networkx_over_ours": None if nx_ms is None else round(nx_ms / ours_ms, 1),
                        "same_weight": same,
                    }
                ),
                flush=True,
            )

    return 0


if __name__ == "__main__":
    sys.exit(main())
