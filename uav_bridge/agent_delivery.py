"""An agent's books: the vehicle's reports of releases, deliveries, stops.

A task counts as delivered only when the vehicle reports its release item
reached: MISSION_ITEM_REACHED of the release item, or, when that one message is
lost on a lossy link, MISSION_ITEM_REACHED of a later item (items run in order)
or MISSION_CURRENT moving past the release item after it was seen at or before
it in the same mission (the count of each kind is kept); ArduPilot reports no
DO item reached, its gripper STATUSTEXT is used (:mod:`uav_bridge.delivery`).
Reports received before the new mission's upload was acknowledged belong to the
old mission and are ignored.
"""

from __future__ import annotations

import math
import queue
import time
from typing import TYPE_CHECKING

from mission.metrics import Stop
from uav_bridge.delivery import GRIPPER_RELEASED

if TYPE_CHECKING:
    from uav_bridge.agent_flight import _Flight

__all__ = ["DeliveryMixin"]


class DeliveryMixin:
    """Release reports in, deliveries booked (a part of :class:`~uav_bridge.agent.Agent`)."""

    def _on_reached(self, seq: int) -> None:
        # Reader thread: note the time the decision point arrived, wake the agent.
        self._reached.put(("reached", seq, time.perf_counter()))
        self._wake.set()

    def _on_text(self, text: str) -> None:
        if GRIPPER_RELEASED.match(text.strip()):
            self._reached.put(("text", text, time.perf_counter()))
            self._wake.set()

    def _minute_at(self, perf: float) -> float:
        """The mission minute of a ``time.perf_counter()`` reading in the past."""
        return self.clock.now_min() - (time.perf_counter() - perf) * self.clock.speedup / 60.0

    def _drain(self) -> None:
        while True:
            try:
                self._inbox.append(self._reached.get_nowait())
            except queue.Empty:
                return

    def _take_reached(self, t, now: float) -> None:
        self._drain()
        inbox, self._inbox = self._inbox, []
        trigger = None
        for kind, value, at in inbox:
            f = self.flight
            if f is None or at < f.since:
                continue  # nothing to confirm, or a report about the mission before
            if kind == "reached" and value not in f.reached_logged:
                f.reached_logged.add(value)  # PX4 repeats each report: one event per item
                self._record("item_reached", task=f.mission.release_seq.get(value), seq=value)
            if kind == "reached" and value in f.skipped and value in f.mission.release_seq:
                tid = f.mission.release_seq[value]
                self.double_releases += 1
                self._log(f"released again over task {tid} (already delivered): double release")
                continue
            # One report may settle both tasks of a mission (the first's report lost).
            while f.task is not None and not f.confirmed and f.watch is not None:
                w = f.watch
                if not (w.reached(value, at) if kind == "reached" else w.text(value, at)):
                    break
                trigger = at
                # Booked when the victim's waypoint was reached, if that was reported.
                self._deliver(t, self._minute_at(w.reached_at or at), w.how, at)
                if self.flight is not f:
                    break
        f = self.flight
        cur = t.mission_current
        if f is None or f.confirmed or f.watch is None or cur is None:
            return
        # The release cannot be past before half the flight there: an earlier
        # MISSION_CURRENT beyond it is the mission before still being reported.
        if cur <= f.release or now >= f.earliest_release_min:
            perf = time.perf_counter()
            if f.watch.current(cur, perf):
                self._deliver(t, now, "progress", trigger or perf)

    def _deliver(
        self, t, now: float, how: str, trigger: float, *, decide: bool = True, where=None
    ) -> None:
        """The vehicle reported the current task's release: book it, then fly on.

        With a next task on board it becomes the task (no upload); otherwise,
        with `decide`, the agent decides (a decision point).
        """
        f = self.flight
        assert f is not None and f.task is not None
        tid = f.task
        f.confirmed = True
        self.confirmations[how] = self.confirmations.get(how, 0) + 1
        self.payload = max(0, self.payload - 1)
        notice = self.view.notices().get(tid)
        deadline = min(notice.deadline_min, self.cfg.horizon_min) if notice else math.inf
        by_peer = self.view.delivery_of(tid)
        # A peer's kit counts first only if it was earlier: a silent vehicle's
        # release is booked when it is known, at its (past) expected arrival.
        conflict = by_peer is not None and by_peer[1] <= now
        on_time = now <= deadline + 1e-9
        if conflict:
            self.conflicts += 1
            self._log(f"reached task {tid}, already delivered by vehicle {by_peer[0]} (conflict)")
        elif on_time:
            self.delivered.append((tid, now))
        else:
            self.late.append((tid, now))
            self._log(f"reached task {tid} after its deadline ({now:.1f} > {deadline:g} min)")
        self._record(
            "release_confirmed",
            task=tid,
            how=how,
            on_time=on_time,
            duplicate_of=None if by_peer is None else by_peer[0],
        )
        self._stop_here(
            t, now, tid, delivered=on_time and not conflict, conflict=conflict, where=where
        )
        if f.next_task is not None:
            self._promote(f, now, trigger)
            return
        self.task = None
        if decide:
            self._decide_and_fly(
                t, now, airborne=True, trigger=trigger, yielded=f.stale, after_release=True
            )

    def _promote(self, f: _Flight, now: float, trigger: float) -> None:
        # The next task is on board: the vehicle is already on its way.
        a, b = self._notice(f.task), self._notice(f.next_task)
        leg = math.hypot(b.x_km - a.x_km, b.y_km - a.y_km) if a and b else 0.0
        with self._pub_lock:
            self.task, self.claim_stamp = f.next_task, self.next_stamp
            self.next_task, self.next_stamp = None, 0
            f.task, f.next_task = self.task, None
            f.confirmed = f.lead_tried = False
            # The report that settled the task may settle the next one too.
            f.watch_task(max(trigger, f.since), self.cfg.confirm_by_progress)
            f.earliest_release_min = now + 0.5 * leg / self.cfg.speed_km_min
            self._publish()
        self.release_gaps_s.append(0.0)
        self._log(f"on to task {self.task}, on board since the lead point (no upload)")

    def _stop_here(
        self, t, now: float, task, *, delivered: bool, conflict: bool, where=None
    ) -> None:
        pos = where or t.position_km(self.frame) or (float("nan"), float("nan"))
        self.stops.append(
            Stop(
                task=task,
                depart_min=self._min_at_stop,
                arrive_min=now,
                x_km=float(pos[0]),
                y_km=float(pos[1]),
                km=self.km - self._km_at_stop,
                range_left_km=float(t.remaining_range_km or 0.0),
                payload=self.payload,
                delivered=delivered,
                conflict=conflict,
            )
        )
        self._km_at_stop, self._min_at_stop = self.km, now
