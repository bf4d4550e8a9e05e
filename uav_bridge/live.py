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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.domain import Scenario
from mission.metrics import Result, Stop
from uav_bridge.agent import Agent, AgentConfig, MissionClock
from uav_bridge.battery import RangeModel
from uav_bridge.duplicates import duplicate_kits
from uav_bridge.journal import Journal
from uav_bridge.journal_bus import BusRecorder
from uav_bridge.naming import error_text
from uav_bridge.peers import RETIRED, InProcessBus, PeerBus, PeerState, PeerView, TaskNotice
from uav_bridge.preflight import ClockWatch, depot_warnings
from uav_bridge.report_filter import DropCounts
from uav_bridge.resume import ResumePlan
from uav_bridge.silent import SILENT_MARGIN_MIN
from uav_bridge.web_state import LiveSource

__all__ = ["LiveOptions", "LiveResult", "TaskFeed", "run_live"]

_TASK_SUFFIXES = (".geojson", ".json", ".csv")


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


@dataclass
class LiveResult:
    """The simulator's :class:`~mission.metrics.Result` plus what only a live run has."""

    result: Result
    live: dict[str, Any] = field(default_factory=dict)
    tracks: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    task_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    task_status: list[str] = field(default_factory=list)
    depot_km: tuple[float, float] = (0.0, 0.0)

    def to_dict(self, *, routes: bool = True) -> dict[str, Any]:
        out = self.result.to_dict(routes=routes)
        out["live"] = self.live
        return out

    def summary(self) -> str:
        lv = self.live
        lines = [self.result.summary(), "  live:"]
        lines.append(
            f"    ended: {lv['ended']} at {lv['mission_min']:.1f} mission min; "
            f"deliveries confirmed by MISSION_ITEM_REACHED of the release item "
            f"{lv['confirmed']['item_reached']}, by the vehicle's gripper report "
            f"{lv['confirmed']['gripper']}, by MISSION_ITEM_REACHED of a later item "
            f"{lv['confirmed']['later_item']}, by MISSION_CURRENT {lv['confirmed']['progress']}"
            + (
                f", by MISSION_CURRENT once back from silence {lv['confirmed']['after_silence']}"
                if lv["confirmed"]["after_silence"]
                else ""
            )
        )
        ack = lv["point_to_ack_ms"]
        lines.append(
            f"    decision point -> upload ACK: median {ack['median']:.1f} ms, "
            f"p95 {ack['p95']:.1f} ms over {ack['count']} uploads"
        )
        gaps = lv["release_to_next_start_s"]
        lines.append(
            f"    release -> mission to the next task started: median {gaps['median']:.1f}, "
            f"max {gaps['max']:.1f} mission s over {gaps['count']} "
            f"({gaps['on_board']} already on board); lead time {lv['lead_min']:g} min, "
            f"lead decisions {lv['lead_decisions']}"
        )
        if lv["lead_races"] or lv["double_releases"]:
            lines.append(
                f"    releases during the upload of the next mission: {lv['lead_races']}; "
                f"double releases: {lv['double_releases']}"
            )
        dropped = lv.get("dropped", {})
        if any(dropped.values()):
            reasons = ", ".join(f"{k} {v}" for k, v in dropped.items() if v)
            lines.append(f"    messages not believed (uav_bridge.report_filter): {reasons}")
        if lv["lost"]:
            spans = "; ".join(
                f"{s['vehicle']} at {s['lost_min']:.1f} min, "
                + ("not back" if s["back_min"] is None else f"back at {s['back_min']:.1f} min")
                for s in lv["silences"]
            )
            lines.append(f"    vehicles lost: {', '.join(map(str, lv['lost']))} ({spans})")
            returned = ", ".join(map(str, lv["returned"])) or "none"
            lines.append(f"    vehicles returned: {returned}")
        for d in lv["duplicates"]:
            lines.append(
                f"    duplicate kit: task {d['task']} by vehicle {d['vehicle']} at "
                f"{d['lat']:.6f},{d['lon']:.6f} ({d['min']:.1f} min); first delivered by "
                f"vehicle {d['first_vehicle']} at {d['first_min']:.1f} min"
            )
        lines += [f"    {w}" for w in lv.get("warnings", [])]
        for text in lv["rejected"]:
            lines.append(f"    upload refused: {text}")
        for text in lv.get("down", []):
            lines.append(f"    out of the mission: {text}")
        if lv["notes"]:
            lines += [f"    note: {n}" for n in lv["notes"][-10:]]
        return "\n".join(lines)


