"""The silent-vehicle policy: a vehicle gone quiet (no heartbeat) and back.

A vehicle whose heartbeat stops is *lost* to its agent, but it is not gone: it
goes on flying the mission on board (PX4 and ArduPilot fly AUTO missions
without a ground link unless a GCS failsafe is set), releases its kits and
lands at the depot. Handing its task to a peer at once would send a second kit
to the same victim. So:

- **Hold.** A vehicle lost while flying to its task keeps its claims (the task
  and the next one on board) until its *expected arrival* there, from its last
  position at the planning speed (plus the service time and the leg between
  them for the next one), plus a margin (``AgentConfig.silent_margin_min``,
  ``--silent-margin``, 5 mission minutes by default: about 3 km at 40 km/h, for
  wind and a slower leg than planned). Its agent publishes status ``lost`` with
  those claims and the time they hold until
  (:attr:`~uav_bridge.peers.PeerState.hold_until_min`); peers plan without the
  vehicle but do not take its held tasks. Only when a hold runs out is the task
  handed back, and re-served.
- A vehicle lost while a mission was being uploaded, or idle, holds nothing:
  what it flies is not known (a take-over diverts it first), so its task goes
  back at once.
- **Back.** When its heartbeat returns the agent waits for a fresh
  MISSION_CURRENT and *reconciles*: a held task whose release item the vehicle
  is now past (or whose mission it flew to its landing: ArduCopter's index
  starts over at the disarm, :mod:`uav_bridge.mission_end`) was delivered
  while it was silent. It is booked once, at its
  expected arrival (clamped to the silence; the time is an estimate, the
  vehicle's own report was lost), where the victim is. If the task was
  re-served meanwhile, the ground station's books keep the earlier kit and list
  the later one as a duplicate, with the vehicle that released it and where
  (:func:`uav_bridge.live.run_live`). A vehicle back in the air with its claim
  still held flies on; one whose hold ran out is sent home (RTL) and rejoins
  after a refill.

Every loss and return is logged at the time it happens (the agent's events and
the live table) and listed in the run's summary.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

from uav_bridge.mission_end import ran_to_its_end
from uav_bridge.peers import ACTIVE, LOST

__all__ = ["SILENT_MARGIN_MIN", "Hold", "SilentMixin", "holds_for"]

#: Mission minutes a silent vehicle's claim holds after its expected arrival.
SILENT_MARGIN_MIN = 5.0

#: Wall seconds to wait, once a vehicle is back, for a MISSION_CURRENT sent since.
FRESH_CURRENT_S = 3.0


@dataclass(frozen=True)
class Hold:
    """A silent vehicle's claim on `task`: expected there at `eta_min`, held until `until_min`."""

    task: int
    eta_min: float
    until_min: float


def holds_for(
    pos, now: float, targets, *, speed_km_min: float, service_min: float, margin_min: float
) -> list[Hold]:
    """The holds of a vehicle lost at `pos` (km) at mission minute `now`, flying to
    `targets` in order, each ``(task id, x_km, y_km)``.

    >>> [round(h.until_min, 1) for h in holds_for((0, 0), 10.0, [(1, 2.0, 0.0), (2, 2.0, 1.0)],
    ...     speed_km_min=1.0, service_min=0.5, margin_min=5.0)]
    [17.0, 18.5]
    """
    if not (math.isfinite(margin_min) and margin_min >= 0):
        raise ValueError(f"margin_min must be a number of minutes >= 0, got {margin_min}")
    if not speed_km_min > 0:
        raise ValueError(f"speed_km_min must be positive, got {speed_km_min}")
    out = []
    x, y, at = float(pos[0]), float(pos[1]), float(now)
    for k, (tid, tx, ty) in enumerate(targets):
        if k:
            at += service_min
        at += math.hypot(tx - x, ty - y) / speed_km_min
        out.append(Hold(int(tid), at, at + margin_min))
        x, y = tx, ty
    return out


