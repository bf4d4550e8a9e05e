"""An agent's part in sharing: its state published, its claims made and yielded.

What a peer sees of this agent is one :class:`~uav_bridge.peers.PeerState`,
re-published as a beat every ``AgentConfig.beat_s`` (on its own thread: a long
upload on a lossy link must not make peers think this agent is gone). A claim
is published *before* the agent checks its peers' (the earlier-claim-wins rule
of :mod:`uav_bridge.peers`): a claim that a peer's earlier one beats is yielded
and the agent chooses again. A yielded task is closed to it only while the
winner's claim is in its view (or the task is delivered): a winner that gives
the task up, or whose hold runs out, leaves it open to every agent again. The
allocator's input is built here too, from this agent's own
:class:`~uav_bridge.peers.PeerView` only.
"""

from __future__ import annotations

import math
import time

import numpy as np

from allocator import Robots, Tasks, feasible_row
from uav_bridge.peers import ACTIVE, PeerState, beaten

__all__ = ["ClaimsMixin"]


class ClaimsMixin:
    """Publishing, choosing, claiming and yielding (a part of :class:`~uav_bridge.agent.Agent`)."""

    def _publish(self) -> None:
        with self._pub_lock:
            self._publish_locked()

    def _beat_loop(self) -> None:
        # Its own thread: a long upload on a lossy link must not make peers think
        # this agent is gone.
        while not self._stop.wait(self.cfg.beat_s / 2):
            self._beat()

    def _publish_locked(self) -> None:
        pos, free, rng, pay = self._next_free
        self._seq += 1
        active = self.status == ACTIVE
        holds = getattr(self, "holds", {})
        stamp = self.bus.publish(
            PeerState(
                agent=self.id,
                seq=self._seq,
                status=self.status,
                x_km=float(pos[0]),
                y_km=float(pos[1]),
                free_min=float(free),
                range_km=float(rng),
                payload=int(pay),
                claim=self.task if active or self.task in holds else None,
                claim_stamp=self.claim_stamp,
                delivered=tuple(self.delivered),
                next_claim=self.next_task if active or self.next_task in holds else None,
                next_claim_stamp=self.next_stamp,
                hold_until_min=None if active else self._hold_until(),
            )
        )
        if self.task is not None and self.claim_stamp == 0:
            self.claim_stamp = stamp
        if self.next_task is not None and self.next_stamp == 0:
            self.next_stamp = stamp
        self._last_beat = time.monotonic()

    def _beat(self) -> None:
        if time.monotonic() - self._last_beat >= self.cfg.beat_s:
            self._publish()

    def _open_tasks(self, now: float, exclude: set[int] = frozenset()):
        """(active peers, notices by id, the view's task arrays, their deadlines
        within the horizon, the mask of those open to this agent now)."""
        # The arrays first: tasks are only ever added, so the notices taken after
        # them hold every task they do (a chosen task always has its notice).
        known = self.view.task_arrays()
        active, gone, notices = self.view.snapshot()
        taken = {tid for tid, _ in self.delivered}
        taken |= {tid for p in active for tid in p.claims()}
        taken |= {tid for p in gone if p.holds_at(now) for tid in p.claims()}
        taken |= set(exclude)
        deadline = np.minimum(known.deadline_min, self.cfg.horizon_min)
        open_ = (known.release_min <= now) & (deadline >= now)
        delivered = self.view.delivered_ids()
        if delivered.size:
            open_ &= ~np.isin(known.ids, delivered)
        if taken:
            open_ &= ~np.isin(known.ids, np.fromiter(taken, dtype=np.int64, count=len(taken)))
        return active, notices, known, deadline, open_

    def _view_now(
        self, t, now: float, own: tuple, exclude: set[int] = frozenset()
    ) -> tuple[Robots, Tasks, dict]:
        """The allocator's input from this agent's view; `own` is its own row
        (position, free time, range, payload), `exclude` tasks it may not take.
        Also the notices known, by id."""
        active, notices, known, deadline, open_ = self._open_tasks(now, exclude)
        rows = [(*own, self.id)]
        rows += [
            ((p.x_km, p.y_km), max(p.free_min, now), p.range_km, p.payload, p.agent) for p in active
        ]
        robots = Robots(
            np.array([r[0] for r in rows], dtype=float).reshape(-1, 2),
            np.array([r[1] for r in rows], dtype=float),
            np.array([r[2] for r in rows], dtype=float),
            np.array([r[3] for r in rows], dtype=np.int64),
            self.cfg.speed_km_min,
            self.depot,
            np.array([r[4] for r in rows], dtype=np.int64),
        )
        tasks = Tasks(known.xy[open_], deadline[open_], known.ids[open_])
        return robots, tasks, notices

    def _no_new_open_task(self, seen: np.ndarray, now: float) -> bool:
        """Every task open to this agent now was open at the decision that saw `seen`."""
        *_, known, _, open_ = self._open_tasks(now)
        return bool(np.isin(known.ids[open_], seen).all())

    def _tell_mission(self) -> None:
        """Give the method, once, the tasks every agent was given at the start: dec-plus
        cuts its sorties from them, the same for every agent whatever each has seen
        claimed by its first decision."""
        self._told_mission = True
        known = self.view.task_arrays()
        at_start = known.release_min <= 0.0
        deadline = np.minimum(known.deadline_min, self.cfg.horizon_min)
        self.method.know_mission(
            Tasks(known.xy[at_start], deadline[at_start], known.ids[at_start]),
            self.depot,
            self.cfg.capacity,
            self.cfg.speed_km_min,
            self.cfg.horizon_min,
        )

    def _choose(self, t, now: float, own: tuple, exclude: set[int] = frozenset()):
        if not self._told_mission:
            self._tell_mission()
        robots, tasks, notices = self._view_now(t, now, own, exclude)
        c0 = time.perf_counter()
        choice = None
        feasible = bool(len(tasks) and feasible_row(robots, 0, tasks, self.cfg.params).any())
        self._seen = (tasks.ids, feasible)
        if feasible:
            choice = self.method.decide(self.id, robots, tasks, self.cfg.params)
        self.decision_ms.append((time.perf_counter() - c0) * 1e3)
        notice = None if choice is None else notices.get(int(choice))
        self._record(
            "decision",
            task=None if choice is None else int(choice),
            open_tasks=len(tasks),
            peers=len(robots) - 1,
            ms=self.decision_ms[-1],
        )
        return choice, notice

    def _claim(self, t, now: float, own: tuple, *, after: int | None = None):
        """Choose a task from the next-free state `own` and claim it: as the task,
        or as the next task `after` that one (then not a candidate). A claim that a
        peer's earlier claim beats is yielded and another chosen, up to 5 times.

        Returns the notice of the task kept, or None.
        """
        exclude = frozenset() if after is None else {after}
        for _ in range(5):
            tid, notice = self._choose(t, now, own, exclude)
            if tid is None:
                return None
            tid = int(tid)
            with self._pub_lock:
                if after is None:
                    self.task, self.claim_stamp = tid, 0
                else:
                    self.next_task, self.next_stamp = tid, 0
                self._next_free = self._after(own, notice)
                self._publish()
            stamp = self.claim_stamp if after is None else self.next_stamp
            if not self._beaten(tid, stamp):
                return notice
            self.yields += 1
            if after is None:
                self.task = None
                continue
            with self._pub_lock:  # withdraw the next claim
                self.next_task, self.next_stamp = None, 0
                self._next_free = self._free_after(after, t, now)
                self._publish()
        return None

    def _beaten(self, task: int, stamp: int) -> bool:
        if self.view.was_delivered(task):
            return True
        return beaten(task, (stamp, self.id), self.view.claimers(task)) is not None

    def _check_yield(self, t, now: float) -> None:
        f = self.flight
        if self.task is None or f is None or f.confirmed:
            return
        if self.next_task is not None and self._beaten(self.next_task, self.next_stamp):
            self._log(f"yields its next task {self.next_task} to a peer's earlier claim")
            self.yields += 1
            with self._pub_lock:
                self.next_task, self.next_stamp = None, 0
                # The mission on board still goes on to it: at the release the
                # agent decides again and uploads something else, if it finds
                # no new next task before.
                f.next_task, f.stale, f.lead_tried = None, True, False
                self._next_free = self._free_after(self.task, t, now)
                self._publish()
        if self._beaten(self.task, self.claim_stamp):
            self._log(f"yields task {self.task} to a peer's earlier claim")
            self.yields += 1
            pos = t.position_km(self.frame)
            if self.next_task is not None and pos is not None:
                # Skip to the next task, from here: a fresh mission to it.
                b = self._notice(self.next_task)
                with self._pub_lock:
                    self.task, self.claim_stamp = self.next_task, self.next_stamp
                    self.next_task, self.next_stamp = None, 0
                    self._publish()
                self._fly(
                    self._mission_to([b], pos, airborne=True),
                    self.task,
                    now,
                    time.perf_counter(),
                    pos,
                    math.hypot(b.x_km - pos[0], b.y_km - pos[1]),
                )
                return
            self.task = self.next_task = None
            self._decide_and_fly(t, now, airborne=True, trigger=time.perf_counter(), yielded=True)

    def _free_after(self, tid, t, now: float):
        """Next-free state after the current task `tid`, flown from here."""
        pos = t.position_km(self.frame)
        n = self._notice(tid)
        if n is None or pos is None or t.remaining_range_km is None:
            return self._next_free
        return self._after((pos, now, float(t.remaining_range_km), self.payload), n)

    def _after(self, own: tuple, notice) -> tuple:
        """The next-free state (position, free time, range, payload) after flying
        from `own`, such a state, to `notice` and releasing a kit there."""
        pos, free, rng, payload = own
        d = math.hypot(notice.x_km - pos[0], notice.y_km - pos[1])
        return (
            np.array([notice.x_km, notice.y_km]),
            free + d / self.cfg.speed_km_min + self.cfg.params.service_time,
            rng - d,
            payload - 1,
        )

    def _notice(self, tid):
        return None if tid is None else self.view.notices().get(tid)
