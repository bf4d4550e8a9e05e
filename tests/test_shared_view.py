"""SharedView (one fold for the views of one in-process bus) against PeerView, its oracle."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from uav_bridge.peers import ACTIVE, RETIRED, InProcessBus, PeerState, PeerView, TaskNotice
from uav_bridge.shared_view import SharedView

AGENTS = (1, 2, 3, 4)


def _answers(view, tasks: range) -> dict:
    def states(ss):  # a beat moves no seq (InProcessBus._beat): content only
        return [replace(s, seq=0) for s in ss]

    active, gone, notices = view.snapshot()
    return {
        "active": states(active),
        "gone": states(gone),
        "notices": dict(notices),
        "version": view.version,
        "claimers": {t: states(view.claimers(t)) for t in tasks},
        "was_delivered": {t: view.was_delivered(t) for t in tasks},
        "delivery_of": {t: view.delivery_of(t) for t in tasks},
        "delivered": view.delivered(),
        "delivered_ids": sorted(view.delivered_ids().tolist()),
        "arrays": view.task_arrays().ids.tolist(),
    }


# One step: an agent publishes (claim, next claim, deliveries appended or the list
# restarted, status), the ground publishes tasks, or a peer is lost.
_step = st.one_of(
    st.tuples(
        st.just("state"),
        st.sampled_from(AGENTS),
        st.one_of(st.none(), st.integers(0, 5)),
        st.one_of(st.none(), st.integers(0, 5)),
        st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3)), max_size=2),
        st.booleans(),
        st.sampled_from((ACTIVE, ACTIVE, ACTIVE, RETIRED)),
    ),
    st.tuples(st.just("tasks"), st.lists(st.integers(0, 5), min_size=1, max_size=3)),
    st.tuples(st.just("lose"), st.sampled_from(AGENTS)),
)


_SAME = ("state", 1, None, None, [], False, ACTIVE)


@settings(max_examples=80, deadline=None)
@given(st.lists(_step, max_size=25))
# found in CI: a peer lost, then its state repeated; a beat kept it lost
@example([_SAME, _SAME, ("lose", 1), _SAME])
def test_every_answer_is_the_one_a_peer_view_of_the_same_owner_gives(steps):
    shared_bus, plain_bus = InProcessBus(), InProcessBus(loss=1e-12)  # loss: no sharing
    shared = {a: shared_bus.view(a) for a in AGENTS}
    plain = {a: plain_bus.view(a) for a in AGENTS}
    assert all(isinstance(v, SharedView) for v in shared.values())
    assert all(type(v) is PeerView for v in plain.values())
    woken = {(kind, a): 0 for kind in ("shared", "plain") for a in AGENTS}
    for kind, views in (("shared", shared), ("plain", plain)):
        for a, v in views.items():
            v.on_change(lambda k=(kind, a): woken.__setitem__(k, woken[k] + 1))
    seq = dict.fromkeys(AGENTS, 0)
    lists = {a: [] for a in AGENTS}
    for step in steps:
        if step[0] == "state":
            _, agent, claim, nxt, new, restart, status = step
            if nxt is not None and nxt == claim:
                nxt = None  # a PeerState refuses a next claim that repeats its claim
            if restart:
                lists[agent] = []
            lists[agent] = lists[agent] + [(t, float(m)) for t, m in new]
            seq[agent] += 1
            state = PeerState(
                agent,
                seq[agent],
                status,
                float(agent),
                0.0,
                1.0,
                50.0,
                2,
                claim=claim,
                claim_stamp=seq[agent] if claim is not None else 0,
                delivered=tuple(lists[agent]),
                next_claim=nxt,
                next_claim_stamp=seq[agent] if nxt is not None else 0,
            )
            for bus in (shared_bus, plain_bus):
                bus.publish(state)
        elif step[0] == "tasks":
            notices = [TaskNotice(t, float(t), 1.0, 60.0) for t in step[1]]
            for bus in (shared_bus, plain_bus):
                bus.publish(notices)
        else:
            for views in (shared, plain):
                for v in views.values():  # as each agent's _peer_lost does
                    v.lose(step[1], 5.0)
        for a in AGENTS:
            assert _answers(shared[a], range(6)) == _answers(plain[a], range(6)), (a, step)
            assert woken["shared", a] == woken["plain", a], (a, step)


def test_a_publish_is_folded_once_for_all_the_views():
    bus = InProcessBus()
    views = [bus.view(a) for a in range(1, 101)]
    folds = {id(v.fold) for v in views}
    assert len(folds) == 1
    calls = []
    fold = views[0].fold
    original = fold._fold
    fold._fold = lambda msg: calls.append(msg) or original(msg)
    bus.publish(PeerState(7, 1, ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=2))
    assert len(calls) == 1
    assert [s.agent for s in views[0].claimers(2)] == [7]
    assert views[6].claimers(2) == []  # agent 7's own claim is not its peer's
    ids = views[0].delivered_ids()
    assert isinstance(ids, np.ndarray) and not ids.flags.writeable
