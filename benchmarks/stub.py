"""CPU cost of many stub vehicles: CPU seconds per wall second, against a 1.0 budget.

Starts N vehicles (default 100) in this process at their normal stream rates, a
listener in a separate process on every vehicle's port (so each datagram is
really delivered, and its cost is not charged to the stub), and measures this
process's CPU time over a window of wall time (default 30 s). Optionally every
vehicle flies a long mission meanwhile (``--flying``, the default), so flight
and mission events are part of the load.

Prints one JSON object: cpu_per_wall, the budget (one core = 1.0), their ratio,
the datagrams per second the listener received, and pass/fail.

    python benchmarks/stub.py [--vehicles 100] [--seconds 30] [--no-flying]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm

BUDGET = 1.0  # CPU seconds per wall second: one core

LISTENER = r"""
import json, selectors, socket, sys, time
ports = [int(p) for p in sys.argv[1].split(",")]
seconds = float(sys.argv[2])
sel = selectors.DefaultSelector()
for p in ports:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", p))
    s.setblocking(False)
    sel.register(s, selectors.EVENT_READ)
print("ready", flush=True)
count = 0
start = None
end = time.monotonic() + seconds + 60
while time.monotonic() < end:
    for key, _ in sel.select(0.5):
        while True:
            try:
                key.fileobj.recv(65535)
            except BlockingIOError:
                break
            if start is None:
                start = time.monotonic()
            count += 1
    if start is not None and time.monotonic() - start >= seconds:
        break
print(json.dumps({"datagrams": count, "seconds": time.monotonic() - (start or time.monotonic())}))
"""


def _fly_everyone(swarm: Swarm) -> None:
    """Give every vehicle a long mission through its in-process state (no client needed)."""
    from sim_stub.flavour import Behaviour
    from sim_stub.mission_store import MissionItem

    for handle in swarm:
        v = handle._v  # benchmark only: drive the vehicle without a ground station
        lat, lon, _ = v.missions.home()
        items = []
        for k in range(20):
            items.append(
                MissionItem(k, 6, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                            round((lat + 0.01 * (k % 2)) * 1e7), round(lon * 1e7), 30.0)
            )  # fmt: skip
        with swarm._lock:
            v.missions.items = items
            v.flight.load_mission(items)
            v.flight.set_behaviour(Behaviour.MISSION)
            v.flight.arm()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--no-flying", action="store_true", help="vehicles stay on the ground")
    args = p.parse_args()

    swarm = Swarm(args.vehicles, speedup=1.0)
    ports = ",".join(str(h.port) for h in swarm)
    listener = subprocess.Popen(
        [sys.executable, "-c", LISTENER, ports, str(args.seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert listener.stdout.readline().strip() == "ready"
    swarm.start()
    if not args.no_flying:
        _fly_everyone(swarm)
    time.sleep(2.0)  # warm-up
    print(f"measuring {args.vehicles} vehicles for {args.seconds:g} s ...", file=sys.stderr)
    cpu0, wall0 = time.process_time(), time.monotonic()
    time.sleep(args.seconds)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    airborne = sum(not s.landed for s in swarm.states())
    swarm.stop()
    out, _ = listener.communicate(timeout=120)
    heard = json.loads(out.strip().splitlines()[-1])
    cpu_per_wall = cpu / wall
    print(
        json.dumps(
            {
                "benchmark": "sim_stub vehicles in one process",
                "vehicles": args.vehicles,
                "flying": not args.no_flying,
                "airborne_at_end": airborne,
                "seconds": round(wall, 2),
                "cpu_seconds": round(cpu, 3),
                "cpu_per_wall": round(cpu_per_wall, 4),
                "budget_cpu_per_wall": BUDGET,
                "ratio_vs_budget": round(cpu_per_wall / BUDGET, 4),
                "datagrams_per_s_heard": round(heard["datagrams"] / max(heard["seconds"], 1e-9)),
                "datagrams_per_s_per_vehicle": round(
                    heard["datagrams"] / max(heard["seconds"], 1e-9) / args.vehicles, 2
                ),
                "pass": cpu_per_wall <= BUDGET,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
