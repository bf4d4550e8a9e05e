"""What a live run returns: the simulator's result plus the live books, and its summary.

:func:`live_result` turns the agents' books, the ground station's peer view and the
task feed into one :class:`LiveResult` at the end of ``mrta run`` (and of
``mrta demo``); :meth:`LiveResult.summary` is the text it prints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.domain import Scenario
from mission.metrics import Result, Stop
from uav_bridge.agent import Agent
from uav_bridge.duplicates import duplicate_kits
from uav_bridge.naming import error_text
from uav_bridge.peers import PeerView
from uav_bridge.report_filter import DropCounts
from uav_bridge.task_feed import TaskFeed

__all__ = ["LiveResult", "live_result"]


@dataclass
class LiveResult:
    """The simulator's :class:`~mission.metrics.Result` plus what only a live run has."""

    result: Result
    live: dict[str, Any] = field(default_factory=dict)
    tracks: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    task_xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    task_status: list[str] = field(default_factory=list)
    task_ids: list[int] = field(default_factory=list)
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
        late = lv.get("late_releases", [])
        if late:
            lines.append(
                f"    kits released after the task's deadline (not counted as done): {len(late)} "
                f"(tasks {', '.join(map(str, late))})"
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


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


def _drops(agent: Agent) -> DropCounts:
    return getattr(agent.vehicle, "drops", None) or DropCounts()


def _last_insane(agent: Agent) -> str | None:
    why = getattr(agent.vehicle, "last_insane", None)
    return why if isinstance(why, str) else None


def _dropped(agents) -> dict[str, int]:
    total = DropCounts()
    for a in agents:
        total.add(_drops(a))
    return total.as_dict()


def live_result(agents, feed: TaskFeed, ground: PeerView, sc: Scenario, opts, now, wall, ended):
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
                # Which field of which message was last taken for impossible: a real
                # autopilot's never should be, and a count alone does not say what.
                "last_insane": _last_insane(a),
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
        # Kits that fell after their task's deadline (not done): task ids.
        "late_releases": sorted(tid for a in agents for tid, _ in a.late),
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
        task_ids=ids,
        depot_km=tuple(map(float, feed.frame.origin_km)),
    )
