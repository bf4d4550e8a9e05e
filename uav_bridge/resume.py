"""``mrta run --resume``: go on from a journal, after the ground station died mid-mission.

The vehicles flew on while nobody listened. What the journal promised and what
each vehicle did meanwhile are reconciled before any agent decides:

- every delivery in the journal stays delivered (a victim served before the
  crash is never served again), kept in the books of the vehicle that made it;
- a vehicle whose mission on board is one the journal saw go up to it (same
  item count, each release's waypoint at its task) and whose
  ``MISSION_CURRENT`` is past the release item of a task not yet counted
  delivered it while nobody listened: counted once, now;
- a vehicle that landed at the end of that mission (and was started) made every
  release of it, whatever its index says (ArduCopter resets it at the disarm,
  :mod:`uav_bridge.mission_end`);
- a task whose release is still ahead in that mission stays with its vehicle:
  its agent adopts the flight and claims the task before any agent decides;
- the mission clock goes on from the journal's last minute plus the wall time
  since (at the run's speedup), so deadlines keep their meaning;
- kits on board: the capacity less the releases since the vehicle's last
  battery swap.

See :mod:`uav_bridge.journal` for the events read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from allocator import IncentiveParams
from mission.domain import Fleet, Scenario, TaskSet
from mission.geodesy import LocalFrame, metres_between
from uav_bridge.journal import JournalContents, JournalError
from uav_bridge.mission_end import ran_to_its_end
from uav_bridge.mission_items import MissionItem, same_mission
from uav_bridge.peers import RETIRED, PeerState

#: Flight modes (pymavlink's names) in which a vehicle flies its mission on board.
FLYING_A_MISSION = ("AUTO", "MISSION")

__all__ = ["Adoption", "ResumePlan", "VehicleBooks", "plan_resume", "reconcile", "resume_books"]


@dataclass
class VehicleBooks:
    """What the journal says one vehicle did and holds."""

    vehicle: int
    delivered: list[tuple[int, float]] = field(default_factory=list)
    kits_since_swap: int = 0
    #: the last missions that went up, newest last (at most two: the one acknowledged
    #: and one whose upload the crash may have cut): {"task", "next_task", "items",
    #: "releases": {seq: task}, "mission", "started" once its upload was answered ok}
    missions: list[dict] = field(default_factory=list)


@dataclass
class Adoption:
    """A vehicle's flight that the resumed agent takes over as it is."""

    vehicle: int
    task: int
    next_task: int | None
    releases: dict[int, int]
    items: list  # the mission as downloaded from the vehicle


@dataclass
class ResumePlan:
    """Everything a resumed run starts from (:func:`plan_resume`)."""

    scenario: Scenario
    speedup: float
    start_min: float
    books: dict[int, VehicleBooks]
    delivered: dict[int, tuple[int, float]]  # task -> (vehicle, minute)
    notes: list[str] = field(default_factory=list)
    adoptions: dict[int, Adoption] = field(default_factory=dict)
    task_ll: dict[int, tuple[float, float]] = field(default_factory=dict)


def plan_resume(
    contents: JournalContents, fleet: Fleet, *, now_wall: float | None = None
) -> ResumePlan:
    """The tasks, clock and books of a journal, ready to fly on with.

    Raises
    ------
    JournalError
        The journal has no ``run_started`` (nothing to resume), or the run ended.
    """
    start = next(contents.of_kind("run_started"), None)
    if start is None:
        raise JournalError(
            f"{contents.path}: no run_started event: nothing to resume", contents.last_seq
        )
    ended = next(contents.of_kind("run_ended"), None)
    if ended is not None:
        raise JournalError(
            f"{contents.path}: the run ended ({ended.data.get('ended')}) at event {ended.seq}: "
            "nothing to resume (see 'mrta report')",
            contents.last_seq,
        )
    sd = start.data
    speedup = float(sd["speedup"])
    lat, lon = sd["depot"]
    frame = LocalFrame(float(lat), float(lon), tuple(sd.get("depot_km") or (0.0, 0.0)))
    tasks = {e.task: e for e in contents.of_kind("task_accepted")}
    ids = list(tasks)
    pos = [[tasks[i].data["x_km"], tasks[i].data["y_km"]] for i in ids]
    scenario = Scenario(
        TaskSet(
            np.array(pos, dtype=float).reshape(-1, 2),
            [tasks[i].data["deadline_min"] for i in ids],
            release=[tasks[i].data.get("release_min") or 0.0 for i in ids],
            ids=ids,
        ),
        list(frame.origin_km),
        fleet,
        horizon=float(sd["horizon_min"]),
        params=IncentiveParams(**sd.get("params", {})),
        name=str(sd.get("scenario") or contents.path.name),
        frame=frame,
    )
    books: dict[int, VehicleBooks] = {}

    def of(v: int) -> VehicleBooks:
        return books.setdefault(v, VehicleBooks(v))

    delivered: dict[int, tuple[int, float]] = {}
    for e in contents.events:
        if e.vehicle is None:
            continue
        b = of(e.vehicle)
        if e.kind == "delivered" and e.task not in delivered:
            at = float(e.data.get("at") or e.mission_min or 0.0)
            delivered[e.task] = (e.vehicle, at)
            b.delivered.append((e.task, at))
        elif e.kind == "release_confirmed":
            b.kits_since_swap += 1
        elif e.kind == "battery_swap":
            b.kits_since_swap = 0
        elif e.kind == "mission_uploading":
            m = {
                "task": e.task,
                "next_task": e.data.get("next_task"),
                "items": e.data.get("items"),
                "releases": {int(s): int(t) for s, t in e.data.get("releases", {}).items()},
                "mission": e.data.get("mission"),
            }
            b.missions = [*b.missions[-1:], m]
        elif e.kind == "mission_uploaded" and b.missions:
            if not e.data.get("ok"):
                b.missions.pop()  # refused: the vehicle kept the one before
            else:
                # ok comes once the take-over is done: the mission is flown (started)
                b.missions[-1]["started"] = True
    last = contents.events[-1]
    last_min = max((e.mission_min for e in contents.events if e.mission_min is not None), default=0)
    wall = time.time() if now_wall is None else now_wall
    start_min = float(last_min) + max(0.0, wall - last.wall) * speedup / 60.0
    notes = [
        f"resumed from {contents.path.name} (event {contents.last_seq}) at mission minute "
        f"{start_min:.1f}; {len(delivered)} of {len(ids)} tasks delivered before"
    ]
    if contents.damage:
        notes.append(f"journal damaged: {contents.damage}")
    task_ll = {i: (float(tasks[i].data["lat"]), float(tasks[i].data["lon"])) for i in ids}
    return ResumePlan(scenario, speedup, start_min, books, delivered, notes, task_ll=task_ll)


