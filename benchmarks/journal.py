"""What the mission journal costs: events per second, its share of a decision, bytes per 1000 tasks.

Three figures, each against a baseline measured in the same run:

* ``events_per_s``: :meth:`Journal.record` of claim-sized events on disk (WAL,
  ``synchronous=FULL``: one fsync per event), against the same inserts into an
  in-memory SQLite database (``ratio_to_memory``: what durability costs).
* ``decision``: one Dec-MRTA decision at 100 robots x 1000 tasks on the paper's
  n1000 set mid-mission (as ``benchmarks/allocator.py``), alone and followed by the
  three journal records a decision makes (the decision and its claim, not waited
  for, and its mission, on disk before its upload); ``overhead`` is the ratio.
* ``threads``: --threads threads (the agents of a run) recording durable
  claim-sized events at once, each returning only when its event is on disk:
  the :class:`Journal` (group commit, one transaction for the events that gather
  during a write) against one transaction per event under a lock, the journal
  before group commit (``speedup``: events per second, journal / one-by-one;
  per-record latency median and p95 for both; transactions per event).
* ``bytes_per_1000_tasks``: the journal of ``mrta demo`` (stub vehicles) for
  ``--tasks`` tasks, scaled to 1000; the events are per task, so it scales linearly.

    python benchmarks/journal.py [--events 2000] [--repeat 200] [--tasks 100]
                                 [--threads 100] [--per-thread 20]
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from allocator import Tasks, decide  # noqa: E402
from mission.datasets import flood_set, load_mat  # noqa: E402
from mission.domain import Fleet  # noqa: E402
from mission.simulator import snapshot  # noqa: E402
from uav_bridge.journal import Journal, read_journal  # noqa: E402

CLAIM = {"stamp": 123456, "slot": "claim"}
MISSION = {"tasks": [412, 77], "items": 9}


def events_per_s(folder: Path, n: int) -> dict:
    with Journal(folder / "rate.journal") as j:
        t0 = time.perf_counter()
        for k in range(n):
            j.record("claim", mission_min=k * 0.01, vehicle=3, task=k, **CLAIM)
        disk = n / (time.perf_counter() - t0)
    db = sqlite3.connect(":memory:", isolation_level=None)
    db.execute("CREATE TABLE events(seq INTEGER PRIMARY KEY, wall, mm, kind, v, t, data)")
    t0 = time.perf_counter()
    for k in range(n):
        with db:
            db.execute(
                "INSERT INTO events(wall, mm, kind, v, t, data) VALUES (?, ?, ?, ?, ?, ?)",
                (time.time(), k * 0.01, "claim", 3, k, json.dumps(CLAIM)),
            )
    memory = n / (time.perf_counter() - t0)
    return {"events": n, "events_per_s": round(disk), "memory_events_per_s": round(memory),
            "ratio_to_memory": round(memory / disk, 1)}  # fmt: skip


class _OneByOne:
    """The journal as it was: one transaction (and fsync) per event, under a lock."""

    def __init__(self, path: Path) -> None:
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("CREATE TABLE events(seq INTEGER PRIMARY KEY, wall, mm, kind, v, t, data)")
        self._lock = threading.Lock()
        self.transactions = 0

    def record(self, kind: str, *, mission_min: float, vehicle: int, task: int, **data) -> int:
        text = json.dumps(data, separators=(",", ":"))
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO events(wall, mm, kind, v, t, data) VALUES (?, ?, ?, ?, ?, ?)",
                (time.time(), mission_min, kind, vehicle, task, text),
            )
            self.transactions += 1
            return int(cur.lastrowid)

    def close(self) -> None:
        self._db.close()


def _hammer(journal, threads: int, per_thread: int) -> tuple[float, list[float]]:
    """Wall seconds for `threads` threads to record `per_thread` events each, and
    every record's latency."""
    latencies: list[float] = []
    start = threading.Barrier(threads + 1)

    def one(v: int) -> None:
        mine = []
        start.wait()
        for k in range(per_thread):
            t0 = time.perf_counter()
            journal.record("claim", mission_min=k * 0.01, vehicle=v, task=k, **CLAIM)
            mine.append(time.perf_counter() - t0)
        latencies.extend(mine)

    workers = [threading.Thread(target=one, args=(v,)) for v in range(threads)]
    for w in workers:
        w.start()
    start.wait()
    t0 = time.perf_counter()
    for w in workers:
        w.join()
    return time.perf_counter() - t0, latencies


