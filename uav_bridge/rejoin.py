"""A restarted ``mrta agent`` takes over the flight its vehicle is on.

The agent's process died (kill -9, a crash, a reboot of the companion computer)
while its vehicle flew a mission; the vehicle flew on without it (an AUTO
mission needs no ground link) and may have released kits meanwhile. Its new
process knows, from its peers' catch-up (:meth:`~uav_bridge.zenoh_bus.ZenohBus.latest`),
its own last shared state: the tasks it claimed and those it delivered. Before
the agent decides anything, what the vehicle did is reconciled from its
``MISSION_CURRENT``, as ``mrta run --resume`` (:mod:`uav_bridge.resume`) and a
vehicle back from silence (:mod:`uav_bridge.silent`) are:

- the mission on board is read; each release item whose waypoint is at one of
  the tasks the last state claimed (within :data:`MATCH_M`) is that task's;
- a release the vehicle is past was made while no agent listened: booked once,
  at the time the last state expected the vehicle free there (no later than now),
  unless the last state already counted it. If a peer re-served the task
  meanwhile, the books keep the earlier kit and the later is a duplicate
  (:mod:`uav_bridge.duplicates`);
- a vehicle landed at the end of that mission made every release of it,
  whatever its index says (ArduCopter resets it at the disarm,
  :mod:`uav_bridge.mission_end`);
- all this only while the vehicle is in its mission mode (AUTO / MISSION, in
  the air or landed at the mission's end); diverted (GUIDED), in RTL or a
  failsafe its index says nothing of releases, and its tasks are open again;
- releases still ahead, while the vehicle flies the mission, stay with it: the
  agent adopts the flight with the claims' own stamps, so peers that held them
  see the same claims, not new ones (no double claim). A task a live peer has
  claimed since (its hold ran out) is not adopted; the vehicle is then brought
  home (RTL) and rejoins after a refill, as before.
"""

from __future__ import annotations

import math

from mission.geodesy import metres_between
from uav_bridge.mission_end import ran_to_its_end
from uav_bridge.mission_items import FIRST_NON_NAV_COMMAND
from uav_bridge.peers import ACTIVE, PeerState
from uav_bridge.resume import FLYING_A_MISSION, _mission_current

__all__ = ["MATCH_M", "releases_on_board", "take_over_flight"]

#: Metres between a release's waypoint and its task for the two to be matched.
MATCH_M = 30.0
#: Wall seconds to read the mission on board and its MISSION_CURRENT.
READ_TIMEOUT_S = 5.0


def releases_on_board(items, release_command: int, tasks: dict[int, tuple[float, float]]):
    """``{seq: task}``: each release item of `items` whose waypoint is at one of `tasks`.

    Parameters
    ----------
    items : sequence of MissionItem
        The mission as read from the vehicle.
    release_command : int
        The release item's MAV_CMD (the flight profile's).
    tasks : dict
        Task id -> (lat, lon): the candidates.
    """
    out: dict[int, int] = {}
    for seq, item in enumerate(items):
        if item.command != release_command or seq == 0:
            continue
        wp = items[seq - 1]
        if wp.command >= FIRST_NON_NAV_COMMAND or (wp.x, wp.y) == (0, 0):
            continue
        near = [
            (metres_between(lat, lon, wp.lat, wp.lon), tid) for tid, (lat, lon) in tasks.items()
        ]
        if near and (best := min(near))[0] <= MATCH_M:
            out[seq] = best[1]
    return out


