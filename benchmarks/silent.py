"""Silent vehicles: kits released twice, and how many of them the books report.

``mrta demo`` on stubs (speedup 500) with vehicles that go silent and come back
(``--drop V:MIN:BACK``), for several silent-vehicle margins
(``--silent-margin``, :mod:`uav_bridge.silent`). The stubs' own records of every
kit released are the truth: for each margin the JSON has the tasks that got
two kits, how many of those the run reported as duplicates (all, if the
reconciliation works), the tasks done and the mission minutes a silent
vehicle's task waited before it was handed back. The baseline, measured in the
same run, is margin 0: a task handed back at the vehicle's expected arrival.

    python benchmarks/silent.py [--vehicles 6] [--tasks 60] [--margins 0,5,15]
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
from pathlib import Path

# The repository root, not benchmarks/ (whose allocator.py would shadow the package).
sys.path[0] = str(Path(__file__).resolve().parents[1])

import numpy as np  # noqa: E402

import sim_stub  # noqa: E402
from mission.generator import generate  # noqa: E402
from uav_bridge.demo import DemoOptions, run_demo  # noqa: E402


class _Recording(sim_stub.Swarm):
    last = None

    def __enter__(self):
        _Recording.last = self
        return super().__enter__()


def _kits(states, frame, task_xy) -> collections.Counter:
    out: collections.Counter = collections.Counter()
    for st in states:
        for rel in st.releases:
            x, y = frame.to_local(rel.lat, rel.lon)
            d = np.hypot(task_xy[:, 0] - float(x), task_xy[:, 1] - float(y))
            out[int(np.argmin(d))] += 1
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--vehicles", type=int, default=6)
    p.add_argument("--tasks", type=int, default=60)
    p.add_argument("--margins", default="0,5,15")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    sim_stub.Swarm = _Recording  # the demo builds its stubs through sim_stub.Swarm
    drop = {1: 10.0, 2: 20.0}
    back = {1: 60.0, 2: 35.0}
    frame = generate(args.tasks, args.seed).frame
    rows = []
    for margin in [float(m) for m in args.margins.split(",")]:
        r = run_demo(
            DemoOptions(
                vehicles=args.vehicles,
                tasks=args.tasks,
                seed=args.seed,
                speedup=500,
                timeout_s=300,
                lost_timeout_s=2.0,
                drop=drop,
                returns=back,
                silent_margin_min=margin,
            )
        )
        kits = _kits(_Recording.last.states(), frame, r.task_xy)
        waits = []
        for v in r.live["vehicles"]:
            text = " ".join(v["events"])
            for held, gone in zip(
                re.findall(r"([\d.]+) min  vehicle \d+: lost", text),
                re.findall(r"([\d.]+) min  vehicle \d+: task \d+ handed back: no word", text),
                strict=False,
            ):
                waits.append(float(gone) - float(held))
        rows.append(
            {
                "silent_margin_min": margin,
                "tasks_done": r.result.tasks_done,
                "tasks_total": r.result.tasks_total,
                "tasks_with_two_kits": sum(1 for n in kits.values() if n > 1),
                "duplicates_reported": len(r.live["duplicates"]),
                "after_silence_bookings": r.live["confirmed"]["after_silence"],
                "held_min_before_hand_back": waits,
                "wall_s": r.result.wall_time_s,
            }
        )
    print(json.dumps({"drop": drop, "back": back, "runs": rows}, indent=1))


if __name__ == "__main__":
    main()
