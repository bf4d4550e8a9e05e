"""``mrta run --agents process``: one ``mrta agent`` process per vehicle, peers over Zenoh.

The ground station starts one :mod:`uav_bridge.agent_cli` process per vehicle
link, all on loopback Zenoh endpoints of free ports (each agent listens on its
own and connects to the ground station's and to every earlier agent's: a full
mesh, nothing else), with the same task file, depot, fleet and mission clock.
It connects to no vehicle itself: each agent process does, as it would on a
companion computer. It only listens (a ground :class:`~uav_bridge.peers.PeerView`
for the live table and the books) and, at the end, merges the agents' JSON
summaries into one, as ``mrta run`` with threads gives: the same keys, plus
``live["processes"]`` (each agent's exit and journal) and notes on agents whose
process left (their claims held, then re-served by a peer).

Each agent keeps its own journal (``<run journal>-agentK.journal``, K in
``--connect`` order; none with ``--no-journal``): its events and what it heard
from its peers, for ``mrta report``. There is no ``--resume`` in this mode: an
agent started again catches up from its peers and takes its vehicle's flight
over (:mod:`uav_bridge.rejoin`). Zenoh peers do not forward each other's
messages, so the agents form a full mesh (each connects to every earlier one).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mission.metrics import Result, Stop
from uav_bridge.live import LiveResult
from uav_bridge.peers import PeerView

__all__ = [
    "agent_argv",
    "agent_journals",
    "deliveries",
    "merge_summaries",
    "run_agent_processes",
    "run_processes_cli",
]

#: The mission starts once every agent's session hears every other agent: each
#: agent links to the ground station and to the agents started before it, and the
#: ground can hear them all before those links are up. Two agents that decided at
#: the start then took the same victim and neither heard the other's claim before
#: both released a kit there (a stub swarm whose vehicles were ready at different
#: moments). Seconds after which it starts anyway (a link that never comes):
MESH_WAIT_S = 5.0
#: Seconds each catch-up waits for the agents' answers meanwhile.
MESH_POLL_S = 0.2

#: Options of ``mrta run`` passed on to every ``mrta agent`` as they are.
_PASSED = (
    ("speedup", "--speedup"),
    ("method", "--method"),
    ("seed", "--seed"),
    ("lead_time", "--lead-time"),
    ("confirm", "--confirm"),
    ("speed", "--speed"),
    ("range", "--range"),
    ("payload", "--payload"),
    ("turnaround", "--turnaround"),
    ("reserve", "--reserve"),
    ("lost_timeout", "--lost-timeout"),
    ("silent_margin", "--silent-margin"),
    ("battery_swap", "--battery-swap"),
    ("signing_key", "--signing-key"),
    ("horizon", "--horizon"),
    ("wait", "--wait"),
    ("fix_timeout", "--fix-timeout"),
    ("timeout", "--timeout"),
)


def _ephemeral_low() -> int | None:
    """The first port of the kernel's ephemeral range (Linux), or None."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


# Where the search for a free port goes on: spread by pid, so that two runs on one
# machine seldom probe the same ports at once.
_candidates = itertools.count(os.getpid() * 7919)


