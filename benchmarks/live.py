"""Decision point -> mission upload ACK (verified), per vehicle, on the live loop.

20 stub vehicles (speedup 100), 500 generated tasks, Dec-MRTA agents: every
upload records the wall time from the decision point (the MISSION_ITEM_REACHED
of the release item arriving, or the refill / start noticed at the depot) to
the vehicle's MISSION_ACK of the new mission, verified by read-back. Prints
JSON with the median and p95 over all uploads and per vehicle, against the
target (median <= 50 ms), and, as the baseline measured in the same run, the
allocator's share (decision compute median) of that time.

Then the same flight again with a lead time (``--lead``): each agent decides
its next task that many mission minutes before reaching its current one and
puts both on board. The ``lead`` section compares the two runs: mission
seconds from a release reached to the mission to the next task started
(0 when it was on board; the time a vehicle is not yet heading to its next
victim), as the ratio lead / no lead, and the tasks done in the same wall time.

    python benchmarks/live.py [--vehicles 20] [--tasks 500] [--seconds 25] [--lead 1]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

# The repository root, not benchmarks/ (whose allocator.py would shadow the package).
sys.path[0] = str(Path(__file__).resolve().parents[1])

from uav_bridge.demo import DemoOptions, run_demo  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--tasks", type=int, default=500)
    p.add_argument("--speedup", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=25.0, help="wall seconds to fly")
    p.add_argument("--lead", type=float, default=1.0, help="lead time of the second run, min")
    args = p.parse_args()
    r = _fly(args, 0.0)
    with_lead = _fly(args, args.lead)
    ack = r.live["point_to_ack_ms"]
    per_vehicle = {
        v["vehicle"]: [round(v["point_to_ack_ms_median"], 1), round(v["point_to_ack_ms_p95"], 1)]
        for v in r.live["vehicles"]
    }
    decisions = r.result.decision_time_ms_median
    out = {
        "vehicles": args.vehicles,
        "tasks": args.tasks,
        "speedup": args.speedup,
        "uploads": ack["count"],
        "decision_to_ack_ms_median": round(ack["median"], 2),
        "decision_to_ack_ms_p95": round(ack["p95"], 2),
        "target_median_ms": 50.0,
        "meets_target": ack["median"] <= 50.0,
        "decision_compute_ms_median": round(decisions, 3),
        "ratio_ack_to_compute": round(ack["median"] / decisions, 1) if decisions else None,
        "tasks_done": r.result.tasks_done,
        "mission_min": round(r.live["mission_min"], 1),
        "per_vehicle_median_p95_ms": per_vehicle,
        "lead": _compare(r, with_lead, args.lead),
    }
    print(json.dumps(out))


def _fly(args, lead_min: float):
    stop = threading.Event()
    threading.Timer(args.seconds, stop.set).start()
    return run_demo(
        DemoOptions(
            vehicles=args.vehicles,
            tasks=args.tasks,
            speedup=args.speedup,
            seed=0,
            lead_min=lead_min,
        ),
        stop_event=stop,
    )


def _compare(base, lead, lead_min: float) -> dict:
    b, x = base.live["release_to_next_start_s"], lead.live["release_to_next_start_s"]
    per_b = b["total"] / b["count"] if b["count"] else 0.0
    per_x = x["total"] / x["count"] if x["count"] else 0.0
    return {
        "lead_min": lead_min,
        "lead_decisions": lead.live["lead_decisions"],
        "releases_followed_by_a_task": [b["count"], x["count"]],
        "next_task_on_board_at_release": [b["on_board"], x["on_board"]],
        "release_to_next_start_s_mean": [round(per_b, 2), round(per_x, 2)],
        "release_to_next_start_s_median": [round(b["median"], 2), round(x["median"], 2)],
        "ratio_release_to_next_start_lead_to_none": round(per_x / per_b, 3) if per_b else None,
        "tasks_done_same_wall_time": [base.result.tasks_done, lead.result.tasks_done],
        "double_releases": lead.live["double_releases"],
        "conflicts": [base.result.conflicts, lead.result.conflicts],
    }


if __name__ == "__main__":
    main()
