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

from tests.test_agent_lead import _fly_to_first, _peer, _setup
from uav_bridge.peers import LOST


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
    now = agent.clock.now_min()
    bus.publish(replace(_peer(3, claim=1, stamp=1, seq=2), status=LOST, hold_until_min=now))
    time.sleep(0.05)  # mission time passes the end of the hold
    agent._step()
    assert agent.task == 1


def test_a_winner_that_drops_its_claim_reopens_the_task():
    bus, _vehicle, agent = _yielded()
    bus.publish(_peer(3, claim=None, stamp=0, seq=2))  # it yielded in turn, or chose again
    agent._step()
    assert agent.task == 1
