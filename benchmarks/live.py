"""Decision point -> mission upload ACK (verified), per vehicle, on the live loop.

20 stub vehicles (speedup 100), 500 generated tasks, Dec-MRTA agents, flown as
``mrta demo`` flies them, with its lead time (``--lead``, 1 mission minute),
``--runs`` times (``--stubs process``, the default: the stubs in a child
process, pinned to a core apart from the agents'; ``--stubs thread``: the stubs
in the agents' process, as the demo did before): every upload records the wall
time from the decision point (the lead point, the MISSION_ITEM_REACHED of the
release item arriving, or the refill / start noticed at the depot) to the
vehicle's MISSION_ACK of the new mission, verified by read-back. Prints JSON
with the median and p95 over all uploads, per run and per vehicle (of the
first run), against the target (median <= 50 ms; the headline is the median of
the runs' medians, since one run of this machine is noisy), and, as the
baseline measured in the same run, the allocator's share (decision compute
median) of that time. CPU per vehicle per wall second, of each run: the
agents' process (this one: agents, links, the ground station) and the stubs'
(their process; 0 with ``--stubs thread``, where they are this one's).
``--vehicles 100 --tasks 1000 --speedup 200`` is ``mrta demo --vehicles 100
--tasks 1000`` (issue 15's target).

Then the same flight once without a lead time: each agent decides at the
release of its task. The ``lead`` section compares the two: mission
seconds from a release reached to the mission to the next task started
(0 when it was on board; the time a vehicle is not yet heading to its next
victim), as the ratio lead / no lead, the tasks done in the same wall time, and
the decision -> ACK median and p95 of both (a lead point's upload happens while
the vehicle flies on to its task: `mrta demo`'s default, lead time 1 min).

The ``peers`` section (issue 14) compares the carriers in the same run:

- claim-to-peer latency: an agent publishes a new claim, a peer answers it with
  its own claim at once (``benchmarks/peer_echo.py``); the time from the publish
  to the answer received is a round trip, and half of it the one-way latency
  (median and p95 over ``--claims`` claims), over Zenoh between two processes on
  loopback TCP and over the in-process bus (threads);
- CPU per agent: ``mrta run`` on ``--cpu-vehicles`` stub vehicles (``mrta stub``,
  its own process, not counted) for ``--cpu-seconds``, with ``--agents thread``
  and ``--agents process``: CPU seconds (user + system) of the run and all its
  agent processes, per agent per wall second.

The ``split`` section (``--split``) flies the same number of vehicles with the
stubs in a process of their own (``mrta stub``) and the agents in another
(``mrta run``), each pinned to one core with ``taskset`` where it exists: as
with real vehicles, whose autopilots are not the ground station's CPU. It gives
the decision -> ACK median and p95 and the run's CPU seconds, beside the
demo's figures of the same run.

    python benchmarks/live.py [--vehicles 20] [--tasks 500] [--seconds 25] [--lead 1]
        [--runs 3] [--peers-only] [--claims 300] [--cpu-vehicles 5] [--cpu-seconds 15] [--split]
        [--stubs process|thread] [--phases]

``--phases`` also times each phase of the first flight's starts, wall and CPU
(``phases_ms``): where the time from the decision to the ACK goes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# The repository root, not benchmarks/ (whose allocator.py would shadow the package).
sys.path[0] = str(Path(__file__).resolve().parents[1])

from uav_bridge.demo import DemoOptions, run_demo  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--tasks", type=int, default=500)
    p.add_argument("--speedup", type=float, default=100.0)
    p.add_argument("--seconds", type=float, default=25.0, help="wall seconds to fly")
    p.add_argument("--lead", type=float, default=1.0, help="lead time of the runs, min")
    p.add_argument("--runs", type=int, default=3, help="runs with the lead time (median taken)")
    p.add_argument("--peers-only", action="store_true", help="only the peers section")
    p.add_argument("--no-peers", action="store_true", help="leave the peers section out")
    p.add_argument("--claims", type=int, default=300, help="claims timed per carrier")
    p.add_argument("--cpu-vehicles", type=int, default=5, help="vehicles of the CPU runs")
    p.add_argument("--cpu-seconds", type=float, default=15.0, help="wall seconds of each")
    p.add_argument("--split", action="store_true", help="also stubs and agents in two processes")
    p.add_argument(
        "--stubs",
        choices=("process", "thread"),
        default="process",
        help="where the demo runs its stubs (mrta demo --stubs; default: process, pinned apart)",
    )
    p.add_argument(
        "--phases",
        action="store_true",
        help="also time each phase from decision to ACK in the first flight (wall and CPU)",
    )
    args = p.parse_args()
    if args.peers_only:
        print(json.dumps({"peers": peers_section(args)}))
        return
    if args.runs < 1:
        p.error(f"--runs must be at least 1, got {args.runs}")
    phases = _Phases() if args.phases else None
    threads = _ThreadCpu() if args.phases else None
    with phases or contextlib.nullcontext(), threads or contextlib.nullcontext():
        runs = [_fly(args, args.lead)]
    runs += [_fly(args, args.lead) for _ in range(args.runs - 1)]
    without_lead = _fly(args, 0.0)
    r = runs[0][0]
    per_vehicle = {
        v["vehicle"]: [round(v["point_to_ack_ms_median"], 1), round(v["point_to_ack_ms_p95"], 1)]
        for v in r.live["vehicles"]
    }
    each = [_run_figures(run, cpu, args.vehicles) for run, cpu in runs]
    median = float(np.median([e["decision_to_ack_ms_median"] for e in each]))
    decisions = float(np.median([e["decision_compute_ms_median"] for e in each]))
    out = {
        "vehicles": args.vehicles,
        "tasks": args.tasks,
        "speedup": args.speedup,
        "stubs": args.stubs,
        "lead_min": args.lead,
        "decision_to_ack_ms_median": round(median, 2),
        "target_median_ms": 50.0,
        "meets_target": median <= 50.0,
        "decision_compute_ms_median": round(decisions, 3),
        "ratio_ack_to_compute": round(median / decisions, 1) if decisions else None,
        "runs": each,
        "per_vehicle_median_p95_ms": per_vehicle,
        "lead": _compare(without_lead[0], r, args.lead),
    }
    if phases is not None:
        out["phases_ms"] = phases.summary()
        out["cpu_s_by_thread"] = threads.summary(args.vehicles)
    if args.split:
        out["split"] = split_section(args)
    if not args.no_peers:
        out["peers"] = peers_section(args)
    print(json.dumps(out))


class _ThreadCpu:
    """CPU seconds of the first flight's threads in this process, by kind: the
    agents' loops (their decisions, claims and the fan-out of every publish to
    the other agents' views), the links' reader threads (MAVLink decoding and
    the protocol replies), the agents' beats, and the rest; each thread's
    ``time.thread_time()`` when it ends."""

    KINDS = (("agent ", "agents"), ("mavlink ", "links"), ("beat ", "beats"))

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.count: dict[str, int] = {}
        self._lock = threading.Lock()
        self._inner = threading.Thread.run

    def __enter__(self) -> _ThreadCpu:
        inner, me = self._inner, self

        def run(thread: threading.Thread) -> None:
            try:
                inner(thread)
            finally:
                kind = next((k for p, k in me.KINDS if thread.name.startswith(p)), "other")
                with me._lock:
                    me.cpu[kind] = me.cpu.get(kind, 0.0) + time.thread_time()
                    me.count[kind] = me.count.get(kind, 0) + 1

        threading.Thread.run = run
        self._t0 = time.thread_time()
        return self

    def __exit__(self, *exc) -> None:
        threading.Thread.run = self._inner
        self.cpu["main"] = time.thread_time() - self._t0

    def summary(self, vehicles: int) -> dict:
        out = {k: {"cpu_s": round(v, 2), "threads": self.count.get(k, 1)}
               for k, v in sorted(self.cpu.items(), key=lambda kv: -kv[1])}  # fmt: skip
        total = sum(self.cpu.values())
        out["total_cpu_s"] = round(total, 2)
        out["per_vehicle_cpu_s"] = round(total / max(1, vehicles), 3)
        return out


class _Phases:
    """Wall and thread-CPU time of each phase of a flight's start, from the decision
    to the verified ACK and the start: the agents' threads share one interpreter
    lock, and the difference between the two is the time a phase waited for it.

    The phases, as :func:`uav_bridge.takeover.take_over` runs them in flight:
    ``decide`` (the allocator's decision), ``reposition`` (the divert),
    ``read_old_current`` (where the old mission stopped), ``transfer`` (each
    upload and read-back transfer), ``read_back`` (the verification),
    ``upload`` (transfer and read-back), ``start`` (the mission started); and
    ``publish``, any agent's message to the others (a claim, a beat), delivered
    to every view before it returns.
    """

    TIMED = (
        ("mission.methods", "DecMRTA", "decide", "decide"),
        ("uav_bridge.vehicle", "Vehicle", "reposition", "reposition"),
        ("uav_bridge.takeover", None, "read_old_current", "read_old_current"),
        ("uav_bridge.vehicle", None, "run_transfer", "transfer"),
        ("uav_bridge.vehicle", "Vehicle", "_read_back", "read_back"),
        ("uav_bridge.vehicle", "Vehicle", "upload_mission", "upload"),
        ("uav_bridge.vehicle", "Vehicle", "start_mission", "start"),
        ("uav_bridge.peers", "InProcessBus", "publish", "publish"),
    )

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = {k[3]: [] for k in self.TIMED}
        self.cpu: dict[str, list[float]] = {k[3]: [] for k in self.TIMED}
        self._undo: list = []

    def __enter__(self) -> _Phases:
        import importlib

        for module, cls, name, key in self.TIMED:
            owner = importlib.import_module(module)
            owner = getattr(owner, cls) if cls else owner
            inner = getattr(owner, name)
            setattr(owner, name, self._timed(inner, key))
            self._undo.append((owner, name, inner))
        return self

    def __exit__(self, *exc) -> None:
        for owner, name, inner in reversed(self._undo):
            setattr(owner, name, inner)

    def _timed(self, inner, key: str):
        wall, cpu = self.wall[key], self.cpu[key]

        def timed(*a, **k):
            w0, c0 = time.perf_counter(), time.thread_time()
            try:
                return inner(*a, **k)
            finally:
                cpu.append((time.thread_time() - c0) * 1e3)
                wall.append((time.perf_counter() - w0) * 1e3)

        return timed

    def summary(self) -> dict:
        out = {}
        for key, wall in self.wall.items():
            if wall:
                w, c = np.array(wall), np.array(self.cpu[key])
                out[key] = {
                    "count": int(w.size),
                    "wall_median": round(float(np.median(w)), 2),
                    "wall_p95": round(float(np.percentile(w, 95)), 2),
                    "cpu_median": round(float(np.median(c)), 2),
                }
        return out


def peers_section(args) -> dict:
    return {
        "claim_to_peer_ms": {
            "zenoh": claim_latency("zenoh", args.claims),
            "inprocess": claim_latency("inprocess", args.claims),
        },
        "cpu_s_per_agent_per_wall_s": {
            mode: cpu_per_agent(mode, args.cpu_vehicles, args.cpu_seconds)
            for mode in ("thread", "process")
        },
    }


def _run_figures(r, cpu: dict, vehicles: int) -> dict:
    ack = r.live["point_to_ack_ms"]
    return {
        "uploads": ack["count"],
        "decision_to_ack_ms_median": round(ack["median"], 2),
        "decision_to_ack_ms_p95": round(ack["p95"], 2),
        "decision_compute_ms_median": round(r.result.decision_time_ms_median, 3),
        "tasks_done": r.result.tasks_done,
        "mission_min": round(r.live["mission_min"], 1),
        "wall_s": round(cpu["wall_s"], 1),
        "agents_cpu_s_per_vehicle_per_wall_s": round(cpu["agents"] / vehicles / cpu["wall_s"], 4),
        "stubs_cpu_s_per_vehicle_per_wall_s": round(cpu["stubs"] / vehicles / cpu["wall_s"], 4),
    }


def _fly(args, lead_min: float):
    """One flight: its result and CPU seconds (this process; the stubs' child process)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    r = _fly_once(args, lead_min)
    wall = time.perf_counter() - wall0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the stubs' process has ended
    stubs = (after.ru_utime - children.ru_utime) + (after.ru_stime - children.ru_stime)
    return r, {"agents": time.process_time() - cpu0, "stubs": stubs, "wall_s": wall}


def _fly_once(args, lead_min: float):
    stop = threading.Event()
    threading.Timer(args.seconds, stop.set).start()
    return run_demo(
        DemoOptions(
            vehicles=args.vehicles,
            tasks=args.tasks,
            speedup=args.speedup,
            seed=0,
            lead_min=lead_min,
            # as `mrta demo` runs by default: the stubs in a process of their own,
            # on a core apart from this one's threads (--stubs thread: as before)
            stubs=args.stubs,
            pin_cores=args.stubs == "process",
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
        # `mrta demo`'s default has a lead time: most decision points are then lead
        # points, whose upload (a divert, a fresh MISSION_CURRENT, the upload) is done
        # while the vehicle still flies to its task
        "decision_to_ack_ms_median": [
            round(base.live["point_to_ack_ms"]["median"], 2),
            round(lead.live["point_to_ack_ms"]["median"], 2),
        ],
        "decision_to_ack_ms_p95": [
            round(base.live["point_to_ack_ms"]["p95"], 2),
            round(lead.live["point_to_ack_ms"]["p95"], 2),
        ],
        "double_releases": lead.live["double_releases"],
        "conflicts": [base.result.conflicts, lead.result.conflicts],
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(ms: list[float]) -> dict:
    return {
        "claims": len(ms),
        "round_trip_median": round(float(np.median(ms)), 3),
        "round_trip_p95": round(float(np.percentile(ms, 95)), 3),
        "one_way_median": round(float(np.median(ms)) / 2, 3),
        "one_way_p95": round(float(np.percentile(ms, 95)) / 2, 3),
    }


def claim_latency(carrier: str, claims: int) -> dict:
    """Publish a claim, wait for the peer's answer; `claims` times (see the module docs)."""
    from uav_bridge.peers import ACTIVE, InProcessBus, PeerState, decode

    answered = threading.Event()
    want = [0]

    def receive(data: bytes) -> None:
        s = decode(data)
        if isinstance(s, PeerState) and s.agent == 2 and s.claim == want[0]:
            answered.set()

    echo = None
    if carrier == "zenoh":
        from uav_bridge.zenoh_bus import ZenohBus

        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        bus = ZenohBus(listen=[endpoint], agent=1, swarm="bench")
        echo = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("peer_echo.py")), endpoint, "bench"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        echo.stdout.readline()
        deadline = time.monotonic() + 10
        while 2 not in bus.alive() and time.monotonic() < deadline:
            time.sleep(0.01)
    else:
        bus = InProcessBus()
        seen: set[int] = set()
        inbox: queue.Queue = queue.Queue()

        def answer(data: bytes) -> None:  # heard on the publisher's thread, as an agent does
            s = decode(data)
            if isinstance(s, PeerState) and s.agent == 1 and s.claim not in seen:
                seen.add(s.claim)
                inbox.put(s.claim)

        def peer() -> None:  # the peer agent's own thread answers (as Agent's loop wakes)
            while (claim := inbox.get()) is not None:
                bus.publish(PeerState(2, claim, ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=claim))

        threading.Thread(target=peer, daemon=True).start()
        bus.subscribe(answer)
    bus.subscribe(receive)
    ms = []
    try:
        for k in range(1, claims + 1):
            want[0] = k
            answered.clear()
            t0 = time.perf_counter()
            bus.publish(PeerState(1, k, ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=k))
            if answered.wait(2.0):
                ms.append((time.perf_counter() - t0) * 1e3)
    finally:
        if echo is None:
            inbox.put(None)
        else:
            echo.stdin.close()
            echo.wait(10)
            bus.close()
    out = _stats(ms)
    out["unanswered"] = claims - len(ms)
    return out


def cpu_per_agent(mode: str, vehicles: int, seconds: float) -> dict:
    """CPU of ``mrta run --agents MODE`` (and its agent processes) per agent per wall second."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tasks.csv"
        depot = _victims_csv(path, 8 * vehicles, deadline_min=300)
        stub = subprocess.Popen(
            [sys.executable, "-m", "uav_bridge.cli", "stub", "--vehicles", str(vehicles),
             "--base-port", "0", "--speedup", "100", "--json", "--status-every", "0",
             "--home", f"{depot[0]},{depot[1]}"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        try:
            urls = [v["pymavlink"] for v in json.loads(stub.stdout.readline())["vehicles"]]
            argv = [sys.executable, "-m", "uav_bridge.cli", "run", "--tasks", str(path)]
            argv += ["--depot", f"{depot[0]},{depot[1]}", "--speedup", "100", "--quiet"]
            argv += ["--json", "--no-journal", "--agents", mode, "--timeout", str(seconds)]
            for u in urls:
                argv += ["--connect", u]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            run = subprocess.run(argv, capture_output=True, text=True, timeout=seconds + 60)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
        finally:
            stub.send_signal(signal.SIGTERM)
            stub.wait(10)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    done = json.loads(run.stdout)["tasks_done"] if run.stdout.strip() else None
    # An interpreter and the imports of a run, paid once per process: by the run
    # alone with threads, by every agent too with processes.
    start = _startup_cpu_s()
    starts = 1 + (vehicles if mode == "process" else 0)
    flying = max(cpu - starts * start, 0.0)
    return {
        "vehicles": vehicles,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "cpu_s_per_agent_per_wall_s": round(cpu / vehicles / wall, 4),
        "startup_cpu_s_per_process": round(start, 2),
        "cpu_s_per_agent_per_wall_s_without_startup": round(flying / vehicles / wall, 4),
        "tasks_done": done,
    }


def _victims_csv(path: Path, n: int, deadline_min: int | None = None) -> tuple[float, float]:
    """`n` seeded victims within 6 km of the depot, as a task CSV; the depot (lat, lon).
    Deadlines are `deadline_min`, or drawn from 20-120 min."""
    from mission.geodesy import LocalFrame

    depot = (47.3977, 8.5456)
    frame = LocalFrame(*depot)
    rng = np.random.default_rng(0)
    rows = ["id,lat,lon,deadline_min"]
    for tid in range(1, n + 1):
        x, y = rng.uniform(-6, 6, 2)
        lat, lon = frame.to_wgs84(x, y)
        deadline = deadline_min if deadline_min is not None else int(rng.uniform(20, 120))
        rows.append(f"{tid},{float(lat):.7f},{float(lon):.7f},{deadline}")
    path.write_text("\n".join(rows) + "\n")
    return depot


def split_section(args) -> dict:
    """`mrta stub` and `mrta run` in two processes, one core each (see the module docs)."""
    pinned = shutil.which("taskset") is not None and (os.cpu_count() or 1) > 1
    core = {k: ["taskset", "-c", k] if pinned else [] for k in ("0", "1")}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tasks.csv"
        depot = _victims_csv(path, args.tasks)
        stub = subprocess.Popen(
            [*core["0"], sys.executable, "-m", "uav_bridge.cli", "stub",
             "--vehicles", str(args.vehicles), "--base-port", "0", "--speedup", str(args.speedup),
             "--json", "--status-every", "0", "--home", f"{depot[0]},{depot[1]}"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        try:
            urls = [v["pymavlink"] for v in json.loads(stub.stdout.readline())["vehicles"]]
            argv = [*core["1"], sys.executable, "-m", "uav_bridge.cli", "run"]
            argv += ["--tasks", str(path), "--depot", f"{depot[0]},{depot[1]}", "--quiet"]
            argv += ["--speedup", str(args.speedup), "--json", "--no-journal"]
            argv += ["--timeout", str(args.seconds)]
            for u in urls:
                argv += ["--connect", u]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            run = subprocess.run(argv, capture_output=True, text=True, timeout=args.seconds + 120)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
        finally:
            stub.send_signal(signal.SIGTERM)
            stub.wait(10)
    d = json.loads(run.stdout)
    ack = d["live"]["point_to_ack_ms"]
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "vehicles": args.vehicles,
        "tasks": args.tasks,
        "pinned": pinned,
        "uploads": ack["count"],
        "decision_to_ack_ms_median": round(ack["median"], 2),
        "decision_to_ack_ms_p95": round(ack["p95"], 2),
        "meets_target": ack["median"] <= 50.0,
        "decision_compute_ms_median": round(d["decision_time_ms_median"], 3),
        "tasks_done": d["tasks_done"],
        "run_cpu_s": round(cpu, 1),
        "run_wall_s": round(wall, 1),
        # start-up (imports, the wait for 100 heartbeats) included: an upper bound
        "run_cpu_s_per_vehicle_per_wall_s": round(cpu / args.vehicles / wall, 4),
    }


def _startup_cpu_s() -> float:
    code = (
        "import uav_bridge.agent_cli, uav_bridge.live, uav_bridge.connection, "
        "uav_bridge.zenoh_bus, mission.geoinput, allocator"
    )
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


if __name__ == "__main__":
    main()