def _free_port() -> int:
    """A TCP port on loopback for an agent to listen on, free now.

    Below the kernel's ephemeral range where there is one: a port from that range,
    left free between this choice and the agent's listen (a second or so, while
    the process starts), can be given meanwhile to any socket that connects out
    (seen in CI: "Can not create a new TCP listener ... Address already in use").
    """
    low = _ephemeral_low()
    if low is not None and low > 12_000:
        for _ in range(200):
            port = low - 8_000 + next(_candidates) % 8_000
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    continue
                return port
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _terminate(procs: list[subprocess.Popen]) -> None:
    """SIGTERM to every agent still running: it ends its run as a stop does."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)


def _agent_failed(k: int, url: str, proc: subprocess.Popen, err: bytes) -> OSError:
    last = err.decode(errors="replace").strip().splitlines()[-1:] or ["(nothing on stderr)"]
    return OSError(
        f"agent {k + 1} (--connect {url}) exited before the mission start "
        f"(exit {proc.returncode}): {last[0]}"
    )


def agent_journals(args, count: int) -> list[Path | None]:
    """Each agent's own journal: ``<run journal's stem>-agentK.journal`` (K from 1, in
    ``--connect`` order) beside where ``mrta run`` would keep its own; None with
    ``--no-journal``."""
    from uav_bridge.journal import default_journal_path

    if getattr(args, "no_journal", False):
        return [None] * count
    base = Path(args.journal) if args.journal else default_journal_path("run")
    return [base.with_name(f"{base.stem}-agent{k + 1}.journal") for k in range(count)]


def agent_argv(
    args,
    url: str,
    listen: str,
    peers: list[str],
    swarm: str,
    journal: Path | None = None,
    append: bool = False,
) -> list:
    """The command line of the ``mrta agent`` of vehicle link `url` (`append`: to its
    journal, restarted by a resume)."""
    argv = [sys.executable, "-m", "uav_bridge.cli", "agent", "--connect", url]
    argv += ["--tasks", str(args.tasks), "--depot", f"{args.depot[0]!r},{args.depot[1]!r}"]
    for name, flag in _PASSED:
        value = getattr(args, name, None)
        if value is not None:
            argv += [flag, str(value)]
    argv += ["--json", "--quiet", "--listen", listen, "--swarm", swarm]
    argv += ["--no-journal"] if journal is None else ["--journal", str(journal)]
    if append and journal is not None:
        argv += ["--append-journal"]
    # The clock starts once every agent is up (see run_agent_processes).
    argv += ["--await-start", f"{args.wait + args.fix_timeout + 30:g}"]
    for p in peers:
        argv += ["--peer", p]
    if getattr(args, "peer_config", None):
        argv += ["--peer-config", str(args.peer_config)]
    return argv


def run_agent_processes(
    args,
    scenario,
    progress=None,
    progress_s: float = 1.0,
    journals: list | None = None,
    resume=None,
) -> LiveResult:
    """Fly `scenario` (loaded from ``args.tasks``, depot ``args.depot``) with one agent
    process per ``args.connect`` link; the merged :class:`LiveResult`. `journals`: each
    agent's (default :func:`agent_journals`). `resume`: a
    :class:`~uav_bridge.process_resume.SwarmResume` to go on from (the agents catch
    up from it, append to their journals, and the mission clock goes on)."""
    from uav_bridge.zenoh_bus import ZenohBus

    if args.depot is None:
        raise ValueError("--agents process needs --depot (the agents must share one frame)")
    urls = list(args.connect)
    if journals is None:
        journals = agent_journals(args, len(urls))
    ground_ep = f"tcp/127.0.0.1:{_free_port()}"
    own = [f"tcp/127.0.0.1:{_free_port()}" for _ in urls]
    swarm = f"run{os.getpid()}"
    notes: list[str] = []
    procs: list[subprocess.Popen] = []
    t0 = time.perf_counter()
    with ZenohBus(listen=[ground_ep], swarm=swarm, config_file=args.peer_config) as bus:
        # No mission start yet: it is told (catch-up) once every agent is up and hears
        # every other (MESH_WAIT_S), as a run with threads starts its clock once every
        # vehicle is connected.
        bus.speedup = args.speedup
        if resume is not None:
            # No peer survived to tell the agents their last states: this session
            # does, from the journals, and the first run's clock goes on.
            from uav_bridge.task_feed import TaskFeed

            # The tasks too: an agent reconciles its vehicle before it announces any.
            now = (time.time() - resume.mission_start) * args.speedup / 60.0
            known = [n for n in TaskFeed(scenario, None).notices if n.release_min <= now]
            bus.remember(resume.states.values(), resume.stamp, known)
            bus.mission_start = resume.mission_start
        ground = PeerView(0, peer_timeout_s=math.inf)
        bus.subscribe(ground.receive, heard=ground.heard)
        margin = args.silent_margin

        def now_min() -> float:
            start = bus.mission_start
            return 0.0 if start is None else (time.time() - start) * args.speedup / 60.0

        def gone(agent: int) -> None:
            ground.lose(agent, margin)
            s = ground.states.get(agent)
            if s is not None and s.hold_until_min is not None:  # one that finished is no news
                notes.append(
                    f"agent {agent}'s process left the swarm at {now_min():.1f} min; its "
                    f"claims {sorted(s.claims())} held until {s.hold_until_min:.1f} min"
                )
                lost_claims[agent] = set(s.claims())

        lost_claims: dict[int, set[int]] = {}
        bus.on_peer_lost(gone)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [_root(), _pp()])))
        for k, url in enumerate(urls):
            argv = agent_argv(
                args, url, own[k], [ground_ep, *own[:k]], swarm, journals[k], resume is not None
            )
            procs.append(
                subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
            )
        outs: list[tuple[bytes, bytes]] = [(b"", b"")] * len(procs)
        interrupted = False
        early: int | None = None
        up: float | None = None  # when every agent was heard by this session
        try:
            next_progress = 0.0
            while any(p.poll() is None for p in procs):
                time.sleep(0.05)
                if bus.mission_start is None:
                    # The start waits for every agent: one that has exited would hold
                    # the others until their --await-start (160 s) ran out, silently.
                    early = next((k for k, p in enumerate(procs) if p.poll() is not None), None)
                    if early is not None:
                        _terminate(procs)
                        break
                    if len(bus.alive()) >= len(procs):
                        up = up if up is not None else time.monotonic()
                        bus.catch_up(MESH_POLL_S)
                        meshed = bus.every_agent_hears(set(bus.alive()))
                        if meshed or time.monotonic() - up > MESH_WAIT_S:
                            bus.mission_start = time.time()
                if progress is not None and time.perf_counter() >= next_progress:
                    progress(_snapshot(ground, scenario, now_min()))
                    next_progress = time.perf_counter() + progress_s
        except KeyboardInterrupt:
            interrupted = True
            _terminate(procs)  # each agent sends its vehicle home and prints its summary
        for k, p in enumerate(procs):
            try:
                outs[k] = p.communicate(timeout=None if early is None else 10.0)
            except subprocess.TimeoutExpired:  # still awaiting the start: nothing flown
                p.kill()
                outs[k] = p.communicate()
        books = ground.delivered()
    if early is not None:
        raise _agent_failed(early, urls[early], procs[early], outs[early][1])
    docs, processes = [], []
    for url, p, (out, err), jpath in zip(urls, procs, outs, journals, strict=True):
        doc = None
        try:
            doc = json.loads(out) if out.strip() else None
        except json.JSONDecodeError:
            doc = None
        last = err.decode(errors="replace").strip().splitlines()[-1:] if err else []
        processes.append(
            {
                "connect": url,
                "exit": p.returncode,
                "stderr": last,
                "journal": None if jpath is None else str(jpath),
            }
        )
        if doc is not None:
            docs.append(doc)
    result = merge_summaries(
        docs, scenario, books, wall_s=time.perf_counter() - t0, interrupted=interrupted
    )
    _add_gone(result, ground, lost_claims)
    final = deliveries(docs, books)
    for agent, claims in lost_claims.items():
        for tid in sorted(claims):
            by = final.get(tid)
            if by is not None and by[0] != agent:
                notes.append(
                    f"task {tid}, held by agent {agent} when its process left, re-served by "
                    f"vehicle {by[0]} (delivered at {by[1]:.1f} min)"
                )
    # The agents noted the same departures: each once.
    result.live["notes"] = list(dict.fromkeys(notes + result.live["notes"]))
    result.live["processes"] = processes
    result.live["agents"] = "process"
    return result


def run_processes_cli(args, finish, progress_of) -> int:
    """``mrta run --agents process`` from its parsed `args` (`finish`, `progress_of`:
    ``mrta run``'s summary printer and live table)."""
    from mission.cli import fleet_from_args
    from mission.geoinput import load_tasks

    resume = None
    if args.resume is not None:
        from uav_bridge.process_resume import fill_args, find_agent_journals, plan_swarm_resume

        if args.no_journal:
            raise ValueError("--resume with --agents process appends to the agents' journals: "
                             "no --no-journal")  # fmt: skip
        resume = plan_swarm_resume(find_agent_journals(args.resume))
        fill_args(args, resume)
        args.journal = args.resume
    if Path(args.tasks).is_dir() or args.watch:
        raise ValueError("--agents process flies a task file: no folder, no --watch")
    if args.depot is None:
        raise ValueError("--agents process needs --depot (the agents must share one frame)")
    if args.battery_swap == "confirm":
        raise ValueError("--agents process: --battery-swap confirm needs this process's stdin")
    extra = {} if args.horizon is None else {"horizon": args.horizon}
    fleet = fleet_from_args(args, len(args.connect))
    sc = load_tasks(args.tasks, depot_latlon=args.depot, fleet=fleet, **extra)
    table, every = progress_of(args)
    journals = agent_journals(args, len(args.connect))
    if not args.quiet:
        kept = "" if journals[0] is None else f"; their journals: {journals[0]} and on"
        print(
            f"mrta run: {len(args.connect)} agent processes, peers over Zenoh on loopback{kept}",
            file=sys.stderr,
        )
        for note in resume.notes if resume is not None else ():
            print(f"resume: {note}", file=sys.stderr)
    result = run_agent_processes(args, sc, table, every, journals, resume)
    if resume is not None:
        result.live["notes"] = resume.notes + result.live["notes"]
    return finish(args, result)


def _add_gone(result: LiveResult, ground: PeerView, lost_claims: dict) -> None:
    """Agents heard of whose process gave no summary (killed): a row each, from their
    last state, so the summary names every vehicle of the swarm."""
    r = result.result
    ids = list(r.robot_ids or [])
    for agent, s in sorted(ground.states.items()):
        if agent in ids:
            continue
        ids.append(agent)
        r.routes.append([])
        held = sorted(lost_claims.get(agent, ()))
        result.live["vehicles"].append(
            {
                "vehicle": agent,
                "state": "agent process gone",
                "delivered": len(s.delivered),
                "km": 0.0,
                "conflicts": 0,
                "yields": 0,
                "lead_decisions": 0,
                "release_to_next_start_s": [],
                "point_to_ack_ms_median": 0.0,
                "point_to_ack_ms_p95": 0.0,
                "uploads": 0,
                "dropped": {},
                "last_insane": None,
                "events": [
                    "agent process gone, no summary; its last state: "
                    f"{len(s.delivered)} deliveries, claims held {held}"
                ],
            }
        )
    r.robot_ids, r.robots = ids, len(ids)


def _root() -> str:
    return str(Path(__file__).resolve().parents[1])


def _pp() -> str:
    return os.environ.get("PYTHONPATH", "")


def _snapshot(ground: PeerView, scenario, now: float) -> dict:
    delivered = ground.delivered()
    t = scenario.tasks
    done = sum(1 for i in t.ids.tolist() if i in delivered)
    expired = sum(
        1
        for i, d in zip(t.ids.tolist(), t.deadline.tolist(), strict=True)
        if i not in delivered and min(d, scenario.horizon) < now
    )
    rows = [
        {
            "vehicle": a,
            "state": s.status,
            "battery": None,
            "range_km": s.range_km,
            "payload": s.payload,
            "task": s.claim,
            "next_task": s.next_claim,
            "delivered": len(s.delivered),
        }
        for a, s in sorted(ground.states.items())
    ]
    counts = {"done": done, "open": len(t.ids) - done - expired, "expired": expired}
    return {"mission_min": now, "tasks": counts, "vehicles": rows, "news": []}


def _pct(values, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


def deliveries(docs: list[dict], books: dict) -> dict:
    """Task -> (vehicle, minute) of its first delivery: `books` (what the ground station
    heard) and the agents' own routes (an agent's last beat may not have reached it)."""
    delivered = dict(books)
    for d in docs:
        for rid, route in zip(d["robot_ids"], d.get("routes", []), strict=False):
            for s in route:
                if s["delivered"] and s["task"] is not None:
                    at = delivered.get(s["task"])
                    if at is None or s["arrive_min"] < at[1]:
                        delivered[s["task"]] = (int(rid), s["arrive_min"])
    return delivered


def merge_summaries(
    docs: list[dict], scenario, books: dict, *, wall_s: float, interrupted: bool = False
) -> LiveResult:
    """One :class:`LiveResult` from the agents' ``mrta agent --json`` summaries.

    `books` (task -> (vehicle, minute)) are the deliveries the ground station
    heard; each agent's own are added (its last beat may have been missed).
    """
    delivered = deliveries(docs, books)
    vehicles, routes, ids, tracks = [], [], [], {}
    samples: dict[str, list] = {"decision_ms": [], "point_to_ack_ms": []}
    for d in docs:
        lv = d["live"]
        for v in lv["vehicles"]:
            vehicles.append(v)
        for rid, route in zip(d["robot_ids"], d.get("routes", []), strict=False):
            routes.append([Stop(**s) for s in route])
            ids.append(int(rid))
        sm = lv.get("samples", {})
        for k in samples:
            samples[k] += sm.get(k, [])
        if "vehicle" in sm:
            tracks[int(sm["vehicle"])] = [tuple(p) for p in sm.get("track", [])]
    t = scenario.tasks
    task_ids = [int(i) for i in t.ids.tolist()]
    ended = [d["live"]["ended"] for d in docs]
    worst = next((e for e in ended if e not in ("complete", "horizon")), None)
    end = (
        "interrupted"
        if interrupted
        else (worst or ("horizon" if "horizon" in ended else "complete"))
    )
    if not docs:
        end = "no vehicles"
    now = max((d["live"]["mission_min"] for d in docs), default=0.0)
    done = np.array([i in delivered for i in task_ids], dtype=bool)
    deadline = np.asarray(t.deadline, dtype=float)
    cut = scenario.horizon if end in ("complete", "horizon") else min(now, scenario.horizon)
    expired = ~done & (deadline < cut)
    index = {rid: k for k, rid in enumerate(ids)}
    dms = samples["decision_ms"]
    result = Result(
        method=docs[0]["method"] if docs else "dec",
        robots=len(ids),
        seed=docs[0]["seed"] if docs else 0,
        scenario=scenario.name,
        tasks_total=len(task_ids),
        tasks_released=int(sum(1 for r in t.release if r < scenario.horizon)),
        tasks_done=int(done.sum()),
        tasks_open=int((~done & ~expired).sum()),
        tasks_expired=int(expired.sum()),
        completion_rate=float(done.mean()) if task_ids else 1.0,
        total_distance_km=float(sum(d["total_distance_km"] for d in docs)),
        decisions=int(sum(d["decisions"] for d in docs)),
        decision_time_ms_median=float(np.median(dms)) if dms else 0.0,
        compute_time_s_per_robot=float(np.mean([d["compute_time_s_total"] for d in docs]))
        if docs
        else 0.0,
        compute_time_s_total=float(sum(d["compute_time_s_total"] for d in docs)),
        conflicts=int(sum(d["conflicts"] for d in docs)),
        wall_time_s=wall_s,
        lead_time_min=docs[0]["lead_time_min"] if docs else 0.0,
        horizon_min=scenario.horizon,
        routes=routes,
        robot_ids=ids,
        stopped_min=None if end in ("complete", "horizon") else now,
        done_by=np.array(
            [index.get(delivered[i][0], -1) if i in delivered else -1 for i in task_ids]
        ),
        done_time=np.array([delivered[i][1] if i in delivered else np.nan for i in task_ids]),
    )
    gaps = [g for v in vehicles for g in v["release_to_next_start_s"]]
    ack = samples["point_to_ack_ms"]

    def total(key: str) -> int:
        return int(sum(d["live"][key] for d in docs))

    confirmed_keys = ("item_reached", "gripper", "later_item", "progress", "after_silence")
    live = {
        "ended": end,
        "mission_min": now,
        "speedup": docs[0]["live"]["speedup"] if docs else 1.0,
        "vehicles": vehicles,
        "lost": [a for d in docs for a in d["live"]["lost"]],
        "returned": [a for d in docs for a in d["live"]["returned"]],
        "silences": [s for d in docs for s in d["live"]["silences"]],
        "silent_margin_min": docs[0]["live"]["silent_margin_min"] if docs else 0.0,
        "duplicates": [x for d in docs for x in d["live"]["duplicates"]],
        "rejected": [x for d in docs for x in d["live"]["rejected"]],
        "down": [x for d in docs for x in d["live"].get("down", [])],
        "confirmed": {k: sum(d["live"]["confirmed"][k] for d in docs) for k in confirmed_keys},
        "dropped": _sum_dicts([d["live"]["dropped"] for d in docs]),
        "yields": total("yields"),
        "lead_min": docs[0]["live"]["lead_min"] if docs else 0.0,
        "lead_decisions": total("lead_decisions"),
        "lead_races": total("lead_races"),
        "double_releases": total("double_releases"),
        "late_releases": sorted(t for d in docs for t in d["live"].get("late_releases", [])),
        "release_to_next_start_s": {
            "median": _pct(gaps, 50),
            "max": float(max(gaps)) if gaps else 0.0,
            "total": float(sum(gaps)),
            "count": len(gaps),
            "on_board": sum(1 for g in gaps if g == 0.0),
        },
        "point_to_ack_ms": {"median": _pct(ack, 50), "p95": _pct(ack, 95), "count": len(ack)},
        "errors": [x for d in docs for x in d["live"]["errors"]],
        "notes": sorted({n for d in docs for n in d["live"]["notes"]}),
        "warnings": [w for d in docs for w in d["live"].get("warnings", [])],
        "clock_rates": {k: v for d in docs for k, v in d["live"].get("clock_rates", {}).items()},
    }
    status = [
        "done" if dn else "expired" if e else "open" for dn, e in zip(done, expired, strict=True)
    ]
    frame = scenario.frame
    return LiveResult(
        result=result,
        live=live,
        tracks=tracks,
        task_xy=np.asarray(t.position, dtype=float).reshape(-1, 2),
        task_status=status,
        depot_km=tuple(map(float, frame.origin_km)),
    )


def _sum_dicts(dicts: list[dict]) -> dict:
    out: dict = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out
