"""The live map's state: one JSON-ready dict of the swarm at this instant.

:func:`build_state` makes it from plain inputs: the tasks known
(:class:`~uav_bridge.peers.TaskNotice`), the deliveries heard of, and one
:class:`VehicleView` per vehicle. Two sources fill those inputs:

- :class:`LiveSource`, inside ``mrta run`` / ``mrta demo``: the agents it flies
  (their telemetry, mission and books) and the ground station's peer view;
- :func:`state_from_view`, from a :class:`~uav_bridge.peers.PeerView` alone
  (what any listener on the peer bus knows, for a page of a swarm this process
  does not fly): positions are then the vehicles' next-free ones.

Victims are ``served``, ``open``, ``expiring`` (open, the deadline or the
horizon comes within `expiring_min` mission minutes) or ``lost`` (not served and
past its deadline or the horizon). Vehicles carry their agent's state; one whose
link is lost is ``lost`` (and flagged ``lost``). Headings are degrees clockwise
from north, from the vehicle's last move.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_items import FIRST_NON_NAV_COMMAND
from uav_bridge.peers import ACTIVE, LOST, PeerView, TaskNotice

__all__ = [
    "EXPIRING_MIN",
    "VICTIM_STATUSES",
    "LiveSource",
    "VehicleView",
    "build_state",
    "state_from_view",
    "vehicles_from_view",
    "victim_status",
]

#: An open victim whose deadline comes within this many mission minutes is ``expiring``.
EXPIRING_MIN = 10.0
VICTIM_STATUSES = ("served", "open", "expiring", "lost")
# A take-off's position is where the mission began (the depot), not where the vehicle goes.
_NAV_COMMANDS = frozenset(range(FIRST_NON_NAV_COMMAND)) - {mavlink.MAV_CMD_NAV_TAKEOFF}


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the map shows it (km in the depot-centred frame).

    Attributes
    ----------
    id : int
        MAVLink system id.
    status : str
        The agent's state (``idle``, ``to_task``, ``returning``, ``lost``, ...).
    x_km, y_km : float or None
        Where it is (None before its first real position).
    heading_deg : float or None
        Clockwise from north, from its last move; None before it moved.
    battery, range_km : float or None
        Battery fraction in [0, 1] and remaining range ``l^r``.
    payload : int or None
        Kits on board.
    task, next_task : int or None
        The victim it flies to, and the one after it in the same mission.
    delivered : int
        Kits it delivered.
    route_km : list of (x, y)
        What is left of its mission, from where it is.
    lat, lon : float or None
        Its WGS84 position when known as such (else from `x_km`, `y_km`).
    """

    id: int
    status: str
    x_km: float | None = None
    y_km: float | None = None
    heading_deg: float | None = None
    battery: float | None = None
    range_km: float | None = None
    payload: int | None = None
    task: int | None = None
    next_task: int | None = None
    delivered: int = 0
    route_km: list[tuple[float, float]] = field(default_factory=list)
    lat: float | None = None
    lon: float | None = None

    @property
    def lost(self) -> bool:
        return self.status == LOST


def victim_status(
    deadline_min: float,
    served: bool,
    now_min: float,
    horizon_min: float,
    expiring_min: float = EXPIRING_MIN,
) -> str:
    """``served``, ``lost``, ``expiring`` or ``open`` (see the module's docstring)."""
    if served:
        return "served"
    end = min(deadline_min, horizon_min)
    if now_min > end or now_min >= horizon_min:
        return "lost"
    return "expiring" if end - now_min <= expiring_min else "open"


def _lat_lon(frame, x: Sequence[float], y: Sequence[float]) -> list[tuple[float, float]]:
    if not len(x):
        return []
    lat, lon = frame.to_wgs84(list(x), list(y))
    return [(float(a), float(b)) for a, b in zip(lat.ravel(), lon.ravel(), strict=True)]


