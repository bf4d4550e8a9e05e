"""Bridge speed: mission upload over loopback to sim_stub vehicles (prints JSON).

1. 100-item upload to one stub vehicle: ours (uav_bridge, no read-back, as
   MAVSDK does none) against MAVSDK's mission_raw upload to the same vehicle in
   the same run, interleaved upload by upload, median of `--rounds`;
   ratio = ours / MAVSDK. Ours with the read-back verification is printed too.
2. 20 stub vehicles each receiving a 10-item mission at the same moment from
   one process (one thread per vehicle, verified by download): time until all
   are verified, and per vehicle the time to verified and, in separate rounds
   without the read-back, to the MISSION_ACK (median, p95).

Run: python benchmarks/bridge.py [--rounds 15] [--vehicles 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_stub import DEFAULT_HOME, Swarm
from uav_bridge.connection import Connection
from uav_bridge.mission_items import MissionItem

REL = 6


def _items(n: int) -> list[MissionItem]:
    lat, lon = DEFAULT_HOME
    return [
        MissionItem(
            k,
            REL,
            16,
            0,
            1,
            0.0,
            5.0,
            0.0,
            0.0,
            round((lat + 1e-4 * k) * 1e7),
            round((lon + 1e-4 * (k % 7)) * 1e7),
            20.0,
        )
        for k in range(n)
    ]


def _vehicle_address(url: str) -> tuple[str, int]:
    """The address the stub vehicle sends from (and answers on)."""
    with Connection(url, stream_rates={}) as conn:
        return conn.wait_vehicle(1, timeout=10).filter.peer


def bench_single(rounds: int, n_items: int) -> dict:
    """Ours and MAVSDK's uploads, interleaved one by one, to the same stub vehicle.

    MAVSDK listens where the vehicle sends (udpin on its port); ours talks to
    the vehicle's own address (udpout), which the stub answers like any peer,
    so both clients are up at once and load on the machine hits both alike.
    """
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionItem as RawItem
    from mavsdk.plugins.mission_raw import MissionRaw

    items = _items(n_items)
    raw_items = [
        RawItem(
            i.seq,
            i.frame,
            i.command,
            1 if i.seq == 0 else 0,
            i.autocontinue,
            i.param1,
            i.param2,
            i.param3,
            i.param4,
            i.x,
            i.y,
            i.z,
            0,
        )
        for i in items
    ]
    ours, ours_verified, theirs = [], [], []
    with Swarm(n=1, autopilot="px4", speedup=1) as swarm:
        (_, url), (_, mavsdk_url) = swarm.endpoints[0], swarm.mavsdk_endpoints[0]
        host, port = _vehicle_address(url)
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(mavsdk_url)
            system = sdk.first_autopilot(10.0)
            if system is None:
                raise TimeoutError(f"MAVSDK found no autopilot on {mavsdk_url}")
            raw = MissionRaw(system)
            with Connection(f"udpout:{host}:{port}", stream_rates={}) as conn:
                vehicle = conn.wait_vehicle(1, timeout=10)
                raw.upload_mission(raw_items[:2])  # warm-up, both
                vehicle.upload_mission(items[:2], verify=False)
                for k in range(rounds):
                    t0 = time.perf_counter()
                    vehicle.upload_mission(items, verify=False)
                    ours.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    raw.upload_mission(raw_items)
                    theirs.append(time.perf_counter() - t0)
                    if k % 3 == 0:
                        t0 = time.perf_counter()
                        vehicle.upload_mission(items, verify=True)
                        ours_verified.append(time.perf_counter() - t0)
        finally:
            sdk.destroy()
        stored = len(swarm.state(1).mission)
    med = statistics.median
    return {
        "items": n_items,
        "rounds": len(ours),
        "ours_ms": round(med(ours) * 1e3, 3),
        "mavsdk_ms": round(med(theirs) * 1e3, 3),
        "ratio_ours_over_mavsdk": round(med(ours) / med(theirs), 3),
        "ours_verified_ms": round(med(ours_verified) * 1e3, 3),
        "ours_min_ms": round(min(ours) * 1e3, 3),
        "mavsdk_min_ms": round(min(theirs) * 1e3, 3),
        "vehicle_holds": stored,
    }


def _all_at_once(vehicles, items, verify: bool) -> tuple[float, list[float]]:
    """Every vehicle uploads at the same moment (one thread each): total and per-vehicle s."""
    barrier = threading.Barrier(len(vehicles) + 1)
    done: list[float] = []
    errors: list[BaseException] = []
    lock = threading.Lock()

    def run(vehicle):
        barrier.wait()
        t0 = time.perf_counter()
        try:
            vehicle.upload_mission(items, verify=verify)
        except BaseException as exc:  # reported below, not hidden
            with lock:
                errors.append(exc)
            return
        with lock:
            done.append(time.perf_counter() - t0)

    threads = [threading.Thread(target=run, args=(v,)) for v in vehicles]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    total = time.perf_counter() - t0
    if errors:
        raise RuntimeError(f"{len(errors)} uploads failed: {errors[0]}")
    return total, done


def _p95(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[int(0.95 * (len(ordered) - 1))]


def bench_swarm(n_vehicles: int, n_items: int, rounds: int) -> dict:
    items = _items(n_items)
    totals, per_vehicle, acked = [], [], []
    with Swarm(n=n_vehicles, autopilot="px4", speedup=1) as swarm:
        with Connection([url for _, url in swarm.endpoints], stream_rates={}) as conn:
            vehicles = conn.wait_vehicles(n_vehicles, timeout=20)
            for _ in range(rounds):
                total, each = _all_at_once(vehicles, items, verify=True)
                totals.append(total)
                per_vehicle += each
                # Upload to MISSION_ACK only: what the live loop waits for.
                acked += _all_at_once(vehicles, items, verify=False)[1]
            held = [len(s.mission) for s in swarm.states()]
    ms = 1e3
    return {
        "vehicles": n_vehicles,
        "items_each": n_items,
        "rounds": rounds,
        "all_verified_ms_median": round(statistics.median(totals) * ms, 2),
        "all_verified_ms_max": round(max(totals) * ms, 2),
        "within_1s": max(totals) <= 1.0,
        "per_vehicle_verified_ms_median": round(statistics.median(per_vehicle) * ms, 2),
        "per_vehicle_verified_ms_p95": round(_p95(per_vehicle) * ms, 2),
        "per_vehicle_ack_ms_median": round(statistics.median(acked) * ms, 2),
        "per_vehicle_ack_ms_p95": round(_p95(acked) * ms, 2),
        "every_vehicle_holds_it": all(h == n_items for h in held),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=40, help="uploads of each (default 40)")
    parser.add_argument("--items", type=int, default=100, help="items, single upload (default 100)")
    parser.add_argument("--vehicles", type=int, default=20, help="swarm size (default 20)")
    args = parser.parse_args()
    single = bench_single(args.rounds, args.items)
    print(f"single: {single}", file=sys.stderr)
    swarm = bench_swarm(args.vehicles, 10, 5)
    print(
        json.dumps(
            {
                "benchmark": "bridge",
                "single_upload": single,
                "single_target": {
                    "ours_le_50ms": single["ours_ms"] <= 50,
                    "ratio_le_1.5": single["ratio_ours_over_mavsdk"] <= 1.5,
                },
                "swarm_upload": swarm,
            }
        )
    )


if __name__ == "__main__":
    main()
