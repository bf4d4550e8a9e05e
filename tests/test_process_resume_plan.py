"""The agents' last states, as :mod:`uav_bridge.process_resume` rebuilds them from journals."""

from __future__ import annotations

import time

import pytest

from uav_bridge.journal import Journal, JournalError
from uav_bridge.process_resume import find_agent_journals, plan_swarm_resume

START = {"speedup": 60.0, "depot": [47.0, 8.0], "depot_km": [0.0, 0.0], "horizon_min": 90.0,
         "fleet": {"speed_km_min": 1.0, "range_km": 30.0, "capacity": 3}}  # fmt: skip


def _journal(path, vehicle: int, events) -> None:
    j = Journal(path)
    j.record("run_started", mission_min=0.0, vehicles=[vehicle], **START)
    for kind, minute, v, task, data in events:
        j.record(kind, mission_min=minute, vehicle=v, task=task, **data)
    j.close()


def test_each_agent_keeps_its_deliveries_open_claims_stamps_and_kits(tmp_path):
    # Agent 1 delivered 5 (heard by agent 2 too), had 6 as its claim and 7 next,
    # then 6 was delivered: 7 is its claim now. Agent 2 dropped 8 and claims 9.
    _journal(tmp_path / "run-agent1.journal", 1, [
        ("claim", 1.0, 1, 5, {"stamp": 3, "slot": "claim"}),
        ("delivered", 2.0, 1, 5, {"at": 2.0}),
        ("claim", 2.1, 1, 6, {"stamp": 7, "slot": "claim"}),
        ("claim", 2.5, 1, 7, {"stamp": 9, "slot": "next"}),
        ("delivered", 3.0, 1, 6, {"at": 3.0}),
        ("claim", 1.5, 2, 8, {"stamp": 4, "slot": "claim"}),
    ])  # fmt: skip
    _journal(tmp_path / "run-agent2.journal", 2, [
        ("delivered", 2.0, 1, 5, {"at": 2.0}),
        ("claim", 1.5, 2, 8, {"stamp": 4, "slot": "claim"}),
        ("claim_dropped", 2.0, 2, 8, {}),
        ("battery_swap", 2.2, 2, None, {}),
        ("claim", 2.4, 2, 9, {"stamp": 11, "slot": "claim"}),
    ])  # fmt: skip
    journals = find_agent_journals(tmp_path / "run.journal")
    assert [p.name for p in journals] == ["run-agent1.journal", "run-agent2.journal"]
    plan = plan_swarm_resume(journals)
    one, two = plan.states[1], plan.states[2]
    assert (one.claim, one.claim_stamp, one.next_claim) == (7, 9, None)
    assert [t for t, _ in one.delivered] == [5, 6]
    assert one.payload == 3 - 2 - 1  # capacity, less two kits released, less one promised
    # Agent 2's own journal says it dropped 8, though agent 1 heard only the claim.
    assert (two.claim, two.claim_stamp, two.delivered) == (9, 11, ())
    assert two.payload == 2
    assert plan.stamp == 11  # new claims are stamped after every old one
    # Minute 0 at the same wall time as before: minute 3 was a few seconds ago.
    assert abs(plan.mission_start - (time.time() - 3.0 * 60 / 60.0)) < 5.0


def test_a_swarm_whose_every_agent_ended_is_not_resumed(tmp_path):
    _journal(tmp_path / "run-agent1.journal", 1, [("run_ended", 9.0, None, None, {})])
    with pytest.raises(JournalError, match="every agent's run ended"):
        plan_swarm_resume(find_agent_journals(tmp_path / "run.journal"))