class TaskFeed:
    """The tasks of a run: the scenario's, plus new ones from a watched file or folder.

    A watched file is re-read when its modification time changes; a folder's
    ``.geojson``/``.json``/``.csv`` files are read when they appear or change.
    Tasks with an id already known are ignored; a task found at mission minute
    ``t`` is released at ``max(t, release_min)``. A file that does not parse
    (perhaps half written) is reported once and read again when it changes.
    """

    def __init__(
        self,
        scenario: Scenario,
        watch: str | os.PathLike | None = None,
        *,
        source: str | None = None,
    ) -> None:
        if scenario.frame is None:
            raise ValueError("the scenario has no geographic frame (a depot in WGS84)")
        self.frame = scenario.frame
        t = scenario.tasks
        self.notices: list[TaskNotice] = [
            TaskNotice(int(i), float(x), float(y), float(d), float(r))
            for i, (x, y), d, r in zip(t.ids, t.position, t.deadline, t.release, strict=True)
        ]
        self.ids = {n.id for n in self.notices}
        #: task id -> (file it came from, its 0-based place among that file's tasks)
        self.sources: dict[int, tuple[str, int]] = {
            n.id: (source or scenario.name, k) for k, n in enumerate(self.notices)
        }
        self.watch = Path(watch) if watch is not None else None
        if self.watch is not None and not self.watch.exists():
            raise FileNotFoundError(f"{self.watch}: no such file or folder to watch")
        self._mtimes: dict[Path, float] = {}
        self.notes: list[str] = []
        if self.watch is not None:
            self.poll(0.0, initial=True)

    def _files(self) -> list[Path]:
        w = self.watch
        if w is None:
            return []
        if w.is_dir():
            return sorted(p for p in w.iterdir() if p.suffix.lower() in _TASK_SUFFIXES)
        return [w] if w.exists() else []

    def poll(self, now_min: float, *, initial: bool = False) -> list[TaskNotice]:
        """New tasks since the last poll (also appended to :attr:`notices`)."""
        from mission.geoinput import load_tasks

        new: list[TaskNotice] = []
        for path in self._files():
            try:
                mtime = path.stat().st_mtime
            except OSError:
                continue
            if self._mtimes.get(path) == mtime:
                continue
            self._mtimes[path] = mtime
            try:
                sc = load_tasks(path, depot_latlon=(self.frame.lat, self.frame.lon))
            except (ValueError, OSError) as exc:
                self.notes.append(f"task file not read: {exc}")
                continue
            lat, lon = sc.frame.to_wgs84(sc.tasks.position[:, 0], sc.tasks.position[:, 1])
            x, y = self.frame.to_local(lat, lon)
            before = len(new)
            for k, tid in enumerate(sc.tasks.ids.tolist()):
                if tid in self.ids:
                    continue
                release = (
                    float(sc.tasks.release[k])
                    if initial
                    else max(now_min, float(sc.tasks.release[k]))
                )
                n = TaskNotice(
                    int(tid), float(x[k]), float(y[k]), float(sc.tasks.deadline[k]), release
                )
                self.ids.add(n.id)
                self.sources[n.id] = (str(path), k)
                new.append(n)
            if len(new) > before and not initial:
                self.notes.append(
                    f"{len(new) - before} new task(s) from {path.name} at {now_min:.1f} min"
                )
        self.notices += new
        return new

    def adopt(self, notices) -> None:
        """Tasks heard of from peers (announced by another ground station or agent)."""
        for n in notices:
            if n.id not in self.ids:
                self.ids.add(n.id)
                self.sources[n.id] = ("peers", len(self.notices))
                self.notices.append(n)


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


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
    bus.subscribe(ground.receive)
    plan = opts.resume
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
        _resume_books(plan, agents, bus, feed, fleet.capacity)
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
                feed.adopt(ground.snapshot()[2].values())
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
    result = _result(agents, feed, ground, scenario, opts, now, time.perf_counter() - t0, ended)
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


