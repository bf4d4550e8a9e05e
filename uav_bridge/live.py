"""``mrta run``: fly a swarm with one Dec-MRTA agent per vehicle, to the end of the mission.

The ground station's part is small on purpose: it announces tasks as they
become known (the scenario's, at their release time, and those found later in a
watched file or folder), starts one :class:`~uav_bridge.agent.Agent` per
vehicle, and keeps the books from what the agents share on the peer bus
(deliveries) and report (routes, timings, faults). It never decides for an
agent.

The mission ends when every task is done or expired and every vehicle still in
the mission is home (lost ones excepted), at the horizon, or on Ctrl-C
(vehicles in the air are sent home, RTL); the summary has the keys of
``mrta simulate --json`` plus a ``live`` section (lost vehicles, refused
uploads, decision-point -> upload-ACK latency, how deliveries were confirmed,
decisions taken at the lead point and the mission seconds from a release to the
mission to the next task started).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from allocator.matching import load_solver
from mission.domain import Scenario
from uav_bridge.agent import Agent, AgentConfig, MissionClock
from uav_bridge.battery import RangeModel
from uav_bridge.journal import Journal
from uav_bridge.journal_bus import BusRecorder
from uav_bridge.live_result import LiveResult, live_result
from uav_bridge.peers import InProcessBus, PeerBus, PeerView
from uav_bridge.preflight import ClockWatch, depot_warnings
from uav_bridge.resume import ResumePlan, resume_books
from uav_bridge.silent import SILENT_MARGIN_MIN
from uav_bridge.task_feed import TaskFeed
from uav_bridge.web_state import LiveSource

__all__ = ["LiveOptions", "LiveResult", "TaskFeed", "run_live"]



@dataclass(frozen=True)
class LiveOptions:
    """Settings of a live run (see ``mrta run --help``).

    Parameters
    ----------
    speedup : float
        Mission minutes run this many times faster than the wall clock (1 for
        real vehicles; the stub's or SITL's speedup otherwise).
    reserve_km : float
        Range never planned with (:class:`~uav_bridge.battery.RangeModel`).
    peer_latency_s : float
        Wall-clock delay of the peer bus (0: instant).
    watch : path or None
        A task file or folder re-read while running; new tasks enter the next decisions.
    timeout_s : float or None
        Give up (vehicles sent home) after this many wall seconds.
    progress : callable or None
        ``progress(snapshot_dict)`` about every `progress_s` wall seconds.
    lead_min : float
        Mission minutes before reaching its task at which an agent decides and
        uploads its next one (0: at the release item).
    battery_swap : {"command", "wait", "confirm"}
        How a landed vehicle's battery comes back (:mod:`uav_bridge.turnaround`).
    swap_confirmed : callable, optional
        ``swap_confirmed(vehicle_id)`` for ``"confirm"`` (the operator's word).
    journal : Journal, optional
        Where every event of the run is recorded (:mod:`uav_bridge.journal`);
        the caller opens and closes it.
    task_source : str, optional
        The task file, named in the journal's ``task_accepted`` events.
    resume : ResumePlan, optional
        Go on from a journal (:mod:`uav_bridge.resume`): its clock, books and
        flights; `scenario` is then the plan's.
    silent_margin_min : float
        Mission minutes a silent vehicle keeps its task after its expected
        arrival there (:mod:`uav_bridge.silent`).
    warn : callable, optional
        ``warn(line)`` at once for each warning (:mod:`uav_bridge.preflight`: a
        far depot, a vehicle clock that does not match `speedup`); they are in
        the result's ``live["warnings"]`` too.
    on_state : callable, optional
        ``on_state(source)`` once, before the agents start: ``source()`` is the
        run's live state at any moment, from any thread
        (:class:`~uav_bridge.web_state.LiveSource`; the live map of ``--web``).
    """

    speedup: float = 1.0
    reserve_km: float = 14.0
    method: str = "dec"
    seed: int = 0
    peer_latency_s: float = 0.0
    peer_timeout_s: float = 5.0
    watch: str | os.PathLike | None = None
    timeout_s: float | None = None
    progress: Callable[[dict], None] | None = None
    progress_s: float = 1.0
    confirm_by_progress: bool = True
    lead_min: float = 0.0
    battery_swap: str = "command"
    swap_confirmed: Callable[[int], bool] | None = None
    journal: Journal | None = None
    task_source: str | None = None
    resume: ResumePlan | None = None
    #: ``before_end(result)``: the caller adds to the result before it is journalled
    before_end: Callable[[LiveResult], None] | None = None
    silent_margin_min: float = SILENT_MARGIN_MIN
    warn: Callable[[str], None] | None = None
    on_state: Callable[[LiveSource], None] | None = None
    #: ``time.monotonic()`` at mission minute 0 (None: now), so that agents in
    #: separate processes (``mrta agent``) share one mission clock
    clock_start: float | None = None
    #: take tasks announced by peers on the bus too (``mrta agent`` with no task
    #: file); the run then lasts until the horizon, as with `watch`
    tasks_from_peers: bool = False
    #: ``before_start(agents)``: called once the agents exist, before any decides
    #: (``mrta agent`` restores what its previous process did)
    before_start: Callable[[list], None] | None = None


def run_live(
    vehicles: Sequence,
    scenario: Scenario,
    options: LiveOptions | None = None,
    *,
    bus: PeerBus | None = None,
    stop_event: threading.Event | None = None,
) -> LiveResult:
    """Fly `scenario` with `vehicles` (connected :class:`~uav_bridge.Vehicle` handles).

    Parameters
    ----------
    vehicles : sequence of Vehicle
        One agent is started for each.
    scenario : Scenario
        Tasks (km in ``scenario.frame``, whose origin is the depot), fleet
        (speed, range, payload, turnaround), horizon and Eq. (1) parameters.
    options : LiveOptions
    bus : PeerBus, optional
        The peer carrier (default an :class:`InProcessBus` with the options' latency).
    stop_event : threading.Event, optional
        Set it (or press Ctrl-C) to end the run: vehicles are sent home.

    Returns
    -------
    LiveResult
    """
    opts = options or LiveOptions()
    if not vehicles:
        raise ValueError("no vehicles to fly")
    if scenario.frame is None:
        raise ValueError("the scenario has no geographic frame (give a depot)")
    feed = TaskFeed(scenario, opts.watch, source=opts.task_source)
    fleet = scenario.fleet
    bus = bus or InProcessBus(latency_s=opts.peer_latency_s, seed=opts.seed)
    ground = PeerView(0, peer_timeout_s=math.inf)
    bus.subscribe(ground.receive, heard=ground.heard)
    plan = opts.resume
    # Before the clock starts: the agents' methods would import the solver (0.7 s,
    # 2 mission minutes at the demo's speedup) with their vehicles waiting.
    load_solver()
    if plan is None:
        clock = MissionClock(opts.speedup, opts.clock_start)
    else:  # mission time went on while the ground station was away
        clock = MissionClock(opts.speedup, time.monotonic() - plan.start_min * 60 / opts.speedup)
    journal = opts.journal
    # feed.notices only grows: those before this index are in the journal
    accepted = 0 if plan is None else len(feed.notices)
    where: dict[int, tuple[float, float]] = {n.id: (n.x_km, n.y_km) for n in feed.notices}
    if journal is not None and plan is not None:
        journal.record(
            "run_resumed",
            mission_min=plan.start_min,
            start_min=plan.start_min,
            notes=plan.notes,
            delivered=len(plan.delivered),
            adopted={str(v): a.task for v, a in plan.adoptions.items()},
        )
        bus.subscribe(BusRecorder(journal, clock.now_min, lambda tid: where.get(tid)).receive)
    elif journal is not None:
        journal.record(
            "run_started",
            mission_min=0.0,
            speedup=opts.speedup,
            depot=[scenario.frame.lat, scenario.frame.lon],
            depot_km=list(map(float, feed.frame.origin_km)),
            params=dataclasses.asdict(scenario.params),
            horizon_min=scenario.horizon,
            method=opts.method,
            lead_min=opts.lead_min,
            fleet={
                "speed_km_min": fleet.speed,
                "range_km": fleet.full_range,
                "capacity": fleet.capacity,
            },
            vehicles=[getattr(v, "sysid", None) for v in vehicles],
            scenario=scenario.name,
        )
        bus.subscribe(BusRecorder(journal, clock.now_min, lambda tid: where.get(tid)).receive)

    def accept(now: float) -> None:
        # Written before the agents hear of a task, so a journal never lacks a task flown.
        nonlocal accepted
        if journal is None:
            return
        for n in feed.notices[accepted:]:
            accepted += 1
            where[n.id] = (n.x_km, n.y_km)
            lat, lon = scenario.frame.to_wgs84(n.x_km, n.y_km)
            src, index = feed.sources.get(n.id, (None, None))
            journal.record(
                "task_accepted",
                mission_min=now,
                task=n.id,
                lat=float(lat),
                lon=float(lon),
                x_km=n.x_km,
                y_km=n.y_km,
                deadline_min=n.deadline_min,
                release_min=n.release_min,
                source=src,
                index=index,
            )

    cfg = AgentConfig(
        speed_km_min=fleet.speed,
        capacity=fleet.capacity,
        params=scenario.params,
        horizon_min=scenario.horizon,
        turnaround_min=fleet.turnaround,
        method=opts.method,
        peer_timeout_s=opts.peer_timeout_s,
        confirm_by_progress=opts.confirm_by_progress,
        seed=opts.seed,
        lead_min=opts.lead_min,
        battery_swap=opts.battery_swap,
        swap_confirmed=opts.swap_confirmed,
        journal=opts.journal,
        silent_margin_min=opts.silent_margin_min,
    )
    model = RangeModel(full_range_km=fleet.full_range, reserve_km=opts.reserve_km)
    agents = []
    for v in vehicles:
        v.range_model = model
        agents.append(Agent(v, bus, scenario.frame, clock, cfg))
    if plan is not None:
        resume_books(plan, agents, bus, feed, fleet.capacity)
    web = None
    if opts.on_state is not None:
        web = LiveSource(agents, feed.notices, ground, scenario.frame, scenario.horizon,
                         clock.now_min)  # fmt: skip
        opts.on_state(web)
    # A peer's process gone (a network carrier): its claims are held as a silent
    # vehicle's, in the books too; said in the summary.
    bus.on_peer_lost(lambda agent: _peer_gone(agent, ground, feed, clock, opts))
    if opts.before_start is not None:
        opts.before_start(agents)
    t0 = time.perf_counter()
    announced: set[int] = set()
    ended = "complete"
    stop_event = stop_event or threading.Event()

    def announce(now: float) -> None:
        accept(now)
        due = [n for n in feed.notices if n.id not in announced and n.release_min <= now]
        if due:
            announced.update(n.id for n in due)
            bus.publish(due)

    warnings: list[str] = []

    def warn(lines: list[str]) -> None:
        warnings.extend(lines)
        for line in lines if opts.warn is not None else ():
            opts.warn(line)

    warn(depot_warnings(vehicles, scenario.frame, fleet.full_range))
    clocks = ClockWatch(vehicles, opts.speedup)
    announce(clock.now_min())
    for a in agents:
        a.start()
    next_progress = 0.0
    scanned = {a.id: 0 for a in agents}
    try:
        while True:
            if stop_event.wait(0.05):
                ended = "stopped"
                break
            now = clock.now_min()
            if not clocks.done:
                warn(clocks.poll())
            feed.poll(now)
            if opts.tasks_from_peers:
                feed.adopt(ground.notices().values())
            announce(now)
            status = _task_status(feed.notices, ground, now, scenario.horizon)
            if opts.progress is not None and time.perf_counter() >= next_progress:
                opts.progress(_progress(agents, status, now, scanned))
                next_progress = time.perf_counter() + opts.progress_s
            unresolved = sum(1 for s in status.values() if s == "open")
            in_mission = [a for a in agents if a.state not in ("lost",)]
            everyone_home = all(
                a.home or (a.state == "retired" and _grounded(a)) for a in in_mission
            )
            if now >= scenario.horizon and everyone_home:
                ended = "horizon"
                break
            if everyone_home and all(a.state == "retired" for a in agents):
                ended = "no vehicles"  # every vehicle refused its missions: nobody to fly
                break
            if (
                unresolved == 0
                and everyone_home
                and ((opts.watch is None and not opts.tasks_from_peers) or now >= scenario.horizon)
            ):
                break
            if opts.timeout_s is not None and time.perf_counter() - t0 > opts.timeout_s:
                ended = "timeout"
                break
    except KeyboardInterrupt:
        ended = "interrupted"
    if opts.progress is not None:  # the last news (a vehicle back just before the end)
        with contextlib.suppress(Exception):
            last = clock.now_min()
            status = _task_status(feed.notices, ground, last, scenario.horizon)
            opts.progress(_progress(agents, status, last, scanned))
    send_home = ended in ("interrupted", "stopped", "timeout")
    for a in agents:
        a.stop(send_home=send_home)
    now = clock.now_min()
    if web is not None:
        web.finish(ended, now)
    result = live_result(agents, feed, ground, scenario, opts, now, time.perf_counter() - t0, ended)
    result.live["warnings"] = warnings
    result.live["clock_rates"] = {str(k): v for k, v in clocks.rates.items()}
    if opts.before_end is not None:
        opts.before_end(result)
    if journal is not None:
        journal.record(
            "run_ended",
            mission_min=now,
            ended=ended,
            summary=result.to_dict(routes=True),
            tracks={str(k): v for k, v in result.tracks.items()},
            task_status=result.task_status,
            depot_km=list(result.depot_km),
        )
    return result


def _peer_gone(agent: int, ground: PeerView, feed: TaskFeed, clock, opts) -> None:
    ground.lose(agent, opts.silent_margin_min)
    s = ground.states.get(agent)
    if s is not None and s.hold_until_min is not None:  # one that finished is no news
        feed.notes.append(
            f"agent {agent}'s process left the swarm at {clock.now_min():.1f} min; its "
            f"claims {sorted(s.claims())} held until {s.hold_until_min:.1f} min"
        )


def _grounded(agent: Agent) -> bool:
    t = agent.telemetry
    return t is None or (t.landed_state == "on_ground" and not t.armed)


def _task_status(notices, ground: PeerView, now: float, horizon: float) -> dict[int, str]:
    delivered = ground.delivered_map()
    out = {}
    for n in notices:
        if n.id in delivered:
            out[n.id] = "done"
        elif min(n.deadline_min, horizon) < now or now >= horizon:
            out[n.id] = "expired"
        else:
            out[n.id] = "open"
    return out


#: Agent events shown as they happen in the live table (a vehicle lost or back).
_NEWS = ("lost (no heartbeat)", "link back", "handed back: no word", "released while silent")


def _progress(agents, status: dict[int, str], now: float, scanned: dict | None = None) -> dict:
    news = []
    if scanned is not None:
        for a in agents:
            events = list(a.events)
            news += [e.strip() for e in events[scanned[a.id] :] if any(k in e for k in _NEWS)]
            scanned[a.id] = len(events)
    counts = {k: sum(1 for s in status.values() if s == k) for k in ("done", "open", "expired")}
    rows = []
    for a in agents:
        t = a.telemetry
        rows.append(
            {
                "vehicle": a.id,
                "state": a.state,
                "battery": None if t is None or t.battery_fraction is None else t.battery_fraction,
                "range_km": None if t is None else t.remaining_range_km,
                "payload": a.payload,
                "task": a.task,
                "next_task": a.next_task,
                "delivered": len(a.delivered),
            }
        )
    return {"mission_min": now, "tasks": counts, "vehicles": rows, "news": news}


