"""PeerView's shared, cached forms: one decode per message, arrays and books per change."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_bridge.peers import ACTIVE, InProcessBus, PeerState, PeerView, TaskNotice, encode


def _state(agent: int, seq: int, delivered=(), claim=None) -> PeerState:
    return PeerState(agent, seq, ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=claim, delivered=delivered)


def test_every_view_holds_the_one_decoded_message():
    bus = InProcessBus()
    views = [PeerView(k) for k in (1, 2, 3)]
    for v in views:
        bus.subscribe(v.receive)
    bus.publish(_state(9, 1, claim=4))
    held = [v.states[9] for v in views]
    assert held[0].claim == 4 and held[0].claim_stamp == 1
    assert held[0] is held[1] is held[2]  # decoded once, shared: it is frozen


def test_a_snapshot_does_not_change_when_tasks_arrive_later():
    bus = InProcessBus()
    view = PeerView(1)
    bus.subscribe(view.receive)
    bus.publish([TaskNotice(1, 1.0, 2.0, 30.0)])
    _, _, before = view.snapshot()
    first = view.task_arrays()
    bus.publish([TaskNotice(2, 3.0, 4.0, 60.0, 5.0), TaskNotice(1, 9.0, 9.0, 9.0)])
    _, _, after = view.snapshot()
    assert list(before) == [1] and list(after) == [1, 2]
    assert after[1] == TaskNotice(1, 1.0, 2.0, 30.0)  # the first notice of a task stands
    assert first.ids.tolist() == [1]
    arrays = view.task_arrays()
    assert arrays.ids.tolist() == [1, 2]
    assert arrays.xy.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    assert arrays.deadline_min.tolist() == [30.0, 60.0]
    assert arrays.release_min.tolist() == [0.0, 5.0]
    assert view.task_arrays() is arrays  # built once per change


def test_delivered_books_follow_every_change_and_cannot_be_written():
    view = PeerView(1)
    bus = InProcessBus()
    bus.subscribe(view.receive)
    bus.publish(_state(2, 1, delivered=((7, 3.0),)))
    books = view.delivered_map()
    with pytest.raises(TypeError):
        books[8] = (2, 1.0)  # type: ignore[index]
    bus.publish(_state(3, 1, delivered=((7, 2.0), (8, 4.0))))
    assert dict(view.delivered_map()) == {7: (3, 2.0), 8: (3, 4.0)}
    copy = view.delivered()
    copy[99] = (1, 0.0)  # the public copy is the caller's own
    assert 99 not in view.delivered_map()
    view.lose(3, 1.0)  # a lost peer's deliveries still count
    assert dict(view.delivered_map()) == {7: (3, 2.0), 8: (3, 4.0)}


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(2, 5),
            st.lists(st.tuples(st.integers(0, 20), st.floats(0, 100)), max_size=4),
        ),
        max_size=25,
    )
)
def test_cached_books_equal_a_fresh_count(messages):
    view = PeerView(1)
    seqs: dict[int, int] = {}
    for agent, delivered in messages:
        seqs[agent] = seqs.get(agent, 0) + 1
        view.receive(encode(_state(agent, seqs[agent], tuple(delivered))))
        assert dict(view.delivered_map()) == _fresh_books(view)


def _fresh_books(view: PeerView) -> dict[int, tuple[int, float]]:
    """The books counted afresh: each task's earliest delivery, the lower agent
    id's of two at one minute."""
    fresh: dict[int, tuple[int, float]] = {}
    for s in view.states.values():
        for tid, at in s.delivered:
            if tid not in fresh or (at, s.agent) < (fresh[tid][1], fresh[tid][0]):
                fresh[tid] = (s.agent, at)
    return fresh


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(2, 5),
            st.lists(st.tuples(st.integers(0, 8), st.sampled_from([0.0, 1.0, 2.5])), max_size=2),
            st.booleans(),
        ),
        max_size=30,
    )
)
def test_books_kept_from_growing_lists_equal_a_fresh_count(messages):
    # As agents publish: each state repeats the agent's earlier deliveries and adds
    # some (now and then a restart starts a new list); ties at one minute are common.
    view = PeerView(1)
    seqs: dict[int, int] = {}
    lists: dict[int, tuple] = {}
    for agent, added, restart in messages:
        seqs[agent] = seqs.get(agent, 0) + 1
        lists[agent] = (() if restart else lists.get(agent, ())) + tuple(added)
        view.receive(encode(_state(agent, seqs[agent], lists[agent])))
        fresh = _fresh_books(view)
        # The agents' forms first (read at every step, so a stale cache shows)...
        assert sorted(view.delivered_ids().tolist()) == sorted(fresh)
        assert all(view.delivery_of(t) == fresh[t] and view.was_delivered(t) for t in fresh)
        assert view.delivery_of(99) is None and not view.was_delivered(99)
        assert dict(view.delivered_map()) == fresh  # ...then the ground station's


