"""What the live map (``--web``) costs a flight, and how fast a delivery reaches a page.

The same demo (20 stub vehicles, 300 generated tasks, speedup 100) is flown
twice for the same wall time: first with no page (the baseline), then with the
live map's server and `--clients` pages streaming ``/api/events`` plus one poller
of ``/api/state`` at 10 Hz (over loopback sockets, from another process, so that
their JSON parsing is not the flight's). Printed as JSON: decision
point -> upload ACK (median, p95) and tasks done in both runs, and the process
CPU seconds of each; for the web run, the time to build one state (median, p95),
states pushed per second, bytes per state, and delivery -> state received by a
streaming client (the bridge's books read every 10 ms; median, max).

    python benchmarks/web.py [--vehicles 20] [--tasks 300] [--seconds 20] [--clients 5]
"""

from __future__ import annotations

import argparse
import http.client
import json
import multiprocessing
import statistics
import sys
import threading
import time
from pathlib import Path

# The repository root, not benchmarks/ (whose allocator.py would shadow the package).
sys.path[0] = str(Path(__file__).resolve().parents[1])

from uav_bridge.demo import DemoOptions, run_demo  # noqa: E402
from uav_bridge.web_server import WebServer  # noqa: E402


def _fly(args, on_state=None):
    cpu = time.process_time()
    r = run_demo(
        DemoOptions(
            vehicles=args.vehicles,
            tasks=args.tasks,
            seed=0,
            speedup=args.speedup,
            timeout_s=args.seconds,
            on_state=on_state,
        )
    )
    ack = r.live["point_to_ack_ms"]
    return {
        "decision_to_ack_ms_median": round(ack["median"], 2),
        "decision_to_ack_ms_p95": round(ack["p95"], 2),
        "uploads": ack["count"],
        "tasks_done": r.result.tasks_done,
        "cpu_s": round(time.process_time() - cpu, 2),
    }


def _stream(port: int, stop, seen: dict[int, float], sizes: list[int]) -> None:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request("GET", "/api/events")
    r = c.getresponse()
    while not stop.is_set():
        line = r.fp.readline()
        if not line:
            break
        if line.startswith(b"data: "):
            sizes.append(len(line))
            state = json.loads(line[6:])
            now = time.time()
            for v in state.get("victims", ()):
                if v["status"] == "served":
                    seen.setdefault(v["id"], now)
    c.close()


def _poll(port: int, stop) -> None:
    while not stop.is_set():
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        c.request("GET", "/api/state")
        c.getresponse().read()
        c.close()
        time.sleep(0.1)


def _pages(port: int, clients: int, stop, out) -> None:
    """The pages, in a process of their own; puts (first seen served, state sizes)."""
    seen: dict[int, float] = {}
    sizes: list[int] = []
    threads = [
        threading.Thread(target=_stream, args=(port, stop, seen, sizes), daemon=True)
        for _ in range(clients)
    ]
    threads.append(threading.Thread(target=_poll, args=(port, stop), daemon=True))
    for t in threads:
        t.start()
    stop.wait()
    out.put((seen, sizes))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--tasks", type=int, default=300)
    p.add_argument("--speedup", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=20.0, help="wall seconds to fly, each run")
    p.add_argument("--clients", type=int, default=5, help="pages streaming /api/events")
    args = p.parse_args()
    baseline = _fly(args)

    builds: list[float] = []
    counted: dict[int, float] = {}
    stop = threading.Event()
    server = WebServer().start()

    def on_state(source):
        def timed():
            t0 = time.perf_counter()
            out = source()
            builds.append((time.perf_counter() - t0) * 1e3)
            return out

        def books():
            while not stop.is_set():
                now = time.time()
                for tid in source.delivered():
                    counted.setdefault(tid, now)
                time.sleep(0.01)

        source.ground.on_change(server.wake)
        server.attach(timed)
        threading.Thread(target=books, daemon=True).start()

    mp = multiprocessing.get_context("spawn")
    pages_stop, out = mp.Event(), mp.Queue()
    pages = mp.Process(target=_pages, args=(server.port, args.clients, pages_stop, out))
    pages.start()
    t0 = time.perf_counter()
    web = _fly(args, on_state)
    wall = time.perf_counter() - t0
    stop.set()
    pages_stop.set()
    seen, sizes = out.get(timeout=30)
    pages.join(timeout=10)
    server.stop()
    lags = [(seen[t] - at) * 1e3 for t, at in counted.items() if t in seen]
    web.update(
        {
            "state_build_ms_median": round(statistics.median(builds), 2),
            "state_build_ms_p95": round(sorted(builds)[int(0.95 * (len(builds) - 1))], 2),
            "states_pushed_per_s": round(server.pushes / wall, 1),
            "bytes_per_state": int(statistics.median(sizes)) if sizes else 0,
            "delivery_to_client_ms_median": round(statistics.median(lags), 1) if lags else None,
            "delivery_to_client_ms_max": round(max(lags), 1) if lags else None,
            "deliveries_timed": len(lags),
            "server_errors": server.errors,
        }
    )
    print(
        json.dumps(
            {
                "vehicles": args.vehicles,
                "tasks": args.tasks,
                "speedup": args.speedup,
                "seconds": args.seconds,
                "clients": args.clients,
                "baseline_no_page": baseline,
                "with_web": web,
                "ack_median_ratio_web_vs_baseline": round(
                    web["decision_to_ack_ms_median"]
                    / max(baseline["decision_to_ack_ms_median"], 1e-9),
                    2,
                ),
                "cpu_ratio_web_vs_baseline": round(web["cpu_s"] / max(baseline["cpu_s"], 1e-9), 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