class SilentMixin:
    """Lost, held, back and reconciled (a part of :class:`~uav_bridge.agent.Agent`)."""

    def _lose(self, now: float, *, flies_on: bool = True) -> None:
        """Lost: hold the tasks of the mission it may still be flying (`flies_on`
        False: a divert has stopped it, or it is on the ground), hand back the rest."""
        f = self.flight
        pos = self.telemetry.position_km(self.frame) if self.telemetry is not None else None
        self.silences.append([now, None])
        targets = []
        if flies_on and self.state == "to_task" and f is not None and pos is not None:
            for tid in (f.task, f.next_task):
                n = self._notice(tid)
                if n is not None and tid in (self.task, self.next_task):
                    targets.append((n.id, n.x_km, n.y_km))
        holds = holds_for(
            pos if pos is not None else (0.0, 0.0),
            now,
            targets,
            speed_km_min=self.cfg.speed_km_min,
            service_min=self.cfg.params.service_time,
            margin_min=self.cfg.silent_margin_min,
        )
        self.holds = {h.task: h for h in holds}
        self._expected = {h.task: h.eta_min for h in holds}  # kept when a hold runs out
        where = "" if pos is None else f" at ({pos[0]:.2f}, {pos[1]:.2f}) km"
        held = "".join(
            f"; holds task {h.task} until {h.until_min:.1f} min (expected there at "
            f"{h.eta_min:.1f} + {self.cfg.silent_margin_min:g})"
            for h in holds
        )
        back = [k for k in (self.task, self.next_task) if k is not None and k not in self.holds]
        self._log(
            f"lost (no heartbeat){where}"
            + held
            + (f"; task {back[0]} handed back" if back else "")
            + (f"; next task {back[1]} handed back" if len(back) > 1 else "")
        )
        self.state, self.status = "lost", LOST
        with self._pub_lock:
            if self.task not in self.holds:
                self.task, self.claim_stamp = None, 0
            if self.next_task not in self.holds:
                self.next_task, self.next_stamp = None, 0
            if not self.holds:
                self.flight = None
            self._publish()

    def _expire_holds(self, now: float) -> None:
        """Hand back every held task whose expected arrival plus margin has passed."""
        gone = [h for h in self.holds.values() if now > h.until_min]
        if not gone:
            return
        with self._pub_lock:
            for h in gone:
                del self.holds[h.task]
                self._log(
                    f"task {h.task} handed back: no word by {h.until_min:.1f} min "
                    f"(expected there at {h.eta_min:.1f})"
                )
                if self.task == h.task:
                    self.task, self.claim_stamp = None, 0
                if self.next_task == h.task:
                    self.next_task, self.next_stamp = None, 0
            self._publish()

    def _hold_until(self) -> float | None:
        return max((h.until_min for h in self.holds.values()), default=None)

    def _fresh_current(self) -> int | None:
        """MISSION_CURRENT sent after the link came back (None if none comes soon)."""
        tracker = getattr(self.vehicle, "tracker", None)
        if tracker is None:
            return self.vehicle.telemetry.mission_current
        since = tracker.current_reports
        end = time.monotonic() + FRESH_CURRENT_S
        while tracker.current_reports == since and time.monotonic() < end:
            if self._stop.wait(0.02):
                break
        if tracker.current_reports == since:
            return None
        return self.vehicle.telemetry.mission_current

    def _recover(self, t, now: float) -> None:
        lost_at = self.silences[-1][0] if self.silences else now
        if self.silences:
            self.silences[-1][1] = now
        self._log(f"link back after {now - lost_at:.1f} min of silence")
        f = self.flight
        held = set(self.holds)
        self._drain()
        self._inbox = [r for r in self._inbox if f is None or r[2] >= f.since]
        if f is not None and f.task is not None:
            self._reconcile(f, now, lost_at)
        self.status = ACTIVE
        self.holds = {}
        t = self.telemetry = self.vehicle.telemetry
        f = self.flight
        if f is not None and t.airborne:
            if f.next_task is not None and f.next_task not in held:
                # Its hold ran out: the mission on board still goes there, not its own.
                f.next_task, f.stale = None, True
                self.next_task, self.next_stamp = None, 0
            if f.task is not None and not f.confirmed and f.task in held and f.task == self.task:
                self.state = "to_task"
                self._log(f"flies on to task {self.task} (still its own)")
                self._publish()
                return
            if self.payload > 0:
                # A decision point, as at a release; a mission on board that still
                # goes to a task handed back is replaced (`yielded`).
                stale = f.stale or (f.task is not None and not f.confirmed)
                self.task = self.next_task = None
                self.state = "to_task"
                self._decide_and_fly(
                    t, now, airborne=True, trigger=time.perf_counter(), yielded=stale
                )
                return
        self.task = self.next_task = None
        self.flight = None
        if self._landed_at_depot(t):
            self.state = "idle"
            self._ground_since = now
            self._log("back at the depot")
        else:
            self.state = "returning"
            self._log("sent home (RTL) to rejoin after a refill")
            with contextlib.suppress(Exception):
                self.vehicle.return_to_launch()
        self._next_free = (self.depot.copy(), now, 0.0, self.payload)
        self._publish()

    def _reconcile(self, f, now: float, lost_at: float) -> None:
        """Book the releases the vehicle made while silent, from MISSION_CURRENT now."""
        cur = self._fresh_current()
        t = self.telemetry = self.vehicle.telemetry
        if cur is not None and ran_to_its_end(self.vehicle, f.mission.items):
            # ArduCopter's index starts over at the disarm after the landing
            # (uav_bridge.mission_end); the flight was under way when the link went.
            self._log(f"landed at the end of its mission while silent (MISSION_CURRENT {cur})")
            cur = len(f.mission.items)
        while f.task is not None and not f.confirmed and self.flight is f:
            tid = f.task
            if cur is None or cur <= f.release:
                if cur is None:
                    self._log(f"no MISSION_CURRENT since the link came back: task {tid} unknown")
                return
            n = self._notice(tid)
            at = min(max(self._expected.get(tid, now), lost_at), now)
            self._log(
                f"task {tid} released while silent (MISSION_CURRENT {cur} past release item "
                f"{f.release}); booked at {at:.1f} min, its expected arrival"
            )
            where = None if n is None else (n.x_km, n.y_km)
            with self._pub_lock:
                if self.task != tid:  # its hold ran out: the claim is its own again to book
                    self.task = tid
                self._deliver(
                    t, at, "after_silence", time.perf_counter(), decide=False, where=where
                )