def _resume_books(plan: ResumePlan, agents, bus: PeerBus, feed: TaskFeed, capacity: int) -> None:
    """Each agent's deliveries, kits and adopted flight from the journal, published
    before any agent starts deciding, so no peer takes a task already held."""
    notices = {n.id: n for n in feed.notices}
    here = {a.id for a in agents}
    for a in agents:
        b = plan.books.get(a.id)
        if b is None:
            continue
        a.delivered = list(b.delivered)
        a.payload = max(0, capacity - b.kits_since_swap)
        ad = plan.adoptions.get(a.id)
        if ad is not None:
            a.adopt_flight(ad.items, ad.releases, ad.task, ad.next_task, notices.get(ad.task))
    x, y = feed.frame.origin_km
    for b in plan.books.values():
        if b.vehicle not in here and b.delivered:
            # A vehicle of the journal not flying now: its deliveries stay counted.
            bus.publish(
                PeerState(b.vehicle, 1, RETIRED, x, y, plan.start_min, 0.0, 0,
                          delivered=tuple(b.delivered))
            )  # fmt: skip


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
    delivered = ground.delivered()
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


def _drops(agent: Agent) -> DropCounts:
    return getattr(agent.vehicle, "drops", None) or DropCounts()


def _dropped(agents) -> dict[str, int]:
    total = DropCounts()
    for a in agents:
        total.add(_drops(a))
    return total.as_dict()


