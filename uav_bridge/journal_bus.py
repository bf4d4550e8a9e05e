"""What the peer bus says, written to the journal: claims, deliveries, vehicles lost and back.

The ground station of ``mrta run`` listens to the same bus as the agents; this
listener turns each agent's :class:`~uav_bridge.peers.PeerState` into the
journal events of what changed since its previous state (a new claim, a claim
given up, a delivery, a status change). Peer states carry everything the swarm
agreed on, so a journal written from them alone already says which victims
were served and which were promised to whom.
"""

from __future__ import annotations

import threading

from uav_bridge.journal import Journal
from uav_bridge.peers import ACTIVE, LOST, PeerState, decode

__all__ = ["BusRecorder"]


class BusRecorder:
    """Subscribe it to a :class:`~uav_bridge.peers.PeerBus`: ``bus.subscribe(recorder.receive)``.

    Parameters
    ----------
    journal : Journal
    now : callable
        ``now()``: the mission minute, stamped on every event.
    positions : callable, optional
        ``positions(task_id) -> (x_km, y_km)`` of a task, stored with its delivery
        so that a report can draw it without the task file.
    """

    def __init__(self, journal: Journal, now, positions=None) -> None:
        self.journal = journal
        self._now = now
        self._positions = positions
        self._last: dict[int, PeerState] = {}
        self._lock = threading.Lock()
        self.errors = 0

    def receive(self, data: bytes) -> None:
        try:
            msg = decode(data)
        except ValueError:
            self.errors += 1  # not ours to judge; the agents' views count it too
            return
        if not isinstance(msg, PeerState):
            return  # task notices are recorded by the ground station before it announces them
        with self._lock:
            old = self._last.get(msg.agent)
            if old is not None and old.seq >= msg.seq:
                return
            self._last[msg.agent] = msg
            self._record_changes(old, msg)

    def _record_changes(self, old: PeerState | None, new: PeerState) -> None:
        v, now = new.agent, self._now()

        def rec(kind: str, **kw) -> None:
            kw.setdefault("mission_min", now)
            # Called with the bus locked: waiting for the disk on every claim held up
            # every publish of the swarm. Events are written in order, so a claim is
            # on disk once its mission's upload (recorded durably) is; one lost in a
            # crash had not reached its vehicle. A delivery must not be lost: it waits.
            self.journal.record(kind, durable=kind not in ("claim", "claim_dropped"), **kw)

        before = {} if old is None else old.claims()
        after = new.claims()
        for tid, (stamp, _) in after.items():
            if before.get(tid, (None,))[0] != stamp:
                slot = "claim" if tid == new.claim else "next"
                rec("claim", vehicle=v, task=tid, stamp=stamp, slot=slot)
        done_before = set() if old is None else {t for t, _ in old.delivered}
        for tid, at in new.delivered:
            if tid in done_before:
                continue
            xy = self._positions(tid) if self._positions is not None else None
            rec(
                "delivered",
                mission_min=at,
                vehicle=v,
                task=tid,
                at=at,
                x_km=None if xy is None else xy[0],
                y_km=None if xy is None else xy[1],
            )
        delivered_now = {t for t, _ in new.delivered}
        for tid in before:
            if tid not in after and tid not in delivered_now:
                rec("claim_dropped", vehicle=v, task=tid)
        was = ACTIVE if old is None else old.status
        if new.status != was:
            if new.status == LOST:
                rec("vehicle_lost", vehicle=v)
            elif was == LOST:
                rec("vehicle_back", vehicle=v, status=new.status)
