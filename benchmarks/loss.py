"""Lossy links: mission uploads and double releases at 0/10/20/30 % loss (prints JSON).

1. Uploads: one stub vehicle per loss level (loss each way, seeded), `--uploads`
   uploads of a `--items`-item mission with the bridge's defaults, each verified
   by a read-back. Per level: uploads tried and succeeded (verified), median and
   p95 time of a verified upload, and their ratio to the same run at 0 % loss
   (the baseline, measured in this run).
2. Double releases: ``mrta demo`` (10 vehicles, 300 tasks, lead time 1 min) at
   20 % loss: the agents' count of releases reported over a task already
   delivered, and the stubs' own count of kits released over a victim that
   had had one (``stub_kits.wasted``: also those whose report was lost). Every
   kit the stubs released is sorted: first over a victim booked done, first
   over a victim reached after its deadline (``late``), wasted, off target, or
   first over a victim with no booking and no late report (``unbooked``: a
   delivery lost from the books; listed).
   With ``--demo-baseline`` the same demo at 0 % loss too; with ``--demo-seeds
   0,1,2`` the demo once per seed and the wasted kits summed (a double kit is a
   race of a few hundred ms: one run says little).

Run: python benchmarks/loss.py [--uploads 50] [--items 10] [--autopilot px4] [--no-demo]
     [--demo-seeds 0,1,2] [--uploads 0: the demo only]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_stub import DEFAULT_HOME, Swarm
from uav_bridge.connection import Connection
from uav_bridge.mission_items import MissionItem, build_mission

LEVELS = (0.0, 0.1, 0.2, 0.3)


def _mission(n_items: int, k: int, autopilot: str):
    lat, lon = DEFAULT_HOME
    # n_items - 2 targets: each is a waypoint and a release; then depot and land.
    n = max(1, (n_items - 2) // 2)
    targets = [(lat + 4e-4 * (j + 1), lon + 3e-4 * ((j + k) % 5)) for j in range(n)]
    return build_mission(targets, autopilot=autopilot, depot=DEFAULT_HOME)


def _p95(values: list[float]) -> float:
    ordered = sorted(values)  # nearest rank
    return ordered[max(0, math.ceil(0.95 * len(ordered)) - 1)]


def bench_uploads(loss: float, uploads: int, n_items: int, autopilot: str, seed: int) -> dict:
    times: list[float] = []
    errors: dict[str, int] = {}
    resends = 0
    with Swarm(n=1, autopilot=autopilot, speedup=1, loss=loss, seed=seed) as swarm:
        with Connection([url for _, url in swarm.endpoints], stream_rates={}) as conn:
            vehicle = conn.wait_vehicle(1, timeout=30)
            vehicle.upload_mission([MissionItem(0, 6, 16, x=1, y=1)], verify=False)  # warm-up
            items = 0
            for k in range(uploads):
                mission = _mission(n_items, k, autopilot)
                items = len(mission.items)
                t0 = time.perf_counter()
                try:
                    report = vehicle.upload_mission(mission)
                except Exception as exc:  # counted, and the kind reported
                    name = type(exc).__name__
                    errors[name] = errors.get(name, 0) + 1
                    continue
                if report.verified:
                    times.append(time.perf_counter() - t0)
                    resends += report.resends
            link = swarm.vehicle(1).link_stats()
    out = {
        "loss_each_way": loss,
        "items": items,
        "tried": uploads,
        "succeeded_verified": len(times),
        "errors": errors,
        "median_ms": round(statistics.median(times) * 1e3, 1) if times else None,
        "p95_ms": round(_p95(times) * 1e3, 1) if times else None,
        "resends_per_upload": round(resends / max(1, len(times)), 2),
        "datagrams_lost": {"to_vehicle": link["lost_in"], "from_vehicle": link["lost_out"]},
    }
    return out


def bench_demo(loss: float, seed: int) -> dict:
    from uav_bridge.demo import DemoOptions, run_demo

    t0 = time.perf_counter()
    r = run_demo(DemoOptions(vehicles=10, tasks=300, loss=loss, lead_min=1.0, seed=seed))
    lv = r.live
    return {
        "loss_each_way": loss,
        "tasks": 300,
        "tasks_done": r.result.tasks_done,
        "double_releases_reported": lv["double_releases"],
        "stub_kits": lv.get("stub_kits"),
        "lead_decisions": lv["lead_decisions"],
        "lead_races": lv["lead_races"],
        "rejected": lv["rejected"],
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--uploads", type=int, default=50, help="uploads per level (50)")
    parser.add_argument("--items", type=int, default=10, help="items per mission (10)")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument("--seed", type=int, default=0, help="seed of the loss (0)")
    parser.add_argument("--no-demo", action="store_true", help="skip the demo at 20 %% loss")
    parser.add_argument("--demo-baseline", action="store_true", help="also the demo at 0 %% loss")
    parser.add_argument(
        "--demo-seeds", default=None, help="seeds of the demo at 20 %% loss, e.g. 0,1,2 (--seed)"
    )
    args = parser.parse_args()
    levels = []
    for loss in LEVELS if args.uploads > 0 else ():
        level = bench_uploads(loss, args.uploads, args.items, args.autopilot, args.seed)
        print(f"uploads: {level}", file=sys.stderr)
        levels.append(level)
    base = levels[0] if levels else {}
    for level in levels:
        for key in ("median_ms", "p95_ms"):
            ok = level[key] is not None and base[key]
            level[f"{key[:-3]}_ratio_to_0"] = round(level[key] / base[key], 2) if ok else None
    out = {
        "benchmark": "loss",
        "autopilot": args.autopilot,
        "uploads": levels,
        "all_verified_at_30": bool(levels)
        and levels[-1]["succeeded_verified"] == levels[-1]["tried"],
    }
    if not args.no_demo:
        seeds = [args.seed]
        if args.demo_seeds:
            seeds = [int(s) for s in args.demo_seeds.split(",")]
        demos = []
        for s in seeds:
            demos.append(bench_demo(0.2, s))
            print(f"demo: seed {s}: {demos[-1]}", file=sys.stderr)
        if args.demo_baseline:
            demos.insert(0, bench_demo(0.0, args.seed))
        out["demo"] = demos
        lossy = [d for d in demos if d["loss_each_way"] > 0]
        kits = [d["stub_kits"] or {} for d in lossy]
        out["wasted_kits_at_20"] = {
            "runs": len(lossy),
            "tasks": sum(d["tasks"] for d in lossy),
            "tasks_done": sum(d["tasks_done"] for d in lossy),
            **{
                key: sum(k.get(key, 0) for k in kits)
                for key in ("released", "booked", "late", "wasted", "off_target")
            },
            "unbooked": [u for k in kits for u in k.get("unbooked", [])],
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
