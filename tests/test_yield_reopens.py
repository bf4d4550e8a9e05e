"""A task yielded to a peer's earlier claim is closed only while that claim holds.

The agent and the peer bus are the real ones, the vehicle the scripted stand-in
of test_agent_lead.py. A yield used to exclude the task for good: when the winner
later gave it up (its vehicle silent past the hold, so the task handed back), the
agent that had yielded it never took it again, and a victim was left unserved
although a vehicle was free (seen on stub vehicles under load, where two agents
claim the only task at once).
"""

from __future__ import annotations

import time
from dataclasses import replace

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_agent_lead import _fly_to_first, _peer, _setup
from uav_bridge.peers import ACTIVE, LOST


def _yielded():
    bus, _ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish(_peer(3, claim=1, stamp=1))  # earlier than the agent's own claim
    agent._step()
    assert agent.yields == 1 and agent.task is None
    vehicle.place(0.0, 0.0, on_ground=True)  # flown home, landed
    agent._step()
    return bus, vehicle, agent


def test_the_task_stays_closed_while_the_winner_holds_it():
    bus, vehicle, agent = _yielded()
    uploads = len(vehicle.uploads)
    for _ in range(3):
        agent._step()
    assert agent.task is None and len(vehicle.uploads) == uploads
    # The winner's vehicle silent: its claim held until its expected arrival.
    now = agent.clock.now_min()
    bus.publish(replace(_peer(3, claim=1, stamp=1, seq=2), status=LOST, hold_until_min=now + 60))
    agent._step()
    assert agent.task is None and len(vehicle.uploads) == uploads


def test_a_task_the_winner_hands_back_is_taken_again():
    bus, vehicle, agent = _yielded()
    now = agent.clock.now_min()
    bus.publish(replace(_peer(3, claim=1, stamp=1, seq=2), status=LOST, hold_until_min=now + 60))
    agent._step()
    assert agent.task is None
    # No word by the end of the hold: the winner's agent hands the task back.
    bus.publish(replace(_peer(3, seq=3), status=LOST))
    agent._step()
    assert agent.task == 1
    assert list(vehicle.uploads[-1].release_seq.values()) == [1]


def test_a_hold_that_runs_out_reopens_the_task_with_no_word_from_the_winner():
    # The winner's process gone too: nobody says the hold ran out, the clock does.
    bus, _vehicle, agent = _yielded()
    until = agent.clock.now_min() + 0.1 / 60  # a hold of 0.1 s (the clock runs at 1x)
    bus.publish(replace(_peer(3, claim=1, stamp=1, seq=2), status=LOST, hold_until_min=until))
    agent._step()
    assert agent.task is None  # held
    time.sleep(0.15)  # mission time passes the end of the hold; no message says so
    agent._step()
    assert agent.task == 1


def test_a_winner_that_drops_its_claim_reopens_the_task():
    bus, _vehicle, agent = _yielded()
    bus.publish(_peer(3, claim=None, stamp=0, seq=2))  # it yielded in turn, or chose again
    agent._step()
    assert agent.task == 1


# Whatever its peers do (claim, drop, go silent with a hold that lasts or has run
# out, come back, deliver), an agent claims only a task that is free (no delivery
# heard of, no active peer's claim, no lost peer's hold still running), and an
# agent idle at the depot claims one whenever one is free: also a task it yielded
# to a peer's earlier claim before (every peer claim here is stamped earlier than
# the agent's). The peers carry no kits (payload 0), so the matching has one row,
# the agent's: a free task is its to take.
_EVENTS = st.lists(
    st.tuples(
        st.sampled_from([3, 4]),
        st.sampled_from(["claim", "next", "drop", "held", "expired", "deliver", "back"]),
        st.sampled_from([1, 2, 3]),
    ),
    min_size=1,
    max_size=16,
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_EVENTS)
def test_an_agent_claims_only_free_tasks_and_an_idle_one_takes_any_free_task(events):
    bus, _ground, vehicle, agent = _setup([(1, 2.0, 0.0), (2, 0.0, 2.5), (3, -1.5, 1.0)])
    peers = {a: {"seq": 0, "claim": None, "next": None, "status": ACTIVE, "until": None,
                 "delivered": ()} for a in (3, 4)}  # fmt: skip
    peers[4]["claim"] = 2  # one task claimed from the start
    for a in peers:
        _publish(bus, a, peers[a], agent.clock.now_min())
    mine = None
    for a, kind, tid in [(3, "back", 1), *events]:
        s, now = peers[a], agent.clock.now_min()
        if kind in ("claim", "next"):
            s["claim" if kind == "claim" else "next"] = tid
            if s["claim"] == s["next"]:
                s["next"] = None
            s["status"], s["until"] = ACTIVE, None
        elif kind == "drop":
            s["claim"] = s["next"] = None
        elif kind in ("held", "expired"):
            s["status"], s["until"] = LOST, now + (60.0 if kind == "held" else -1.0)
        elif kind == "deliver" and tid != agent.task:
            s["delivered"] = (*s["delivered"], (tid, now))
            s["claim"] = None if s["claim"] == tid else s["claim"]
            s["next"] = None if s["next"] == tid else s["next"]
        elif kind == "back":
            s["status"], s["until"] = ACTIVE, None
        _publish(bus, a, s, now)
        free = _free({1, 2, 3}, peers.values(), agent.clock.now_min())
        agent._step()  # a claim that beats the agent's own: it yields (in flight)
        if agent.state == "returning":  # nothing else free: flown home, landed
            vehicle.place(0.0, 0.0, on_ground=True)
            agent._step()
        if agent.task is not None and agent.task != mine:
            assert agent.task in free, (agent.task, peers, agent.events)
            vehicle.place(0.3, 0.0)  # on its way
        mine = agent.task
        if agent.state == "idle":
            assert agent.task is None and not free, (free, peers, agent.events)


def _publish(bus, agent_id: int, s: dict, now: float) -> None:
    s["seq"] += 1
    bus.publish(
        replace(
            _peer(agent_id, claim=s["claim"], next_claim=s["next"], stamp=1, seq=s["seq"]),
            payload=0,
            status=s["status"],
            hold_until_min=s["until"],
            delivered=s["delivered"],
        )
    )


def _free(tasks: set[int], peers, now: float) -> set[int]:
    taken = set()
    for s in peers:
        taken |= {tid for tid, _ in s["delivered"]}
        holds = s["status"] == ACTIVE or (s["until"] is not None and now <= s["until"])
        if holds:
            taken |= {s["claim"], s["next"]} - {None}
    return tasks - taken
