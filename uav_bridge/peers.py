"""What agents share with each other: peer states, claims, deliveries and task notices.

Dec-MRTA (Ghassemi, DePauw & Chowdhury, Sec. III) is decentralized: each robot
decides on its own, from its own state and what its peers last told it. This
module is that telling. Every agent publishes a :class:`PeerState` (its
*next-free* state as the allocator needs it: where and when it will be free,
with what range and payload; the task it has claimed; the tasks it has
delivered) and the ground station publishes :class:`TaskNotice` batches (tasks
as they become known). Each agent keeps its own :class:`PeerView`, filled only
by what reaches it through a :class:`PeerBus`; it never reads a peer's memory.

Messages cross the bus as bytes (:func:`encode` / :func:`decode`, JSON), so a
network carrier (UDP broadcast, a mesh radio, MAVLink TUNNEL) can replace
:class:`InProcessBus` without touching the agents. The in-process bus can delay
and drop messages (seeded) to exercise that later case.

Claims. An agent holds at most two: the task it flies to (``claim``) and,
after a decision a lead time before reaching it, the task it will fly to next
in the same mission (``next_claim``). Peers plan without both.

Conflicts. Two agents that decide at the same moment may claim the same task.
A new claim is stamped by the carrier when it is published (:meth:`PeerBus.publish`
returns the stamp: the in-process bus's order of publication, which is a
Lamport clock of one process; over a network, :mod:`uav_bridge.zenoh_bus`'s
Lamport clock); an agent that sees a peer's claim (either of its two) with a
smaller key ``(stamp, agent)`` on a task it holds (either of its two) yields it
and decides again. Every agent
publishes its claim *before* it checks the others', and the in-process bus
stamps and delivers under one lock, so of two racing agents the later one
always sees the earlier claim: at zero latency a task is never flown by two
vehicles. With latency the check can come too late, and the vehicle that
reaches a task already delivered counts a conflict, as in the simulator.
"""

from __future__ import annotations

import functools
import json
import random
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from types import MappingProxyType

import numpy as np

__all__ = [
    "ACTIVE",
    "LOST",
    "RETIRED",
    "InProcessBus",
    "PeerBus",
    "PeerState",
    "PeerView",
    "TaskArrays",
    "TaskNotice",
    "beaten",
    "decode",
    "encode",
    "stamped",
]

ACTIVE, LOST, RETIRED = "active", "lost", "retired"
_STATUSES = (ACTIVE, LOST, RETIRED)


@dataclass(frozen=True)
class PeerState:
    """One agent's shared state (the allocator's view of a peer robot).

    Attributes
    ----------
    agent : int
        The vehicle's MAVLink system id.
    seq : int
        Per-agent counter; a state replaces an older one only if its seq is larger.
    status : {"active", "lost", "retired"}
        ``lost``: its vehicle stopped answering; ``retired``: it refuses missions.
        Peers plan without agents that are not active.
    x_km, y_km : float
        Next-free position in the depot-centred frame.
    free_min : float
        Mission time at which it will be free there.
    range_km : float
        Range ``l^r`` it will have then.
    payload : int
        Kits it will have then.
    claim : int or None
        The task it flies to and has not delivered yet.
    claim_stamp : int
        The carrier's stamp of that claim (0: a new claim, to be stamped); with
        `agent`, the key that settles conflicts.
    next_claim : int or None
        The task it will fly to after `claim`, in the same mission (decided a
        lead time before reaching `claim`); None if none yet.
    next_claim_stamp : int
        The carrier's stamp of `next_claim` (0: new, to be stamped).
    hold_until_min : float or None
        With status ``lost``: the mission minute until which its claims still
        hold (its vehicle is silent but flying to them, :mod:`uav_bridge.silent`);
        peers do not take them before.
    delivered : tuple of (task id, mission minute)
        Every task it delivered (MISSION_ITEM_REACHED of the release item).
    """

    agent: int
    seq: int
    status: str
    x_km: float
    y_km: float
    free_min: float
    range_km: float
    payload: int
    claim: int | None = None
    claim_stamp: int = 0
    delivered: tuple[tuple[int, float], ...] = ()
    next_claim: int | None = None
    next_claim_stamp: int = 0
    hold_until_min: float | None = None

    def __post_init__(self) -> None:
        if self.status not in _STATUSES:
            raise ValueError(f"PeerState.status must be one of {_STATUSES}, got {self.status!r}")
        if self.next_claim is not None and self.next_claim == self.claim:
            raise ValueError(
                f"PeerState of agent {self.agent}: next_claim repeats claim {self.claim}"
            )

    def holds_at(self, now_min: float) -> bool:
        """A lost agent's claims still hold at mission minute `now_min`."""
        return (
            self.status == LOST
            and self.hold_until_min is not None
            and now_min <= self.hold_until_min
        )

    def claims(self) -> dict[int, tuple[int, int]]:
        """Every task it holds -> the key ``(stamp, agent)`` of that claim."""
        out = {}
        if self.claim is not None:
            out[self.claim] = (self.claim_stamp, self.agent)
        if self.next_claim is not None:
            out[self.next_claim] = (self.next_claim_stamp, self.agent)
        return out