def threaded(folder: Path, threads: int, per_thread: int) -> dict:
    n = threads * per_thread
    out: dict = {"threads": threads, "events": n}
    for name, journal in (
        ("one_by_one", _OneByOne(folder / "one-by-one.sqlite")),
        ("journal", Journal(folder / "threads.journal")),
    ):
        try:
            wall, lat = _hammer(journal, threads, per_thread)
        finally:
            journal.close()
        out[name] = {"events_per_s": round(n / wall),
                     "record_ms_median": round(float(np.median(lat)) * 1e3, 3),
                     "record_ms_p95": round(float(np.percentile(lat, 95)) * 1e3, 3),
                     "transactions_per_event": round(journal.transactions / n, 3)}  # fmt: skip
    out["speedup"] = round(out["journal"]["events_per_s"] / out["one_by_one"]["events_per_s"], 2)
    return out


def decision_cost(folder: Path, repeat: int) -> dict | None:
    path = flood_set(1000, 1)
    if not path.exists():
        return None
    scenario = load_mat(path, fleet=Fleet(size=100))
    robots, _ = snapshot(scenario, robots=100, at_min=60)
    t = scenario.tasks
    tasks = Tasks(t.position, t.deadline, t.ids)
    active = np.flatnonzero(robots.payload > 0)
    decider = int(robots.ids[active[np.argmin(robots.free_time[active])]])
    with Journal(folder / "decide.journal") as j:

        def plain() -> None:
            decide(decider, robots, tasks)

        def journalled() -> None:
            d = decide(decider, robots, tasks)
            task = d.task_id
            # as a run records them: the decision and the claim not waited for
            # (the agent, the bus recorder), the mission before its upload on disk
            j.record("decision", vehicle=decider, task=task, durable=False, open_tasks=1000,
                     peers=99, ms=1.0)  # fmt: skip
            j.record("claim", vehicle=decider, task=task, durable=False, **CLAIM)
            j.record("mission_uploading", vehicle=decider, task=task, **MISSION)

        times = {"plain": [], "journalled": []}
        for _ in range(repeat):  # interleaved, so that drift hits both alike
            for name, fn in (("plain", plain), ("journalled", journalled)):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    plain_ms = float(np.median(times["plain"]) * 1e3)
    with_ms = float(np.median(times["journalled"]) * 1e3)
    return {"robots": 100, "tasks": 1000, "decision_ms_median": round(plain_ms, 3),
            "with_journal_ms_median": round(with_ms, 3),
            "overhead": round(with_ms / plain_ms, 2)}  # fmt: skip


def size_per_1000(folder: Path, tasks: int) -> dict:
    path = folder / "demo.journal"
    cmd = [sys.executable, "-m", "uav_bridge.cli", "demo", "--vehicles", "10", "--tasks",
           str(tasks), "--quiet", "--no-map", "--journal", str(path)]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - t0
    c = read_journal(path)
    size = path.stat().st_size
    kinds: dict[str, int] = {}
    for e in c.events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    return {"demo_tasks": tasks, "journal_bytes": size, "events": len(c.events),
            "bytes_per_1000_tasks": round(size * 1000 / tasks), "events_by_kind": kinds,
            "demo_wall_s": round(wall, 1)}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--events", type=int, default=2000, help="events timed for the rate")
    ap.add_argument("--repeat", type=int, default=200, help="timed decisions")
    ap.add_argument("--tasks", type=int, default=100, help="tasks of the demo measured for size")
    ap.add_argument("--threads", type=int, default=100, help="threads recording at once")
    ap.add_argument("--per-thread", type=int, default=20, help="events each thread records")
    args = ap.parse_args()
    for name in ("events", "repeat", "tasks", "threads", "per_thread"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        out = {"rate": events_per_s(folder, args.events)}
        out["threads"] = threaded(folder, args.threads, args.per_thread)
        out["decision"] = decision_cost(folder, args.repeat)
        out["size"] = size_per_1000(folder, args.tasks)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
