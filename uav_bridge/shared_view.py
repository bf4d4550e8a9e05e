"""The views of agents in one process, on one immediate and lossless bus: one fold for all.

On :class:`~uav_bridge.peers.InProcessBus` without latency or loss every view gets
every message, in the same order, at the same moment: N views of N agents hold the
same states, claims, deliveries and tasks, but for each agent's own. Folded into
each view, every state an agent published cost the swarm N folds under the bus's
lock: at 100 vehicles in ``mrta demo``, 1.3-1.6 ms of CPU per publish, a fifth of
the process's CPU. Here each message is folded once, into a :class:`SharedFold`,
and each agent reads it through a :class:`SharedView` that leaves out its own
state, as its own :class:`~uav_bridge.peers.PeerView` would have. Measured with
``python benchmarks/live.py --vehicles 100 --tasks 1000 --phases``: a publish's CPU
median 0.7 ms before, 0.07 ms with the shared fold.

Each answer of a :class:`SharedView` is the one a :class:`~uav_bridge.peers.PeerView`
of the same owner, fed the same messages, gives (``tests/test_shared_view.py``
compares the two on random message sequences). One difference: a view made after
messages went out starts from what the fold holds, where a late
:class:`~uav_bridge.peers.PeerView` would start empty (as a Zenoh catch-up does).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from uav_bridge.peers import ACTIVE, LOST, PeerState, PeerView, TaskArrays, TaskNotice

__all__ = ["SharedFold", "SharedView"]

# The two earliest deliveries of a task by different agents, as (minute, agent):
# a view's delivery of it is the earliest not its owner's.
_Top2 = list[tuple[float, int]]


@dataclass
class SharedFold(PeerView):
    """Every agent's state (its own included), folded once for all the views of a bus.

    Not a view itself: its own books stay empty, as views read theirs from the two
    earliest deliveries below. Keeps, besides what a
    :class:`~uav_bridge.peers.PeerView` keeps, the changes of each agent's own
    states (a view's version leaves its owner's out), the two earliest deliveries
    of each task by different agents, and the listeners with their owners (an
    agent is not woken by its own news).
    """

    owner: int = -1
    peer_timeout_s: float = math.inf
    changed_by: dict[int, int] = field(default_factory=dict, repr=False)
    books_version: int = 0
    _top2: dict[int, _Top2] = field(default_factory=dict, repr=False)
    _owned: list[tuple[int, Callable[[], None], Callable | None]] = field(
        default_factory=list, repr=False
    )

    def listen(self, owner: int, callback: Callable[[], None], wants: Callable | None) -> None:
        self._owned.append((owner, callback, wants))

    def _counted(self, msg: PeerState | tuple[TaskNotice, ...]) -> None:
        # with the version, under the same lock: a view never sees one without the other
        if isinstance(msg, PeerState):
            self.changed_by[msg.agent] = self.changed_by.get(msg.agent, 0) + 1

    def _notify(self, msg: PeerState | tuple[TaskNotice, ...]) -> None:
        sender = msg.agent if isinstance(msg, PeerState) else None
        for owner, callback, wants in list(self._owned):
            if owner != sender and (wants is None or wants(msg)):
                callback()

    def _book(self, old: PeerState | None, new: PeerState) -> None:
        before = () if old is None else old.delivered
        if new.delivered[: len(before)] == before:
            top2 = self._top2
            added: Iterable = [(new.agent, d) for d in new.delivered[len(before) :]]
        else:  # a restarted agent's list: the books afresh, as PeerView does
            top2 = {}
            added = [(s.agent, d) for s in self.states.values() for d in s.delivered]
        for agent, (tid, at) in added:
            now = top2.get(tid, ())
            if any(e[1] == agent and e <= (at, agent) for e in now):
                continue
            entries = sorted([e for e in now if e[1] != agent] + [(at, agent)])
            # a new list each time: views read them without the lock
            top2[tid] = entries[:2]
        self._top2 = top2
        self.books_version += 1

    def lose(self, agent: int, margin_min: float) -> None:
        with self._lock:
            old = self.states.get(agent)
            if old is None or old.status != ACTIVE:
                return
            held = old.claim is not None or old.next_claim is not None
            self.states[agent] = replace(
                old, status=LOST, hold_until_min=old.free_min + margin_min if held else None
            )
            self.version += 1
            # agent's own view never hears of its loss
            self.changed_by[agent] = self.changed_by.get(agent, 0) + 1
        for owner, callback, _ in list(self._owned):
            if owner != agent:
                callback()


class SharedView:
    """One agent's view of a :class:`SharedFold`: what its own
    :class:`~uav_bridge.peers.PeerView` would answer (its own state left out), for
    the questions an :class:`~uav_bridge.agent.Agent` asks of its view.

    Parameters
    ----------
    owner : int
        The agent's id.
    fold : SharedFold
        The bus's fold.
    peer_timeout_s : float
        A peer not heard from for this long (wall-clock) counts as lost.
    """

    def __init__(self, owner: int, fold: SharedFold, peer_timeout_s: float = 5.0) -> None:
        self.owner = owner
        self.fold = fold
        self.peer_timeout_s = peer_timeout_s
        self._books_at = -1  # fold.books_version of the books below
        self._books: dict[int, tuple[int, float]] = {}
        self._delivered_ids: np.ndarray | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------ as PeerView
    @property
    def version(self) -> int:
        """Changes in substance seen, its owner's own states left out."""
        fold = self.fold
        with fold._lock:
            return fold.version - fold.changed_by.get(self.owner, 0)

    def on_change(
        self,
        callback: Callable[[], None],
        *,
        wants: Callable[[PeerState | tuple[TaskNotice, ...]], bool] | None = None,
    ) -> None:
        """As :meth:`PeerView.on_change <uav_bridge.peers.PeerView.on_change>`; never
        for the owner's own states."""
        self.fold.listen(self.owner, callback, wants)

    def _active(self, s: PeerState, now: float) -> bool:
        return (
            s.status == ACTIVE and now - self.fold.heard_at.get(s.agent, now) <= self.peer_timeout_s
        )

    def snapshot(self) -> tuple[list[PeerState], list[PeerState], dict[int, TaskNotice]]:
        now = time.monotonic()
        fold = self.fold
        with fold._lock:
            active, gone = [], []
            for agent in sorted(fold.states):
                if agent == self.owner:
                    continue
                s = fold.states[agent]
                (active if self._active(s, now) else gone).append(s)
            return active, gone, fold.tasks

    def claimers(self, task: int) -> list[PeerState]:
        now = time.monotonic()
        fold = self.fold
        with fold._lock:
            agents = sorted(a for a in fold._claimed.get(task, ()) if a != self.owner)
            return [s for s in (fold.states[a] for a in agents) if self._active(s, now)]

    def notices(self) -> Mapping[int, TaskNotice]:
        return self.fold.tasks

    def task_arrays(self) -> TaskArrays:
        return self.fold.task_arrays()

    def lose(self, agent: int, margin_min: float) -> None:
        if agent != self.owner:
            self.fold.lose(agent, margin_min)

    # ------------------------------------------------------------ the books
    def _first(self, entries: _Top2 | None) -> tuple[int, float] | None:
        for at, agent in entries or ():
            if agent != self.owner:
                return agent, at
        return None

    def was_delivered(self, task: int) -> bool:
        """Whether a peer's delivery of `task` was heard of (no lock: one lookup)."""
        return self._first(self.fold._top2.get(task)) is not None

    def delivery_of(self, task: int) -> tuple[int, float] | None:
        return self._first(self.fold._top2.get(task))

    def delivered(self) -> dict[int, tuple[int, float]]:
        return dict(self._current_books())

    def delivered_ids(self) -> np.ndarray:
        with self._lock:
            self._refresh()
            if self._delivered_ids is None:
                books = self._books
                ids = np.fromiter(books, dtype=np.int64, count=len(books))
                ids.flags.writeable = False
                self._delivered_ids = ids
            return self._delivered_ids

    def _current_books(self) -> dict[int, tuple[int, float]]:
        with self._lock:
            self._refresh()
            return self._books

    def _refresh(self) -> None:
        """The books of this owner, made again when the fold's have changed (under
        this view's lock); replaced, never changed, so those handed out stand."""
        fold = self.fold
        with fold._lock:
            if self._books_at == fold.books_version:
                return
            at_version = fold.books_version
            top2 = list(fold._top2.items())
        books = {}
        for tid, entries in top2:
            first = self._first(entries)
            if first is not None:
                books[tid] = first
        self._books, self._books_at, self._delivered_ids = books, at_version, None
