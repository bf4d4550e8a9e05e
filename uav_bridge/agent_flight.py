"""An agent's missions: built from its decisions, put on board and started.

A decision is uploaded as a mission
(:func:`~uav_bridge.mission_items.build_mission`: to the victim, release, back
to the depot and land) and started. A mission that is not the next task needs
no upload: the current one already ends at the depot (unless it still goes on
to a next task given up since; then the depot mission is uploaded).

Lead time. A *lead time* before reaching its task A (``AgentConfig.lead_min``
mission minutes; 0 turns it off): when the remaining distance to A over the
planning speed drops to ``lead_min``, the agent decides once its next task B on
its *predicted* next-free state (at A, free at now + ETA + service time, range
``l^r`` minus the distance left to A, one kit less) -- the state the paper's
robots decide on. A itself is not a candidate. If it finds B it claims B as its
next task (:attr:`~uav_bridge.peers.PeerState.next_claim`), publishes its
next-free state after B and uploads one mission [A, release, B, release, depot,
land], so the vehicle flies on over A without stopping; at A's release B
becomes its task with no upload, and B's lead point repeats this. If it finds
none, A's release is a decision point as before.

Every mission given in flight takes over the same way on both autopilots
(:mod:`uav_bridge.takeover`): the vehicle is first diverted towards the new
mission's first target in its guided mode (DO_REPOSITION: ArduPilot GUIDED, PX4
AUTO.LOITER), which stops the old mission, so no item of either mission runs
while the new one goes up and is verified; then it is started at an explicit
item. The release of A can still come between the decision and the divert, and
its report may arrive while the new mission goes up: any report before the new
mission is started belongs to the old one. That report is the vehicle's and is
taken as A's delivery, and the new mission is started at B's waypoint instead
of A's. A release reported over A after that is counted as a double release,
never as a second delivery. A vehicle that refuses a mission is reported and
*retired*: its task goes back. One on the ground whose take-over failed on the
link (:func:`~uav_bridge.takeover.transient`: a transfer timed out or given up)
hands its task back and is tried again, up to ``UPLOAD_TRIES`` times in a row.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass, field, replace

from uav_bridge.agent_config import ARM_RETRY_S, UPLOAD_RETRY_S, UPLOAD_TRIES
from uav_bridge.delivery import ReleaseWatch
from uav_bridge.mission_items import Mission, build_mission
from uav_bridge.naming import about_vehicle, without_vehicle
from uav_bridge.old_progress import old_current, read_old_current
from uav_bridge.peers import RETIRED
from uav_bridge.takeover import DivertUnanswered, LandedMeanwhile, take_over, transient

__all__ = ["FlightMixin"]


@dataclass
class _Flight:
    """The mission the vehicle flies now, and what it is for.

    `task` is the task whose release is awaited (`watch` gathers the vehicle's
    reports of it, from `since`, when the mission took over); `next_task` the
    one after it in the same mission (decided at the lead point). `stale` marks a mission
    that goes on to a next task given up since. `skipped` holds the seqs of a
    delivered task's items the vehicle was started past (a release reported
    there is a double release).
    """

    mission: Mission
    task: int | None
    earliest_release_min: float
    since: float
    watch: ReleaseWatch | None = None
    confirmed: bool = False
    airborne_seen: bool = False
    next_task: int | None = None
    lead_tried: bool = False
    stale: bool = False
    skipped: frozenset[int] = frozenset()
    reached_logged: set[int] = field(default_factory=set)  # seqs already in the journal

    @property
    def release(self) -> int:
        return self.mission.release_of(self.task)

    def watch_task(self, since: float, by_progress: bool) -> None:
        """Start watching for the release of :attr:`task`, on reports from `since`."""
        if self.task is None:
            self.watch = None
            return
        rel = self.release
        self.watch = ReleaseWatch(rel - 1, rel, since, by_progress, len(self.mission.items))


class FlightMixin:
    """Lead point, missions built and flown (a part of :class:`~uav_bridge.agent.Agent`)."""

    def _check_lead(self, t, now: float, pos) -> None:
        """Decide the next task once, `lead_min` before reaching the current one."""
        f = self.flight
        lead = self.cfg.lead_min
        if lead > 0 and self._upload_s:
            # Decide early enough that the mission with B is on board `lead_min`
            # before A, however long uploads take on this link now (lossy links
            # retransmit); the slowest of the last few, in mission minutes.
            lead += max(self._upload_s) * self.clock.speedup / 60.0
        if (
            lead <= 0
            or f is None
            or f.confirmed
            or f.task is None
            or f.next_task is not None
            or f.lead_tried
            or self.payload < 2
            or t.remaining_range_km is None
            # Not before the vehicle is up: the mission then goes up by the ground
            # path, and PX4 flies a mission uploaded in mission mode from its first
            # item at once while the start that skips A may be seconds late on a
            # lossy link (seen at 20 % loss: A released twice). Once in the air the
            # divert stops the old mission first (uav_bridge.takeover).
            or not t.airborne
        ):
            return
        a = self._notice(f.task)
        if a is None:
            return
        d = math.hypot(a.x_km - pos[0], a.y_km - pos[1])
        eta = d / self.cfg.speed_km_min
        if eta > lead:
            self._lead_due(eta, lead)
            return
        f.lead_tried = True
        trigger = time.perf_counter()
        # The paper's next-free state: at A, after it, with A's leg and kit spent.
        own = self._after((pos, now, float(t.remaining_range_km), self.payload), a)
        notice = self._claim(t, now, own, after=f.task)
        if notice is None:
            return  # nothing now; A's release decides again (news may come)
        self._log(f"lead point {eta:.2f} min before task {f.task}: next task {self.next_task}")
        self._fly(
            self._mission_to([a, notice], pos, airborne=True),
            f.task,
            now,
            trigger,
            pos,
            d,
            queued=self.next_task,
        )

    def _mission_to(self, notices, pos, *, airborne: bool) -> Mission:
        here = self.frame.to_wgs84(pos[0], pos[1])
        targets = []
        for n in notices:
            lat, lon = self.frame.to_wgs84(n.x_km, n.y_km)
            targets.append((float(lat), float(lon)))
        return build_mission(
            targets,
            task_ids=[n.id for n in notices],
            autopilot=self._autopilot(),
            depot=self._depot_ll(),
            position=(float(here[0]), float(here[1])),
            # What the vehicle says, not what the agent expects: a mission that may
            # start on the ground begins with a take-off.
            on_ground=not (airborne and self.vehicle.telemetry.airborne),
            profile=self.cfg.profile,
        )

    def _decide_and_fly(
        self,
        t,
        now: float,
        *,
        airborne: bool,
        trigger: float,
        yielded: bool = False,
        after_release: bool = False,
    ) -> None:
        pos = t.position_km(self.frame)
        if pos is None or t.remaining_range_km is None:
            return
        own = (pos, now, float(t.remaining_range_km), self.payload)
        notice = self._claim(t, now, own)
        if self.task is None:
            if not airborne:
                self._next_free = (
                    self.depot.copy(),
                    now,
                    float(t.remaining_range_km),
                    self.payload,
                )
                self._publish()
                return
            home_km = math.hypot(pos[0] - self.depot[0], pos[1] - self.depot[1])
            full = self.vehicle.range_model.range_from_fraction(1.0)
            back = now + home_km / self.cfg.speed_km_min + self.cfg.turnaround_min
            self._next_free = (self.depot.copy(), back, full, self.cfg.capacity)
            self.state = "returning"
            self._publish()
            if yielded:  # the mission on board still goes to the task given up
                self._fly(
                    build_mission(
                        [],
                        autopilot=self._autopilot(),
                        depot=self._depot_ll(),
                        on_ground=False,
                        profile=self.cfg.profile,
                    ),
                    None,
                    now,
                    trigger,
                    pos,
                    in_flight=True,
                )
            return
        d = math.hypot(notice.x_km - pos[0], notice.y_km - pos[1])
        self._fly(
            self._mission_to([notice], pos, airborne=airborne),
            self.task,
            now,
            trigger,
            pos,
            d,
            after_release=after_release,
            in_flight=airborne,
        )

    def adopt_flight(
        self,
        items,
        releases: dict[int, int],
        task: int,
        next_task,
        notice,
        *,
        stamps: tuple[int, int] = (0, 0),
        source: str = "the journal",
    ) -> None:
        """Take over the flight the vehicle is on (``run --resume``, a restarted
        ``mrta agent``), before the agent starts.

        `items` is the mission on board, `releases` its release items (seq -> task)
        still ahead; `task` is claimed at once (and `next_task`, if on board), so
        no peer deciding after this takes them. `notice` is the task's notice.
        `stamps` are the claims' stamps when they were made before (0: new claims).
        """
        now = self.clock.now_min()
        mission = Mission(tuple(items), dict(releases), self._autopilot())
        since = time.perf_counter()
        with self._pub_lock:
            self.task, self.claim_stamp = task, stamps[0]
            self.next_task, self.next_stamp = next_task, stamps[1] if next_task is not None else 0
            self.flight = _Flight(mission, task, now, since, next_task=next_task)
            self.flight.watch_task(since, self.cfg.confirm_by_progress)
            self.flight.airborne_seen = True
            self.state = "to_task"
            self._flown = True
            t = self.vehicle.telemetry
            pos = t.position_km(self.frame)
            rng = t.remaining_range_km
            if pos is not None and rng is not None and notice is not None:
                self._next_free = self._after((pos, now, float(rng), self.payload), notice)
            self._publish()
        self._log(f"flies on to task {task} (flight adopted from {source})")

    def _autopilot(self) -> str:
        return self.vehicle.autopilot if self.vehicle.autopilot in ("px4", "ardupilot") else "px4"

    def _depot_ll(self) -> tuple[float, float]:
        return (float(self.frame.lat), float(self.frame.lon))

    def _old_release(self, old: _Flight | None) -> tuple[str, float] | None:
        """The old mission's report of its task's release, if one has come (before
        the new mission starts, every report is the old mission's)."""
        if old is None or old.task is None or old.confirmed or old.watch is None:
            return None
        self._drain()
        probe = replace(old.watch)
        for kind, value, at in self._inbox:
            hit = probe.reached(value, at) if kind == "reached" else probe.text(value, at)
            if hit:
                return probe.how, at
        # Its report lost: MISSION_CURRENT read after the divert, past the release.
        if probe.current(old_current(self.vehicle), now := time.perf_counter(), fresh=True):
            return probe.how, now
        return None

    def _fly(
        self,
        mission: Mission,
        task,
        now: float,
        trigger: float,
        pos,
        d: float = 0.0,
        *,
        queued: int | None = None,
        after_release: bool = False,
        in_flight: bool = False,
    ):
        """Make `mission` (for `task`, then `queued`, on board too) the one flown
        (:func:`~uav_bridge.takeover.take_over`)."""
        from uav_bridge.vehicle import ArmError, VehicleError

        old = self.flight
        race = None

        def choose() -> int:
            # A's waypoint; B's (the item after A's release) if A is done.
            nonlocal race
            race = self._old_release(old)
            seq = mission.release_of(task)
            return seq + 1 if race is not None else seq - 1

        first = 1 if mission.autopilot == "ardupilot" else 0
        # Written before the upload: after a crash, this says which item releases which task.
        if self.cfg.journal is not None:  # astuple() of every item is not free
            self._record(
                "mission_uploading",
                task=task,
                next_task=queued,
                items=len(mission.items),
                releases={str(seq): tid for seq, tid in mission.release_seq.items()},
                # The items themselves (MissionItem fields in order): a resumed run then
                # knows the mission on board for this one, not one with the same length.
                mission=[list(dataclasses.astuple(it)) for it in mission.items],
            )
        try:
            report = take_over(
                self.vehicle,
                mission,
                start_seq=mission.release_of(task) - 1 if queued is not None else first,
                choose=choose if queued is not None else None,
                in_flight=in_flight or queued is not None,
            )
        except LandedMeanwhile as exc:
            self._record("mission_uploaded", task=task, ok=False, error=str(exc))
            self._landed_instead(old, task, queued)
            return
        except VehicleError as exc:
            self._record("mission_uploaded", task=task, ok=False, error=str(exc))
            if race is not None:
                self._deliver_raced(old, race, now)
            if self.vehicle.telemetry.lost:
                # A divert answered stopped the old mission: nothing of it flies on.
                # One unanswered may never have reached the vehicle, which then flies
                # on to its task and releases there: that task is held, not re-served.
                self._lose(now, flies_on=isinstance(exc, DivertUnanswered))
                return
            back = [k for k in (task, queued) if k is not None]
            self.task = self.next_task = None
            self.flight = None
            on_ground = not self.vehicle.telemetry.airborne
            if isinstance(exc, ArmError) and on_ground:
                # Pre-arm checks that have not passed yet: shown, and tried again.
                reason = without_vehicle(self.id, str(exc))
                self._log(f"not ready to fly ({reason}); task(s) {back} handed back; will retry")
                self._retry_later(ARM_RETRY_S)
                return
            flying = in_flight or queued is not None or not on_ground
            if not flying and transient(exc) and self.upload_failures < UPLOAD_TRIES - 1:
                # A transfer that died on a busy link (PX4 gives up after 5 s of its
                # clock without an item, 1 s of ours at 5x, and says only "Operation
                # timeout"): nothing flies on the ground, so it is tried again rather
                # than the vehicle retired (seen in CI on PX4 SITL under load).
                self.upload_failures += 1
                reason = without_vehicle(self.id, str(exc))
                self._log(
                    f"upload failed ({reason}); task(s) {back} handed back; will retry "
                    f"({self.upload_failures} of {UPLOAD_TRIES - 1})"
                )
                self._retry_later(UPLOAD_RETRY_S)
                return
            self.rejections.append(about_vehicle(self.id, str(exc)))
            refusal = without_vehicle(self.id, str(exc))
            self._log(f"mission refused ({refusal}); task(s) {back} handed back; retired")
            self.state, self.status = "retired", RETIRED
            self._publish()
            if self.telemetry is not None and not self._landed_at_depot(self.telemetry):
                with contextlib.suppress(Exception):
                    self.vehicle.return_to_launch()
            return
        self._record("mission_uploaded", task=task, ok=True, upload_s=report.upload_s)
        self.upload_failures = 0
        self._upload_s.append(report.upload_s)
        self.point_to_ack_ms.append((report.acked - trigger) * 1e3)
        if after_release and task is not None:
            self.release_gaps_s.append((report.started - trigger) * self.clock.speedup)
        self._flown = True
        # The release cannot come sooner than half the flight there (old reports aside).
        earliest = now + 0.5 * d / self.cfg.speed_km_min
        # Its reports count from the upload's ACK, not from the start's: no item of
        # the old mission runs after the divert (or on the ground), and the start's
        # ACK may come seconds after the vehicle set off on a lossy link (seen at 20 %
        # loss: a release reported before it was not booked, and flown again).
        self.flight = _Flight(mission, task, earliest, report.acked, next_task=queued)
        self.flight.watch_task(report.acked, self.cfg.confirm_by_progress)
        self.state = "to_task" if task is not None else "returning"
        if queued is not None:
            self.lead_decisions += 1
            if race is not None:
                self._deliver_raced(old, race, now)

    def _retry_later(self, wait_s: float) -> None:
        """Idle at the depot, its task(s) handed back, until `wait_s` wall seconds
        have passed (then decided for afresh)."""
        self.state = "idle"
        self._retry_at = time.monotonic() + wait_s
        self._idle_version = self._idle_nothing = None
        self._publish()

    def _landed_instead(self, old: _Flight | None, task, queued) -> None:
        """The vehicle landed before the new mission could take over
        (:class:`~uav_bridge.takeover.LandedMeanwhile`; nothing new went up).

        The task claimed for the new mission is handed back (B at a lead point,
        the task decided after a release otherwise); the old mission's task is
        settled from a MISSION_CURRENT read now, which can only be the old
        mission's (the one on board): past its release, the kit was dropped
        there and its report lost. The landed vehicle is then handled as any
        that lands (:meth:`Agent._step`): refilled and decided for from the
        ground, with a take-off.
        """
        given_up = queued if queued is not None else task
        if old is not None and given_up == old.task:
            given_up = None
        with self._pub_lock:
            if queued is not None:
                self.next_task, self.next_stamp = None, 0
            elif task is not None:
                self.task = None
            self.flight = old
            self._idle_version = self._idle_nothing = None
            self._publish()
        self._log(
            "landed before the next mission could take over"
            + (f"; task {given_up} handed back" if given_up is not None else "")
        )
        if old is None or old.confirmed or old.task is None or old.watch is None:
            return
        read_old_current(self.vehicle, 0.1)
        race = self._old_release(old)
        if race is not None:
            how, at = race
            t = self.vehicle.telemetry
            self._deliver(t, self._minute_at(at), how, at, decide=False)

    def _deliver_raced(self, old: _Flight, race: tuple[str, float], now: float) -> None:
        """The old mission released its task during the upload: that report counts."""
        how, at = race
        new = self.flight if self.flight is not old else None
        self.lead_races += 1
        # Booked at the report's mission minute, not the decision's.
        now = self.clock.now_min() - (time.perf_counter() - at) * self.clock.speedup / 60.0
        self._log(
            f"task {old.task} released during the upload of the next mission; "
            + ("started at the next task" if new else "upload failed")
        )
        if new is None:
            self.flight = old
        else:
            new.skipped = frozenset(range(new.mission.release_of(old.task) + 1))
        self._deliver(self.telemetry or self.vehicle.telemetry, now, how, at, decide=False)