def _result(agents, feed: TaskFeed, ground: PeerView, sc: Scenario, opts, now, wall, ended):
    delivered = ground.delivered()
    for a in agents:  # the agents' own books too, in case the last beat was missed
        for tid, at in a.delivered:
            if tid not in delivered or at < delivered[tid][1]:
                delivered[tid] = (a.id, at)
    notices = feed.notices
    n = len(notices)
    ids = [t.id for t in notices]
    done = np.array([i in delivered for i in ids], dtype=bool)
    deadline = np.array([t.deadline_min for t in notices])
    # As in the simulator at the horizon; a run cut short leaves tasks whose
    # deadline has not passed yet open.
    cut = sc.horizon if ended in ("complete", "horizon") else min(now, sc.horizon)
    expired = ~done & (deadline < cut)
    decision_ms = [ms for a in agents for ms in a.decision_ms]
    ack = [ms for a in agents for ms in a.point_to_ack_ms]
    gaps = [g for a in agents for g in a.release_gaps_s]
    index = {a.id: k for k, a in enumerate(agents)}
    duplicates, stops = duplicate_kits(agents, delivered, feed.frame)
    routes: list[list[Stop]] = []
    for a in agents:
        route = stops[a.id]
        if a.state != "lost" and a.telemetry is not None:
            pos = a.telemetry.position_km(a.frame)
            if pos is not None and (
                not route or route[-1].task is not None or a.km > a._km_at_stop
            ):
                route.append(
                    Stop(
                        None,
                        a._min_at_stop,
                        now,
                        pos[0],
                        pos[1],
                        a.km - a._km_at_stop,
                        float(a.telemetry.remaining_range_km or 0.0),
                        a.payload,
                    )
                )
        routes.append(route)
    result = Result(
        method=opts.method,
        robots=len(agents),
        seed=opts.seed,
        scenario=sc.name,
        tasks_total=n,
        tasks_released=sum(1 for t in notices if t.release_min < sc.horizon),
        tasks_done=int(done.sum()),
        tasks_open=int((~done & ~expired).sum()),
        tasks_expired=int(expired.sum()),
        completion_rate=float(done.mean()) if n else 1.0,
        total_distance_km=float(sum(a.km for a in agents)),
        decisions=len(decision_ms),
        decision_time_ms_median=float(np.median(decision_ms)) if decision_ms else 0.0,
        compute_time_s_per_robot=float(np.mean([sum(a.decision_ms) / 1e3 for a in agents])),
        compute_time_s_total=float(sum(decision_ms) / 1e3),
        conflicts=int(sum(a.conflicts for a in agents)) + len(duplicates),
        wall_time_s=wall,
        latency_min=opts.peer_latency_s * opts.speedup / 60.0,
        lead_time_min=opts.lead_min,  # what the agents flew (the live table's lead time)
        horizon_min=sc.horizon,
        routes=routes,
        robot_ids=[a.id for a in agents],
        stopped_min=None if ended in ("complete", "horizon") else now,
        done_by=np.array([index.get(delivered[i][0], -1) if i in delivered else -1 for i in ids]),
        done_time=np.array([delivered[i][1] if i in delivered else np.nan for i in ids]),
    )
    status = [
        "done" if d else "expired" if e else "open" for d, e in zip(done, expired, strict=True)
    ]
    live = {
        "ended": ended,
        "mission_min": now,
        "speedup": opts.speedup,
        "vehicles": [
            {
                "vehicle": a.id,
                "state": a.state,
                "delivered": len(a.delivered),
                "km": a.km,
                "conflicts": a.conflicts,
                "yields": a.yields,
                "lead_decisions": a.lead_decisions,
                "release_to_next_start_s": list(a.release_gaps_s),
                "point_to_ack_ms_median": _percentile(a.point_to_ack_ms, 50),
                "point_to_ack_ms_p95": _percentile(a.point_to_ack_ms, 95),
                "uploads": len(a.point_to_ack_ms),
                "dropped": _drops(a).as_dict(),
                "events": a.events,
            }
            for a in agents
        ],
        "lost": [a.id for a in agents if a.silences],
        "returned": [a.id for a in agents if any(b is not None for _, b in a.silences)],
        "silences": [
            {"vehicle": a.id, "lost_min": lost, "back_min": back}
            for a in agents
            for lost, back in a.silences
        ],
        "silent_margin_min": opts.silent_margin_min,
        "duplicates": duplicates,
        "rejected": [r for a in agents for r in a.rejections],
        "down": [a.down for a in agents if getattr(a, "down", None)],
        "confirmed": {
            k: sum(a.confirmations[k] for a in agents)
            for k in ("item_reached", "gripper", "later_item", "progress", "after_silence")
        },
        "dropped": _dropped(agents),
        "yields": sum(a.yields for a in agents),
        "lead_min": opts.lead_min,
        "lead_decisions": sum(a.lead_decisions for a in agents),
        "lead_races": sum(a.lead_races for a in agents),
        "double_releases": sum(a.double_releases for a in agents),
        "release_to_next_start_s": {
            "median": _percentile(gaps, 50),
            "max": float(max(gaps)) if gaps else 0.0,
            "total": float(sum(gaps)),
            "count": len(gaps),
            "on_board": sum(1 for g in gaps if g == 0.0),
        },
        "point_to_ack_ms": {
            "median": _percentile(ack, 50),
            "p95": _percentile(ack, 95),
            "count": len(ack),
        },
        "errors": [
            f"vehicle {a.id}: {error_text(a.id, a.error)}" for a in agents if a.error is not None
        ],
        "notes": list(feed.notes),
    }
    return LiveResult(
        result=result,
        live=live,
        tracks={a.id: list(a.track) for a in agents},
        task_xy=np.array([[t.x_km, t.y_km] for t in notices]).reshape(-1, 2),
        task_status=status,
        depot_km=tuple(map(float, feed.frame.origin_km)),
    )