def test_books_handed_out_do_not_change_with_later_deliveries():
    view = PeerView(1)
    view.receive(encode(_state(2, 1, delivered=((7, 3.0),))))
    before = view.delivered_map()
    view.receive(encode(_state(2, 2, delivered=((7, 3.0), (8, 4.0)))))
    view.receive(encode(_state(3, 1, delivered=((7, 1.0),))))
    assert dict(before) == {7: (2, 3.0)}
    assert dict(view.delivered_map()) == {7: (3, 1.0), 8: (2, 4.0)}


def test_delivered_ids_handed_out_do_not_change_and_cannot_be_written():
    view = PeerView(1)
    assert view.delivered_ids().tolist() == []
    view.receive(encode(_state(2, 1, delivered=((7, 3.0),))))
    ids = view.delivered_ids()
    assert view.delivered_ids() is ids  # kept until the next delivery
    with pytest.raises(ValueError):
        ids[0] = 8
    view.receive(encode(_state(2, 2, delivered=((7, 3.0), (8, 4.0)))))
    assert ids.tolist() == [7] and sorted(view.delivered_ids().tolist()) == [7, 8]


def test_task_arrays_of_an_empty_view():
    a = PeerView(1).task_arrays()
    assert a.ids.shape == (0,) and a.xy.shape == (0, 2) and a.ids.dtype == np.int64


def test_a_listener_is_woken_only_for_the_news_it_wants_and_always_for_a_lost_peer():
    view = PeerView(1)
    calls: list[str] = []
    view.on_change(lambda: calls.append("all"))
    view.on_change(lambda: calls.append("mine"), wants=lambda m: 4 in getattr(m, "claims", dict)())
    view.receive(encode(_state(2, 1, claim=3)))
    view.receive(encode(_state(3, 1, claim=4)))
    assert calls == ["all", "all", "mine"]
    calls.clear()
    view.lose(2, 1.0)
    assert sorted(calls) == ["all", "mine"]