def beaten(task: int, key: tuple[int, int], peers: Iterable[PeerState]) -> PeerState | None:
    """The peer whose claim on `task` (current or next) is earlier than `key`, if any.

    The earlier-claim-wins rule: an agent holding `task` with claim key `key`
    yields it when this returns a peer.
    """
    for p in peers:
        theirs = p.claims().get(task)
        if theirs is not None and theirs < key:
            return p
    return None


@dataclass(frozen=True)
class TaskNotice:
    """A task as the ground station announces it (local frame, mission minutes)."""

    id: int
    x_km: float
    y_km: float
    deadline_min: float
    release_min: float = 0.0


# Every field of a PeerState is a JSON scalar or a tuple of them, which json
# writes as a list: the same text asdict() gives, without its deep copy, which
# was most of a publish (every beat and claim of 100 agents).
_STATE_FIELDS = tuple(f.name for f in fields(PeerState))


def encode(message: PeerState | Sequence[TaskNotice]) -> bytes:
    """Bytes for the wire: ``{"kind": "state"|"tasks", ...}`` as JSON."""
    if isinstance(message, PeerState):
        state = {name: getattr(message, name) for name in _STATE_FIELDS}
        return json.dumps({"kind": "state", "state": state}).encode()
    return json.dumps({"kind": "tasks", "tasks": [asdict(t) for t in message]}).encode()


def decode(data: bytes) -> PeerState | list[TaskNotice]:
    """The inverse of :func:`encode`; ``ValueError`` on anything else."""
    try:
        doc = json.loads(data)
        if doc["kind"] == "state":
            s = dict(doc["state"])
            s["delivered"] = tuple((int(t), float(m)) for t, m in s.get("delivered", ()))
            return PeerState(**s)
        if doc["kind"] == "tasks":
            return [TaskNotice(**t) for t in doc["tasks"]]
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"peer message not understood: {exc}") from None
    raise ValueError(f"peer message of unknown kind {doc.get('kind')!r}")


@functools.lru_cache(maxsize=1024)
def _decode_shared(data: bytes) -> PeerState | tuple[TaskNotice, ...]:
    # An in-process bus hands the same bytes to every agent: with N agents each
    # message was decoded N times, most of the live loop's time at 100 vehicles.
    # The decoded message is immutable (frozen dataclasses in a tuple), so every
    # view may hold the same one. (Errors are not cached: each receiver raises.)
    msg = decode(data)
    return msg if isinstance(msg, PeerState) else tuple(msg)


@dataclass(frozen=True)
class TaskArrays:
    """The known tasks as arrays, in the order they became known (hot-loop form)."""

    ids: np.ndarray
    xy: np.ndarray
    deadline_min: np.ndarray
    release_min: np.ndarray