def take_over_flight(agent, own: PeerState | None) -> None:
    """Reconcile `agent`'s vehicle with `own` (its previous process's last state).

    Called before the agent starts (``run_live``'s ``before_start``); every
    outcome is said in the agent's events.
    """
    if own is None:
        return
    claims = [t for t in (own.claim, own.next_claim) if t is not None]
    done = {t for t, _ in own.delivered}
    claims = [t for t in claims if t not in done]
    if not claims:
        return
    v = agent.vehicle
    mode = v.telemetry.mode
    if mode not in FLYING_A_MISSION:
        # Diverted (GUIDED: a take-over the kill cut short, its upload perhaps half
        # done on ArduPilot), in RTL or a failsafe: its index says nothing of releases.
        agent._log(f"rejoins: its vehicle in {mode}, not flying a mission; tasks {claims} open")
        return
    tasks = {}
    for tid in claims:
        n = agent._notice(tid)
        if n is not None:
            lat, lon = agent.frame.to_wgs84(n.x_km, n.y_km)
            tasks[tid] = (float(lat), float(lon))
    cur = _mission_current(v, READ_TIMEOUT_S)
    try:
        items = v.download_mission(timeout=READ_TIMEOUT_S)
    except Exception as exc:  # any failure to read it: nothing adopted, nothing booked
        agent._log(f"rejoins: its mission not read ({exc}); tasks {claims} not reconciled")
        return
    releases = releases_on_board(items, agent.cfg.profile.release.command, tasks)
    if cur is None or not releases:
        agent._log(
            f"rejoins: tasks {claims} not in the mission on board"
            if cur is not None
            else "rejoins: no MISSION_CURRENT; its earlier claims not reconciled"
        )
        return
    if ran_to_its_end(v, items):
        # ArduCopter's index starts over at the disarm after the landing
        # (uav_bridge.mission_end). Its previous process claimed these tasks and
        # uploads only to fly at once, so the mission was started.
        agent._log(f"rejoins: its vehicle landed at the end of its mission (MISSION_CURRENT {cur})")
        cur = len(items)
    now = agent.clock.now_min()
    at = min(own.free_min, now) if math.isfinite(own.free_min) else now
    ahead = []
    for seq, tid in sorted(releases.items()):
        if cur > seq:
            _book(agent, tid, at, seq, cur)
        else:
            ahead.append((seq, tid))
    t = v.telemetry
    flying = t.mode in FLYING_A_MISSION and t.airborne  # not landed meanwhile
    taken = {}
    for p in agent.view.snapshot()[0]:
        if p.status == ACTIVE:
            taken.update({k: p.agent for k in p.claims()})
    keep = [(s, tid) for s, tid in ahead if flying and tid not in taken]
    for _, tid in ahead:
        if all(k != tid for _, k in keep):
            why = f"claimed by vehicle {taken[tid]} since" if tid in taken else "landed"
            agent._log(f"rejoins: task {tid} still ahead on board, not adopted ({why})")
    # Kits on board: its last state's count after serving its claims, plus those still ahead.
    agent.payload = max(0, min(agent.cfg.capacity, own.payload + len(keep)))
    agent._flown = True
    if not keep:
        return
    report_filter = getattr(v, "filter", None)
    if report_filter is not None:  # its reports of that mission are believed from now
        report_filter.mission_count = len(items)
    task, nxt = keep[0][1], (keep[1][1] if len(keep) > 1 else None)
    stamps = own.claims()  # the same claims as before the restart, with the same keys
    agent.adopt_flight(
        items,
        dict(keep),
        task,
        nxt,
        agent._notice(task),
        stamps=(stamps[task][0], stamps[nxt][0] if nxt is not None else 0),
        source="its vehicle, after a restart",
    )


def _book(agent, tid: int, at: float, seq: int, cur: int) -> None:
    """A release made while no agent listened: in the books once, a stop where the task is."""
    from mission.metrics import Stop

    n = agent._notice(tid)
    t = agent.vehicle.telemetry
    agent.delivered.append((tid, at))
    agent.confirmations["after_silence"] = agent.confirmations.get("after_silence", 0) + 1
    agent.stops.append(
        Stop(
            task=tid,
            depart_min=at,
            arrive_min=at,
            x_km=float(n.x_km) if n is not None else math.nan,
            y_km=float(n.y_km) if n is not None else math.nan,
            km=0.0,
            range_left_km=float(t.remaining_range_km or 0.0),
            payload=agent.payload,
            delivered=True,
            conflict=False,
        )
    )
    agent._log(
        f"rejoins: task {tid} released while no agent listened (MISSION_CURRENT {cur} past "
        f"release item {seq}); booked at {at:.1f} min"
    )