def test_an_agent_flying_to_a_task_wants_only_news_of_its_tasks_and_one_flying_home_none():
    from types import SimpleNamespace

    from uav_bridge.agent import Agent

    view = PeerView(1)
    flying = SimpleNamespace(state="to_task", task=3, next_task=8, view=view)
    assert Agent._news_for_me(flying, _state(2, 1, claim=3))
    # as on the bus: the view books a message before it calls its listeners
    other = _state(2, 2, claim=5, delivered=((6, 1.0),))
    view.receive(encode(other))
    assert not Agent._news_for_me(flying, other)
    mine = _state(4, 1, delivered=((8, 5.0),))
    view.receive(encode(mine))
    assert Agent._news_for_me(flying, mine)
    alone = SimpleNamespace(state="to_task", task=3, next_task=None, view=PeerView(1))
    assert not Agent._news_for_me(alone, _state(2, 1))  # no claim is not a claim of its None
    assert Agent._news_for_me(flying, (TaskNotice(9, 1.0, 1.0, 50.0),))  # new tasks: always
    idle = SimpleNamespace(state="idle", task=None, next_task=None)
    assert Agent._news_for_me(idle, _state(2, 1, claim=5))  # may free or take its options
    # flying home it decides at the depot, from the view as it is then: nothing wakes it
    home = SimpleNamespace(state="returning", task=None, next_task=None, view=view)
    assert not Agent._news_for_me(home, _state(2, 3, claim=5))
    assert not Agent._news_for_me(home, (TaskNotice(9, 1.0, 1.0, 50.0),))


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(2, 5),
            st.one_of(st.none(), st.integers(0, 4)),
            st.one_of(st.none(), st.integers(0, 4)),
            st.sampled_from(["state", "stale", "lost"]),
        ),
        max_size=40,
    )
)
def test_claimers_kept_from_every_change_equal_a_fresh_scan(messages):
    # The claim index is kept message by message; claimers() must say what a scan
    # of the active peers' states says, through re-claims, stale (older) states,
    # and peers lost.
    view = PeerView(1)
    seqs: dict[int, int] = {}
    for agent, claim, next_claim, kind in messages:
        if kind == "lost":
            view.lose(agent, 1.0)
            continue
        if next_claim == claim:
            next_claim = None
        seqs[agent] = seqs.get(agent, 0) + (1 if kind == "state" else 0)
        state = PeerState(
            agent, max(seqs[agent], 1), ACTIVE, 0.0, 0.0, 0.0, 50.0, 3,
            claim=claim, claim_stamp=1, next_claim=next_claim, next_claim_stamp=1,
        )  # fmt: skip
        view.receive(encode(state))
        active = view.snapshot()[0]
        for task in range(5):
            fresh = [s for s in active if task in (s.claim, s.next_claim)]
            assert view.claimers(task) == fresh


def test_a_repeated_state_reaches_the_views_as_a_beat_and_news_in_full():
    bus = InProcessBus()
    views = [PeerView(k, peer_timeout_s=0.2) for k in (1, 2)]
    for v in views:
        bus.subscribe(v.receive, heard=v.heard)
    recorded = []
    bus.subscribe(recorded.append)  # no `heard`: every message in full
    woken = []
    views[0].on_change(lambda: woken.append(1))
    bus.publish(_state(9, 1, claim=4))
    first = views[0].states[9]
    assert woken == [1]
    time.sleep(0.25)
    assert views[0].snapshot()[0] == []  # silent past its timeout
    # The same state again (as an agent sends it: with the stamp its claim got).
    bus.publish(replace(_state(9, 2, claim=4), claim_stamp=1))
    assert bus.beats == 1 and bus.messages == 2 and woken == [1]
    assert views[0].states[9] is first  # kept; only its time heard moved
    assert [s.agent for s in views[0].snapshot()[0]] == [9]  # alive again
    assert len(recorded) == 2  # a subscriber without `heard` got it in full
    late = PeerView(3)
    bus.subscribe(late.receive, heard=late.heard)
    bus.publish(replace(_state(9, 3, claim=4), claim_stamp=1))  # a view without 9's: in full
    assert late.states[9].seq == 3 and bus.beats == 2
    bus.publish(_state(9, 4, claim=5))  # news: in full, to everyone
    assert bus.beats == 2 and views[1].states[9].claim == 5 and woken == [1, 1]


def test_a_late_or_lossy_bus_sends_every_state_in_full():
    for bus in (InProcessBus(loss=0.01, seed=1), InProcessBus(latency_s=0.01)):
        view = PeerView(1)
        bus.subscribe(view.receive, heard=view.heard)
        for seq in (1, 2, 3):
            bus.publish(_state(9, seq))
        time.sleep(0.1)
        assert bus.beats == 0 and view.states[9].seq == 3