def _r(v: float | None, nd: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


def build_state(
    *,
    frame,
    mission_min: float,
    horizon_min: float,
    tasks: Sequence[TaskNotice],
    delivered: Mapping[int, tuple[int, float]],
    vehicles: Sequence[VehicleView],
    expiring_min: float = EXPIRING_MIN,
    ended: str | None = None,
    source: str = "run",
    tiles: str | None = None,
    cache: dict[int, dict] | None = None,
) -> dict[str, Any]:
    """The page's state, as ``/api/state`` serves it.

    Parameters
    ----------
    frame : mission.geodesy.LocalFrame
        The depot-centred frame (its origin is the depot).
    mission_min, horizon_min : float
        Mission minute now, and the mission's length.
    tasks : sequence of TaskNotice
        Victims known; those not released by `mission_min` are left out.
    delivered : mapping task id -> (vehicle, mission minute)
        Every delivery heard of.
    vehicles : sequence of VehicleView
    expiring_min : float
        See :func:`victim_status`.
    ended : str or None
        How the run ended (``LiveResult.live["ended"]``); None while it runs.
    source : str
        ``"run"`` (this process flies the swarm) or ``"peers"`` (a peer view).
    tiles : str or None
        A ``{z}/{x}/{y}`` tile URL template for the page's background.
    cache : dict, optional
        Each victim's fixed part (position, deadline) by task id, kept across
        calls by the caller (filled here): a task's WGS84 position is computed once.

    Returns
    -------
    dict
        ``mission_min``, ``horizon_min``, ``ended``, ``source``, ``depot``,
        ``vehicles``, ``victims``, ``deliveries`` (by time), ``counts`` (victims
        per status, vehicles lost) and ``map`` (``tiles``, ``expiring_min``).
    """
    known = [t for t in tasks if t.release_min <= mission_min]
    cache = {} if cache is None else cache
    fresh = [t for t in known if t.id not in cache]
    for t, (lat, lon) in zip(
        fresh, _lat_lon(frame, [t.x_km for t in fresh], [t.y_km for t in fresh]), strict=True
    ):
        cache[t.id] = {
            "id": t.id,
            "x_km": _r(t.x_km),
            "y_km": _r(t.y_km),
            "lat": round(lat, 7),
            "lon": round(lon, 7),
            "deadline_min": _r(t.deadline_min, 2),
            "release_min": _r(t.release_min, 2),
        }
    victims = []
    for t in known:
        got = delivered.get(t.id)
        victims.append(
            {
                **cache[t.id],
                "status": victim_status(
                    t.deadline_min, got is not None, mission_min, horizon_min, expiring_min
                ),
                "served_by": None if got is None else got[0],
                "served_min": None if got is None else _r(got[1], 2),
            }
        )
    missing = [v for v in vehicles if v.lat is None and v.x_km is not None and v.y_km is not None]
    p_ll = dict(
        zip(
            (v.id for v in missing),
            _lat_lon(frame, [v.x_km for v in missing], [v.y_km for v in missing]),
            strict=True,
        )
    )
    rows = []
    for v in sorted(vehicles, key=lambda v: v.id):
        lat, lon = p_ll.get(v.id, (v.lat, v.lon))
        rows.append(
            {
                "id": v.id,
                "status": v.status,
                "lost": v.lost,
                "x_km": _r(v.x_km),
                "y_km": _r(v.y_km),
                "lat": None if lat is None else round(lat, 7),
                "lon": None if lon is None else round(lon, 7),
                "heading_deg": _r(v.heading_deg, 1),
                "battery": _r(v.battery, 3),
                "range_km": _r(v.range_km, 2),
                "payload": v.payload,
                "task": v.task,
                "next_task": v.next_task,
                "delivered": v.delivered,
                # metres are enough for a line on a map
                "route_km": [[round(x, 3), round(y, 3)] for x, y in v.route_km],
            }
        )
    deliveries = sorted(
        ({"victim": tid, "vehicle": who, "min": _r(at, 2)} for tid, (who, at) in delivered.items()),
        key=lambda d: (d["min"], d["victim"]),
    )
    counts = {s: sum(1 for v in victims if v["status"] == s) for s in VICTIM_STATUSES}
    counts["vehicles_lost"] = sum(1 for v in vehicles if v.lost)
    dx, dy = frame.origin_km
    return {
        "mission_min": round(float(mission_min), 3),
        "horizon_min": float(horizon_min),
        "ended": ended,
        "source": source,
        "depot": {"lat": frame.lat, "lon": frame.lon, "x_km": float(dx), "y_km": float(dy)},
        "vehicles": rows,
        "victims": victims,
        "deliveries": deliveries,
        "counts": counts,
        "map": {"tiles": tiles, "expiring_min": expiring_min},
    }


# ----------------------------------------------------------------------- sources


def vehicles_from_view(view: PeerView, now: float | None = None) -> list[VehicleView]:
    """A :class:`VehicleView` per peer heard of, from what it shared alone.

    A peer shares where it will next be free, not where it is; that is its
    position here. One not heard of for the view's timeout is ``lost``.
    """
    now = time.monotonic() if now is None else now
    active, gone, tasks = view.snapshot()
    out = []
    for s in sorted([*active, *gone], key=lambda s: s.agent):
        silent = now - view.heard_at.get(s.agent, now) > view.peer_timeout_s
        status = LOST if silent else s.status
        route = [(tasks[k].x_km, tasks[k].y_km) for k in (s.claim, s.next_claim) if k in tasks]
        out.append(
            VehicleView(
                id=s.agent,
                status="active" if status == ACTIVE else status,
                x_km=s.x_km,
                y_km=s.y_km,
                range_km=s.range_km,
                payload=s.payload,
                task=s.claim,
                next_task=s.next_claim,
                delivered=len(s.delivered),
                route_km=route,
            )
        )
    return out


def state_from_view(
    view: PeerView,
    frame,
    mission_min: float,
    horizon_min: float,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`build_state` from a peer view alone (``source="peers"``)."""
    _, _, tasks = view.snapshot()
    return build_state(
        frame=frame,
        mission_min=mission_min,
        horizon_min=horizon_min,
        tasks=list(tasks.values()),
        delivered=view.delivered(),
        vehicles=vehicles_from_view(view),
        source="peers",
        **kwargs,
    )


def _heading(track: Sequence[tuple[float, float, float]]) -> float | None:
    if len(track) < 2:
        return None
    (_, x0, y0), (_, x1, y1) = track[-2], track[-1]
    return math.degrees(math.atan2(x1 - x0, y1 - y0)) % 360.0


class LiveSource:
    """The state of a run in progress: ``source()`` at any moment, from any thread.

    It only reads what the agents and the ground station's view hold (copies
    of lists, one short lock of the view), so a page never slows an agent.

    Parameters
    ----------
    agents : sequence of uav_bridge.agent.Agent
    notices : list of TaskNotice
        The run's task list (it grows while the run goes on).
    ground : PeerView
        The ground station's view of the peer bus (its deliveries).
    frame : LocalFrame
    horizon_min : float
    now_min : callable
        The mission clock.
    tiles : str, optional
        See :func:`build_state`.
    """

    def __init__(
        self,
        agents: Sequence,
        notices: list[TaskNotice],
        ground: PeerView,
        frame,
        horizon_min: float,
        now_min: Callable[[], float],
        *,
        tiles: str | None = None,
    ) -> None:
        self.agents, self.notices, self.ground = list(agents), notices, ground
        self.frame, self.horizon_min, self.now_min = frame, horizon_min, now_min
        self.tiles = tiles
        self.ended: str | None = None
        self._end_min: float | None = None
        self._routes: dict[int, tuple[object, list[tuple[float, float]]]] = {}
        self._victims: dict[int, dict] = {}

    def finish(self, ended: str, mission_min: float) -> None:
        """The run is over: the state keeps that minute and says how it ended."""
        self._end_min, self.ended = mission_min, ended

    def _mission_km(self, agent) -> list[tuple[int, float, float]]:
        flight = agent.flight
        mission = None if flight is None else flight.mission
        cached = self._routes.get(agent.id)
        if cached is not None and cached[0] is mission:
            return cached[1]
        pts: list[tuple[int, float, float]] = []
        if mission is not None:
            items = [
                it
                for it in mission.items
                if it.command in _NAV_COMMANDS and (it.x != 0 or it.y != 0)
            ]
            if items:
                x, y = self.frame.to_local([it.lat for it in items], [it.lon for it in items])
                pts = [
                    (it.seq, float(a), float(b))
                    for it, a, b in zip(items, x.ravel(), y.ravel(), strict=True)
                ]
        self._routes[agent.id] = (mission, pts)
        return pts

    def _vehicle(self, agent) -> VehicleView:
        t = agent.telemetry
        pos = None if t is None else t.position_km(self.frame)
        track = list(agent.track[-2:])
        current = None if t is None else t.mission_current
        route: list[tuple[float, float]] = []
        if agent.state not in ("idle", "lost", "retired", "starting"):
            ahead = [(x, y) for seq, x, y in self._mission_km(agent) if seq >= (current or 0)]
            for p in ([pos] if pos is not None and ahead else []) + ahead:
                if not route or p != route[-1]:  # a land after the last waypoint, say
                    route.append(p)
        return VehicleView(
            id=agent.id,
            status=agent.state,
            x_km=None if pos is None else pos[0],
            y_km=None if pos is None else pos[1],
            heading_deg=_heading(track),
            battery=None if t is None else t.battery_fraction,
            range_km=None if t is None else t.remaining_range_km,
            payload=agent.payload,
            task=agent.task,
            next_task=agent.next_task,
            delivered=len(agent.delivered),
            route_km=route,
            lat=None if pos is None else t.lat,
            lon=None if pos is None else t.lon,
        )

    def delivered(self) -> dict[int, tuple[int, float]]:
        """Every delivery: the ground's view, and the agents' own books (as the run's result)."""
        out = self.ground.delivered()
        for a in self.agents:
            for tid, at in list(a.delivered):
                if tid not in out or at < out[tid][1]:
                    out[tid] = (a.id, at)
        return out

    def __call__(self) -> dict[str, Any]:
        now = self.now_min() if self._end_min is None else self._end_min
        return build_state(
            frame=self.frame,
            mission_min=now,
            horizon_min=self.horizon_min,
            tasks=list(self.notices),
            delivered=self.delivered(),
            vehicles=[self._vehicle(a) for a in self.agents],
            ended=self.ended,
            tiles=self.tiles,
            cache=self._victims,
        )