@dataclass
class PeerView:
    """One agent's knowledge of its peers and of the tasks, from messages received.

    Parameters
    ----------
    owner : int
        The agent's own id (its own states are not stored).
    peer_timeout_s : float
        A peer not heard from for this long (wall-clock) counts as lost.
    """

    owner: int
    peer_timeout_s: float = 5.0
    states: dict[int, PeerState] = field(default_factory=dict)
    heard_at: dict[int, float] = field(default_factory=dict)
    tasks: dict[int, TaskNotice] = field(default_factory=dict)
    version: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _listeners: list[tuple[Callable[[], None], Callable | None]] = field(
        default_factory=list, repr=False
    )
    _arrays: TaskArrays | None = field(default=None, repr=False)
    # task -> agents whose claim or next claim it is, kept by receive(): an agent
    # checking its own task reads one entry, not every peer's state (which it did
    # at every step in flight), and no view rebuilds it over every peer when one
    # peer's claim changes (each of N views did, at each of the swarm's claims).
    _claimed: dict[int, set[int]] = field(default_factory=dict, repr=False)
    # The books (task -> first delivery), kept up to date by receive(): a peer's
    # deliveries only grow, so each state adds its new tail. Handed out read-only
    # and replaced, never changed, once read (_books_shared).
    _books: dict[int, tuple[int, float]] = field(default_factory=dict, repr=False)
    _books_shared: bool = field(default=False, repr=False)
    _delivered_ids: np.ndarray | None = field(default=None, repr=False)

    def on_change(
        self,
        callback: Callable[[], None],
        *,
        wants: Callable[[PeerState | tuple[TaskNotice, ...]], bool] | None = None,
    ) -> None:
        """Call `callback()` (on the sender's thread) when the view changes in substance.

        With `wants`, only for the messages it accepts (a peer lost always counts):
        in a swarm of N, each change would otherwise wake all N agents.
        """
        self._listeners.append((callback, wants))

    def receive(self, data: bytes) -> None:
        """Fold one message from the bus into the view."""
        msg = _decode_shared(data)
        if self._fold(msg):
            self._notify(msg)

    def _fold(self, msg: PeerState | tuple[TaskNotice, ...]) -> bool:
        """Fold `msg` in; whether the view changed in substance."""
        changed = False
        with self._lock:
            if isinstance(msg, PeerState):
                if msg.agent == self.owner:
                    return False
                old = self.states.get(msg.agent)
                self.heard_at[msg.agent] = time.monotonic()
                if old is not None and old.seq >= msg.seq:
                    return False
                self.states[msg.agent] = msg
                if old is None or (old.claim, old.next_claim) != (msg.claim, msg.next_claim):
                    self._index_claims(old, msg)
                if old is None or msg.delivered != old.delivered:
                    self._book(old, msg)
                # Beats repeat the same content; only news wakes the agent.
                changed = old is None or (
                    (old.status, old.claim, old.next_claim, old.delivered, old.payload)
                    != (msg.status, msg.claim, msg.next_claim, msg.delivered, msg.payload)
                )
            else:
                new = [t for t in msg if t.id not in self.tasks]
                if new:
                    # Copied on write: snapshot() hands out the dict itself.
                    self.tasks = {**self.tasks, **{t.id: t for t in new}}
                    self._arrays = None
                    changed = True
            if changed:
                self.version += 1
                self._counted(msg)
        return changed

    def _counted(self, msg: PeerState | tuple[TaskNotice, ...]) -> None:
        """A change in substance was folded in (under the lock; for subclasses)."""

    def _notify(self, msg: PeerState | tuple[TaskNotice, ...]) -> None:
        for callback, wants in list(self._listeners):
            if wants is None or wants(msg):
                callback()

    def heard(self, agent: int, at: float) -> bool:
        """A beat of `agent` (monotonic time `at`): alive, its state unchanged since
        the message before. False when this view holds no state of it, or one it
        marked lost itself (the message is then to be received in full)."""
        if agent == self.owner:
            return True
        with self._lock:
            held = self.states.get(agent)
            # lose() changes a state here, not at its sender: a beat of the state
            # before must replace it, as any later state does
            if held is None or held.status == LOST:
                return False
            self.heard_at[agent] = at
        return True

    def snapshot(self) -> tuple[list[PeerState], list[PeerState], dict[int, TaskNotice]]:
        """(active peers, peers lost/retired/silent, tasks known), at this instant.

        The tasks dict is the view's own, replaced (never changed) when tasks are
        added: read it, do not modify it.
        """
        now = time.monotonic()
        with self._lock:
            active, gone = [], []
            for agent in sorted(self.states):
                s = self.states[agent]
                (active if self._active(s, now) else gone).append(s)
            return active, gone, self.tasks

    def _active(self, s: PeerState, now: float) -> bool:
        """Active and heard from within the timeout (under the lock)."""
        return s.status == ACTIVE and now - self.heard_at.get(s.agent, now) <= self.peer_timeout_s

    def notices(self) -> Mapping[int, TaskNotice]:
        """The tasks of :meth:`snapshot` alone (without sorting the peers): read
        it, do not modify it."""
        return self.tasks

    def was_delivered(self, task: int) -> bool:
        """Whether a delivery of `task` was heard of (a peer's; no lock taken:
        one lookup in the books, which receive() updates before its callbacks)."""
        return task in self._books

    def delivery_of(self, task: int) -> tuple[int, float] | None:
        """(agent, mission minute) of the first delivery of `task` heard of, or None."""
        return self._books.get(task)

    def delivered_ids(self) -> np.ndarray:
        """The task ids of :meth:`delivered` (read-only array), kept until the next
        delivery heard of: an agent reads them at every decision, where a copy of
        the books each time cost every view a dict of every delivery."""
        with self._lock:
            if self._delivered_ids is None:
                ids = np.fromiter(self._books, dtype=np.int64, count=len(self._books))
                ids.flags.writeable = False
                self._delivered_ids = ids
            return self._delivered_ids

    def task_arrays(self) -> TaskArrays:
        """The tasks of :meth:`snapshot` as arrays, built once per change."""
        with self._lock:
            if self._arrays is None:
                ts = list(self.tasks.values())
                self._arrays = TaskArrays(
                    np.array([t.id for t in ts], dtype=np.int64),
                    np.array([(t.x_km, t.y_km) for t in ts], dtype=float).reshape(-1, 2),
                    np.array([t.deadline_min for t in ts], dtype=float),
                    np.array([t.release_min for t in ts], dtype=float),
                )
            return self._arrays

    def claimers(self, task: int) -> list[PeerState]:
        """The active peers of :meth:`snapshot` that claim `task` (as their claim or
        their next claim), by agent id."""
        now = time.monotonic()
        with self._lock:
            states = (self.states[agent] for agent in sorted(self._claimed.get(task, ())))
            return [s for s in states if self._active(s, now)]

    def _index_claims(self, old: PeerState | None, new: PeerState) -> None:
        """Move `new.agent` in the claim index from `old`'s tasks to `new`'s (under
        the lock)."""
        for tid in () if old is None else (old.claim, old.next_claim):
            agents = self._claimed.get(tid)
            if agents is not None:
                agents.discard(new.agent)
                if not agents:
                    del self._claimed[tid]
        for tid in (new.claim, new.next_claim):
            if tid is not None:
                self._claimed.setdefault(tid, set()).add(new.agent)

    def lose(self, agent: int, margin_min: float) -> None:
        """`agent`'s process is gone (the carrier saw it leave, e.g. a Zenoh liveliness token).

        Its vehicle is not: it flies on with the mission on board, as a vehicle
        gone silent (:mod:`uav_bridge.silent`). So its last state becomes
        ``lost`` with its claims held until it would be free there
        (``free_min``) plus `margin_min`; then peers may take them. Its next
        state (a restart, with a larger seq) replaces this one.
        """
        with self._lock:
            old = self.states.get(agent)
            if agent == self.owner or old is None or old.status != ACTIVE:
                return
            held = old.claim is not None or old.next_claim is not None
            self.states[agent] = replace(
                old, status=LOST, hold_until_min=old.free_min + margin_min if held else None
            )
            self.version += 1
        for callback, _ in list(self._listeners):
            callback()

    def delivered(self) -> dict[int, tuple[int, float]]:
        """Task id -> (agent, mission minute) for every delivery heard of (lost peers too)."""
        return dict(self.delivered_map())

    def delivered_map(self) -> Mapping[int, tuple[int, float]]:
        """:meth:`delivered` read-only and not copied (the agents' hot path).

        The mapping does not change once returned: the next delivery heard of
        goes into a copy.
        """
        with self._lock:
            self._books_shared = True
            return MappingProxyType(self._books)

    def _book(self, old: PeerState | None, new: PeerState) -> None:
        """Fold `new`'s deliveries into the books (under the lock); `old` is the
        state of the same agent that it replaces."""
        before = () if old is None else old.delivered
        if new.delivered[: len(before)] == before:
            added = new.delivered[len(before) :]
        else:
            # Not a continuation (a restarted agent's list): the books afresh.
            self._books, self._books_shared, self._delivered_ids = {}, False, None
            added = [(s.agent, d) for s in self.states.values() for d in s.delivered]
            self._add_books(added)
            return
        self._add_books([(new.agent, d) for d in added])

    def _add_books(self, entries: Iterable[tuple[int, tuple[int, float]]]) -> None:
        books = self._books
        for agent, (tid, at) in entries:
            # The earliest delivery; of two at one minute, the lower agent id's:
            # the books do not depend on the order in which states arrived.
            if tid not in books or (at, agent) < books[tid][::-1]:
                if self._books_shared:
                    books = self._books = dict(books)
                    self._books_shared = False
                books[tid] = (agent, at)
                self._delivered_ids = None


