"""PeerView's shared, cached forms: one decode per message, arrays and books per change."""

from __future__ import annotations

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
        fresh: dict[int, tuple[int, float]] = {}
        for s in view.states.values():
            for tid, at in s.delivered:
                if tid not in fresh or at < fresh[tid][1]:
                    fresh[tid] = (s.agent, at)
        assert dict(view.delivered_map()) == fresh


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


def test_an_agent_flying_to_a_task_wants_only_news_of_its_tasks():
    from types import SimpleNamespace

    from uav_bridge.agent import Agent

    flying = SimpleNamespace(state="to_task", task=3, next_task=8)
    assert Agent._news_for_me(flying, _state(2, 1, claim=3))
    assert Agent._news_for_me(flying, _state(2, 1, delivered=((8, 5.0),)))
    assert not Agent._news_for_me(flying, _state(2, 1, claim=5, delivered=((6, 1.0),)))
    assert Agent._news_for_me(flying, (TaskNotice(9, 1.0, 1.0, 50.0),))  # new tasks: always
    idle = SimpleNamespace(state="idle", task=None, next_task=None)
    assert Agent._news_for_me(idle, _state(2, 1, claim=5))  # may free or take its options