def reconcile(plan: ResumePlan, vehicles: Sequence, *, download_timeout: float = 5.0) -> None:
    """What each reconnected vehicle did while nobody listened, into `plan`.

    Reads each vehicle's ``MISSION_CURRENT`` and its mission; counts the
    releases it is past (once), and records the flights to adopt in
    :attr:`ResumePlan.adoptions`. A vehicle whose mission does not match the
    journal's last one for it is left to fly home, and said so.
    """
    minute = plan.start_min
    for v in vehicles:
        b = plan.books.get(int(v.sysid))
        if b is None or not b.missions:
            continue
        mode = v.telemetry.mode
        if mode not in FLYING_A_MISSION:
            # Diverted (GUIDED), landed, or in a failsafe: its mission position says
            # nothing about releases, and no flight is under way to adopt.
            plan.notes.append(f"vehicle {v.sysid}: in {mode}, not flying a mission; "
                              "its tasks not delivered are open again")  # fmt: skip
            continue
        cur = _mission_current(v, download_timeout)
        if cur is None:
            why = "no mission on board" if v.telemetry.mission_total == 0 else "no MISSION_CURRENT"
            plan.notes.append(f"vehicle {v.sysid}: {why}; its tasks are open again")
            continue
        try:
            items = v.download_mission(timeout=download_timeout)
        except Exception as exc:  # any failure to read it: the vehicle is not adopted
            plan.notes.append(f"vehicle {v.sysid}: mission not read ({exc}); not adopted")
            continue
        ap = getattr(v, "autopilot", "px4")
        m = next((m for m in reversed(b.missions) if _matches(m, items, plan.task_ll, ap)), None)
        if m is None:
            plan.notes.append(
                f"vehicle {v.sysid}: its mission ({len(items)} items) is none the journal saw "
                "go up to it: not adopted"
            )
            continue
        report_filter = getattr(v, "filter", None)
        if report_filter is not None:  # its reports of that mission are believed from now
            report_filter.mission_count = len(items)
        if m.get("started") and ran_to_its_end(v, items):
            # ArduCopter's index starts over at the disarm after the landing
            # (uav_bridge.mission_end): read as progress, a flown release looks ahead.
            plan.notes.append(
                f"vehicle {v.sysid}: landed at the end of its mission (MISSION_CURRENT {cur} "
                "after the disarm): every release of it made"
            )
            cur = len(items)
        ahead = []
        for seq, tid in sorted(m["releases"].items()):
            if tid in plan.delivered:
                continue
            if cur > seq:
                plan.delivered[tid] = (b.vehicle, minute)
                b.delivered.append((tid, minute))
                b.kits_since_swap += 1
                plan.notes.append(
                    f"vehicle {v.sysid}: past the release of task {tid} (item {seq}) while "
                    "no ground station listened: delivered"
                )
            else:
                ahead.append((seq, tid))
        if ahead:
            task = ahead[0][1]
            nxt = ahead[1][1] if len(ahead) > 1 else None
            plan.adoptions[b.vehicle] = Adoption(b.vehicle, task, nxt, dict(ahead), items)
            plan.notes.append(f"vehicle {v.sysid}: flies on to task {task} (flight adopted)")


def _matches(
    m: dict, items, task_ll: dict[int, tuple[float, float]], autopilot: str, tol_m: float = 30.0
) -> bool:
    """Is `items` (downloaded) the mission `m` of the journal? Item by item, as the
    autopilot keeps them, when the journal holds the items; else (an older journal)
    the same length and the waypoint before each release at that release's task."""
    if m.get("mission") is not None:
        try:
            # JSON keeps NaN (PX4's "unchanged" yaw, for one) as null.
            sent = [MissionItem(*(math.nan if v is None else v for v in f)) for f in m["mission"]]
            return same_mission(sent, items, autopilot=autopilot) is None
        except (TypeError, ValueError):
            return False  # a journal entry that does not make a mission: matches nothing
    if len(items) != m["items"]:
        return False
    for seq, tid in m["releases"].items():
        ll = task_ll.get(tid)
        if ll is None or not 0 < seq < len(items):
            return False
        wp = next((it for it in reversed(items[:seq]) if it.x or it.y), None)
        if wp is None or metres_between(*ll, wp.x / 1e7, wp.y / 1e7) > tol_m:
            return False
    return True


def _mission_current(v, timeout: float) -> int | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        cur = v.telemetry.mission_current
        if cur is not None:
            return int(cur)
        time.sleep(0.05)
    return None


def resume_books(plan: ResumePlan, agents, bus, feed, capacity: int) -> None:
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
