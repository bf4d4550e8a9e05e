"""The peer bus: what agents share, and the claim rule that keeps two vehicles off one task."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_bridge.peers import (
    ACTIVE,
    LOST,
    InProcessBus,
    PeerState,
    PeerView,
    TaskNotice,
    beaten,
    decode,
    encode,
)


def _state(agent, seq, claim=None, stamp=0, status=ACTIVE, delivered=(), nxt=None, nstamp=0):
    return PeerState(
        agent, seq, status, 1.0, 2.0, 3.0, 100.0, 4, claim, stamp, delivered, nxt, nstamp
    )


def test_messages_round_trip_as_bytes():
    s = _state(3, 7, claim=12, stamp=5, delivered=((4, 10.5), (9, 20.0)))
    assert decode(encode(s)) == s
    tasks = [TaskNotice(1, 0.5, -2.0, 100.0, 13.0), TaskNotice(2, 1.0, 1.0, 300.0)]
    assert decode(encode(tasks)) == tasks
    with pytest.raises(ValueError, match="not understood"):
        decode(b'{"kind": "state"}')
    with pytest.raises(ValueError, match="status"):
        _state(1, 1, status="asleep")


def test_view_keeps_newest_state_and_wakes_only_on_news():
    bus = InProcessBus()
    view = PeerView(owner=1)
    bus.subscribe(view.receive)
    woken = []
    view.on_change(lambda: woken.append(1))
    bus.publish(_state(2, 2, claim=5))
    bus.publish(_state(2, 1, claim=6))  # older: ignored
    assert view.snapshot()[0][0].claim == 5
    bus.publish(_state(2, 3, claim=5))  # a beat: same content, no wake-up
    assert len(woken) == 1
    bus.publish(_state(1, 9, claim=8))  # its own state is not a peer
    assert [p.agent for p in view.snapshot()[0]] == [2]
    bus.publish([TaskNotice(1, 0, 0, 10)])
    bus.publish([TaskNotice(1, 5, 5, 10)])  # already known
    assert view.snapshot()[2][1].x_km == 0 and len(woken) == 2


def test_lost_and_silent_peers_are_planned_without():
    bus = InProcessBus()
    view = PeerView(owner=1, peer_timeout_s=0.2)
    bus.subscribe(view.receive)
    bus.publish(_state(2, 1, claim=5))
    bus.publish(_state(3, 1, claim=6, status=LOST, delivered=((7, 3.0),)))
    active, gone, _ = view.snapshot()
    assert [p.agent for p in active] == [2] and [p.agent for p in gone] == [3]
    assert view.delivered() == {7: (3, 3.0)}  # a lost peer's deliveries still count
    time.sleep(0.3)
    active, gone, _ = view.snapshot()
    assert active == [] and {p.agent for p in gone} == {2, 3}


def test_new_claims_are_stamped_in_publication_order():
    bus = InProcessBus()
    view = PeerView(owner=99)
    bus.subscribe(view.receive)
    s1 = bus.publish(_state(1, 1, claim=4))
    s2 = bus.publish(_state(2, 1, claim=4))
    assert s2 > s1
    states = {p.agent: p for p in view.snapshot()[0]}
    assert states[1].claim_stamp == s1 and states[2].claim_stamp == s2
    bus.publish(_state(1, 2, claim=4, stamp=s1))  # a beat keeps its stamp
    assert view.snapshot()[0][0].claim_stamp == s1


@settings(max_examples=25, deadline=None)
@given(
    agents=st.integers(2, 8),
    tasks=st.integers(1, 3),
    seed=st.integers(0, 10_000),
)
def test_racing_claims_leave_each_task_with_one_holder(agents, tasks, seed):
    # Agents claim concurrently (threads), publish, then check the others' claims
    # as Agent does; whoever sees an earlier claim on its task yields.
    import random

    bus = InProcessBus()
    views = [PeerView(owner=a) for a in range(1, agents + 1)]
    for v in views:
        bus.subscribe(v.receive)
    rng = random.Random(seed)
    wanted = {a: rng.randrange(tasks) for a in range(1, agents + 1)}
    kept: dict[int, int] = {}
    barrier = threading.Barrier(agents)

    def agent(a: int) -> None:
        barrier.wait()
        stamp = bus.publish(_state(a, 1, claim=wanted[a]))
        mine = (stamp, a)
        peers = views[a - 1].snapshot()[0]
        if beaten(wanted[a], mine, peers) is None:
            kept[a] = wanted[a]

    threads = [threading.Thread(target=agent, args=(a,)) for a in range(1, agents + 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    held = list(kept.values())
    assert len(held) == len(set(held))  # no task kept by two
    assert set(held) == set(wanted.values())  # and every wanted task by someone


def test_latency_delays_news():
    bus = InProcessBus(latency_s=0.2)
    view = PeerView(owner=1)
    bus.subscribe(view.receive)
    bus.publish(_state(2, 1, claim=3))
    assert view.snapshot()[0] == []
    time.sleep(0.4)
    assert view.snapshot()[0][0].claim == 3
    with pytest.raises(ValueError):
        InProcessBus(loss=1.0)


def test_next_claim_round_trips_is_stamped_and_wakes_peers():
    s = _state(3, 7, claim=12, stamp=5, nxt=14, nstamp=9)
    assert decode(encode(s)) == s
    assert s.claims() == {12: (5, 3), 14: (9, 3)}
    # A state from an agent that knows no next claim still reads.
    old = encode(_state(3, 8, claim=12, stamp=5)).replace(b', "next_claim": null', b"")
    assert decode(old).next_claim is None
    with pytest.raises(ValueError, match="repeats claim"):
        _state(1, 1, claim=4, nxt=4)
    bus = InProcessBus()
    view = PeerView(owner=1)
    bus.subscribe(view.receive)
    woken = []
    view.on_change(lambda: woken.append(1))
    s1 = bus.publish(_state(2, 1, claim=5))
    s2 = bus.publish(_state(2, 2, claim=5, stamp=s1, nxt=6))  # the next claim is news
    peer = view.snapshot()[0][0]
    assert (peer.claim_stamp, peer.next_claim_stamp) == (s1, s2) and len(woken) == 2
    bus.publish(_state(2, 3, claim=5, stamp=s1, nxt=6, nstamp=s2))  # a beat
    assert len(woken) == 2


def test_earlier_claim_wins_on_either_claim():
    peers = [_state(2, 1, claim=5, stamp=3, nxt=6, nstamp=8)]
    # Held as current or as next task by the peer: the earlier key wins.
    assert beaten(5, (4, 1), peers) is peers[0]
    assert beaten(6, (9, 1), peers) is peers[0]
    assert beaten(6, (7, 1), peers) is None  # mine (7) is earlier than its next claim (8)
    assert beaten(5, (3, 3), peers) is peers[0]  # same stamp: the lower agent id wins
    assert beaten(5, (3, 1), peers) is None
    assert beaten(5, (3, 1), [_state(0, 1)]) is None  # no claims at all
    assert beaten(7, (1, 1), peers) is None


@settings(max_examples=25, deadline=None)
@given(
    agents=st.integers(2, 6),
    tasks=st.integers(2, 4),
    seed=st.integers(0, 10_000),
)
def test_racing_current_and_next_claims_leave_each_task_with_one_holder(agents, tasks, seed):
    # Each agent claims a current task, then (a lead decision) a next one, racing
    # the others; each checks both of its claims against both of everyone's.
    import random

    bus = InProcessBus()
    views = [PeerView(owner=a) for a in range(1, agents + 1)]
    for v in views:
        bus.subscribe(v.receive)
    rng = random.Random(seed)
    wanted = {a: rng.sample(range(tasks), 2) for a in range(1, agents + 1)}
    kept: dict[int, list[int]] = {}
    barrier = threading.Barrier(agents)

    def agent(a: int) -> None:
        cur, nxt = wanted[a]
        barrier.wait()
        s1 = bus.publish(_state(a, 1, claim=cur))
        s2 = bus.publish(_state(a, 2, claim=cur, stamp=s1, nxt=nxt))
        peers = views[a - 1].snapshot()[0]
        kept[a] = [
            task
            for task, key in ((cur, (s1, a)), (nxt, (s2, a)))
            if beaten(task, key, peers) is None
        ]

    threads = [threading.Thread(target=agent, args=(a,)) for a in range(1, agents + 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    held = [task for ks in kept.values() for task in ks]
    assert len(held) == len(set(held))  # no task kept twice, as current or next
    assert set(held) == {task for w in wanted.values() for task in w}  # every wanted one kept