def stamped(
    message: PeerState | Iterable[TaskNotice], stamp: int
) -> PeerState | list[TaskNotice]:
    """`message` as a bus sends it: a claim (or next claim) without a stamp gets
    `stamp`, the sender's clock at sending (the conflict rule of :func:`beaten`)."""
    if not isinstance(message, PeerState):
        return list(message)
    if message.claim is not None and message.claim_stamp == 0:
        message = replace(message, claim_stamp=stamp)
    if message.next_claim is not None and message.next_claim_stamp == 0:
        message = replace(message, next_claim_stamp=stamp)
    return message


class PeerBus:
    """The interface agents talk through: publish bytes, receive everyone's.

    A carrier implements :meth:`publish` (send to every subscriber, possibly
    later or never) and :meth:`subscribe`. Agents only use these two.
    """

    def subscribe(
        self,
        receive: Callable[[bytes], None],
        *,
        heard: Callable[[int, float], bool] | None = None,
    ) -> None:
        """Call ``receive(data)`` with every message. A carrier may instead tell a
        beat (a state repeated unchanged, apart from its seq) by ``heard(agent,
        monotonic time)`` (:meth:`PeerView.heard`), and then calls ``receive`` only
        if that returns False."""
        raise NotImplementedError

    def view(self, owner: int, *, peer_timeout_s: float = 5.0):
        """Agent `owner`'s view of its peers through this carrier: a
        :class:`PeerView` subscribed to it (a carrier may share one fold between
        the views of one process, :class:`InProcessBus`)."""
        view = PeerView(owner, peer_timeout_s=peer_timeout_s)
        self.subscribe(view.receive, heard=view.heard)
        return view

    def on_peer_lost(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(agent)`` when the carrier sees a peer's process leave.

        A network carrier knows (:class:`~uav_bridge.zenoh_bus.ZenohBus`:
        liveliness tokens); within one process nobody leaves: nothing happens.
        """

    def publish(self, message: PeerState | Sequence[TaskNotice]) -> int:
        """Send `message` to every subscriber; return its stamp (increasing).

        A :class:`PeerState` with a claim and ``claim_stamp == 0`` goes out with
        ``claim_stamp`` set to the returned stamp; so does ``next_claim`` with
        ``next_claim_stamp``.
        """
        raise NotImplementedError


class InProcessBus(PeerBus):
    """Broadcast within this process, optionally late and lossy.

    Parameters
    ----------
    latency_s : float
        Wall-clock delay of every message (0: delivered before ``publish`` returns).
    loss : float
        Probability that a subscriber misses a message (states are re-sent as
        beats, so a loss only delays news).
    seed : int
        Seed of the loss draws.
    """

    def __init__(self, *, latency_s: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        if not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        if not 0 <= loss < 1:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        self.latency_s, self.loss = float(latency_s), float(loss)
        self._rng = random.Random(seed)
        self._subscribers: list[tuple[Callable[[bytes], None], Callable | None]] = []
        self._lock = threading.Lock()
        # agent -> (its last state with seq 0, that message's size in bytes)
        self._last: dict[int, tuple[PeerState, int]] = {}
        self._fold = None  # the views' one fold (view()), made with the first view
        self.messages = 0
        self.bytes = 0
        #: States delivered as beats (:meth:`PeerBus.subscribe`'s ``heard``).
        self.beats = 0

    def subscribe(
        self,
        receive: Callable[[bytes], None],
        *,
        heard: Callable[[int, float], bool] | None = None,
    ) -> None:
        with self._lock:
            self._subscribers.append((receive, heard))

    def view(self, owner: int, *, peer_timeout_s: float = 5.0):
        """As :meth:`PeerBus.view`; without latency or loss every view would hold the
        same, so all of them read one fold (:mod:`uav_bridge.shared_view`)."""
        if self.latency_s > 0 or self.loss > 0:
            return super().view(owner, peer_timeout_s=peer_timeout_s)
        from uav_bridge.shared_view import SharedFold, SharedView

        with self._lock:
            fold = self._fold
            if fold is None:
                fold = self._fold = SharedFold()
                self._subscribers.append((fold.receive, fold.heard))
        return SharedView(owner, fold, peer_timeout_s)

    def publish(self, message: PeerState | Iterable[TaskNotice]) -> int:
        with self._lock:
            self.messages += 1
            stamp = self.messages
            message = stamped(message, stamp)
            if self.latency_s == 0 and self.loss == 0 and isinstance(message, PeerState):
                if self._beat(message):
                    return stamp
            data = encode(message)
            if isinstance(message, PeerState):
                self._last[message.agent] = (replace(message, seq=0), len(data))
            targets = self._subscribers
            if self.loss > 0:
                targets = [s for s in targets if not self._rng.random() < self.loss]
            elif self.latency_s > 0:
                targets = list(targets)  # as subscribed now, not when the timer fires
            self.bytes += len(data)
            if self.latency_s == 0:
                # Under the lock: deliveries are seen in stamp order by everyone.
                for receive, _ in targets:
                    receive(data)
                return stamp
        timer = threading.Timer(self.latency_s, lambda: [r(data) for r, _ in targets])
        timer.daemon = True
        timer.start()
        return stamp

    def _beat(self, state: PeerState) -> bool:
        """Deliver `state` as a beat if it repeats its agent's last one (under the
        lock). 38 % of the states in ``mrta demo`` at 100 vehicles are beats; folded in
        full into 100 views a publish cost 0.44 ms, told as beats 0.11 ms (views of
        their own; agents' views on this bus share one fold, :meth:`view`)."""
        last = self._last.get(state.agent)
        if last is None or last[0] != replace(state, seq=0):
            return False
        self.beats += 1
        self.bytes += last[1]
        at = time.monotonic()
        data = None
        for receive, heard in self._subscribers:
            if heard is None or not heard(state.agent, at):
                if data is None:
                    data = encode(state)
                receive(data)
        return True
