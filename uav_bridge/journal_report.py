"""``mrta report``: a run's summary, route map and per-task timeline, from its journal alone.

A finished run's journal ends with a ``run_ended`` event holding the summary
``mrta run --json`` printed; the report gives it back as it was. A crashed
run's journal has no such event: the report rebuilds the summary from the
events (tasks accepted, claims, deliveries, vehicles lost), says the run did
not end (``ended: "crashed"``) and at which event the journal stops, and draws
the deliveries it knows of instead of the tracks.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mission.metrics import Result, Stop
from uav_bridge.journal import Event, JournalContents

__all__ = ["TaskTimeline", "rebuild", "timeline"]


@dataclass
class TaskTimeline:
    """What happened to one task, in mission minutes."""

    task: int
    accepted_min: float | None = None
    deadline_min: float | None = None
    source: str | None = None
    claims: list[tuple[int, float | None]] = field(default_factory=list)  # (vehicle, minute)
    delivered_by: int | None = None
    delivered_min: float | None = None
    status: str = "open"

    def line(self) -> str:
        def m(v: float | None) -> str:
            return "?" if v is None else f"{v:.1f}"

        parts = [f"task {self.task:>5}: accepted {m(self.accepted_min)}"]
        parts += [f"claimed by {v} at {m(t)}" for v, t in self.claims]
        if self.delivered_by is not None:
            parts.append(f"delivered by {self.delivered_by} at {m(self.delivered_min)}")
        parts.append(f"{self.status} (deadline {m(self.deadline_min)})")
        return ", ".join(parts)


def timeline(contents: JournalContents) -> list[TaskTimeline]:
    """One :class:`TaskTimeline` per task accepted, in the order accepted."""
    out: dict[int, TaskTimeline] = {}
    last = _last_minute(contents)
    for e in contents.events:
        if e.task is None:
            continue
        t = out.get(e.task)
        if e.kind == "task_accepted":
            out.setdefault(
                e.task,
                TaskTimeline(
                    e.task,
                    e.mission_min,
                    e.data.get("deadline_min"),
                    _where(e.data),
                ),
            )
        elif t is None:
            continue
        elif e.kind == "claim":
            t.claims.append((int(e.vehicle or 0), e.mission_min))
        elif e.kind == "delivered" and t.delivered_by is None:
            t.delivered_by, t.delivered_min = e.vehicle, e.data.get("at", e.mission_min)
    ended = _ended(contents)
    for t in out.values():
        if t.delivered_by is not None:
            t.status = "done"
        elif t.deadline_min is not None and (ended or t.deadline_min < last):
            t.status = "expired"
    return list(out.values())


def _where(data: dict) -> str | None:
    src, index = data.get("source"), data.get("index")
    if src is None:
        return None
    return src if index is None else f"{src} (task {int(index) + 1} in the file)"


def _last_minute(contents: JournalContents) -> float:
    minutes = [e.mission_min for e in contents.events if e.mission_min is not None]
    return max(minutes, default=0.0)


def _ended(contents: JournalContents) -> Event | None:
    return next(contents.of_kind("run_ended"), None)


def rebuild(contents: JournalContents):
    """The run's :class:`~uav_bridge.live.LiveResult`, as `run` returned it or as far as known.

    Returns
    -------
    LiveResult
        Its ``live["ended"]`` is the run's own ending, or ``"crashed"`` when
        the journal has no end; ``live["journal"]`` names the last event read
        and any damage found.
    """
    from uav_bridge.live import LiveResult

    end = _ended(contents)
    info = {
        "path": str(contents.path),
        "events": len(contents.events),
        "last_event": contents.last_seq,
        "damage": contents.damage,
    }
    if end is not None:
        doc = dict(end.data["summary"])
        live = dict(doc.pop("live"))
        live["journal"] = info
        result = _result_from_dict(doc)
        tracks = {int(k): [tuple(p) for p in v] for k, v in end.data.get("tracks", {}).items()}
        xy, status = _tasks(contents)
        return LiveResult(
            result=result,
            live=live,
            tracks=tracks,
            task_xy=xy,
            task_status=list(end.data.get("task_status") or status),
            depot_km=tuple(end.data.get("depot_km") or (0.0, 0.0)),
        )
    return _rebuild_crashed(contents, info)


def _result_from_dict(doc: dict[str, Any]) -> Result:
    names = {f.name for f in fields(Result)} - {"routes", "done_by", "done_time"}
    kw = {k: v for k, v in doc.items() if k in names}
    routes = [[Stop(**s) for s in route] for route in doc.get("routes", [])]
    return Result(**kw, routes=routes)


def _tasks(contents: JournalContents) -> tuple[np.ndarray, list[str]]:
    lines = timeline(contents)
    xy = {
        e.task: (e.data.get("x_km"), e.data.get("y_km")) for e in contents.of_kind("task_accepted")
    }
    pts = [xy.get(t.task, (math.nan, math.nan)) for t in lines]
    arr = np.array([[math.nan if v is None else v for v in p] for p in pts], dtype=float)
    return arr.reshape(-1, 2), [t.status for t in lines]


def _rebuild_crashed(contents: JournalContents, info: dict):
    from uav_bridge.live import LiveResult

    start = next(contents.of_kind("run_started"), None)
    sd = {} if start is None else start.data
    lines = timeline(contents)
    by_status = defaultdict(int)
    for t in lines:
        by_status[t.status] += 1
    vehicles = [v for v in sd.get("vehicles", []) if v is not None]
    seen = {e.vehicle for e in contents.events if e.vehicle is not None}
    vehicles += sorted(v for v in seen if v not in vehicles)
    deliveries: dict[int, list[Event]] = defaultdict(list)
    for e in contents.of_kind("delivered"):
        deliveries[int(e.vehicle or 0)].append(e)
    lost, back = [], []
    for e in contents.of_kind("vehicle_lost", "vehicle_back"):
        (lost if e.kind == "vehicle_lost" else back).append(e.vehicle)
    routes = []
    for v in vehicles:
        route, prev = [], 0.0
        for e in deliveries.get(v, []):
            at = float(e.data.get("at") or e.mission_min or 0.0)
            x, y = e.data.get("x_km"), e.data.get("y_km")
            route.append(
                Stop(
                    e.task,
                    prev,
                    at,
                    math.nan if x is None else x,
                    math.nan if y is None else y,
                    0.0,
                    0.0,
                    0,
                    delivered=True,
                )
            )
            prev = at
        routes.append(route)
    n = len(lines)
    done = by_status["done"]
    last = _last_minute(contents)
    result = Result(
        method=str(sd.get("method", "?")),
        robots=len(vehicles),
        seed=0,
        scenario=str(sd.get("scenario", contents.path.name)),
        tasks_total=n,
        tasks_released=sum(
            1 for e in contents.of_kind("task_accepted") if (e.data.get("release_min") or 0) <= last
        ),
        tasks_done=done,
        tasks_open=by_status["open"],
        tasks_expired=by_status["expired"],
        completion_rate=done / n if n else 1.0,
        total_distance_km=0.0,
        decisions=0,
        decision_time_ms_median=0.0,
        compute_time_s_per_robot=0.0,
        compute_time_s_total=0.0,
        conflicts=0,
        wall_time_s=(contents.events[-1].wall - contents.events[0].wall) if contents.events else 0,
        lead_time_min=float(sd.get("lead_min") or 0.0),
        horizon_min=float(sd.get("horizon_min") or 0.0),
        routes=routes,
    )
    live = {
        "ended": "crashed",
        "mission_min": last,
        "speedup": sd.get("speedup"),
        "vehicles": [
            {"vehicle": v, "delivered": len(deliveries.get(v, [])), "state": "unknown"}
            for v in vehicles
        ],
        "lost": [v for v in lost if v not in back],
        "returned": back,
        "journal": info,
    }
    xy, status = _tasks(contents)
    return LiveResult(
        result=result,
        live=live,
        tracks={
            v: [(s.arrive_min, s.x_km, s.y_km) for s in r]
            for v, r in zip(vehicles, routes, strict=True)
        },
        task_xy=xy,
        task_status=status,
        depot_km=tuple(sd.get("depot_km") or (0.0, 0.0)),
    )
