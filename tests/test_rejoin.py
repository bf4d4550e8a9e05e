"""A restarted agent's reconciliation (:mod:`uav_bridge.rejoin`), step by step.

The agent and its bus are real; the vehicle is test_agent_lead's scripted one,
flying a mission to tasks 1 then 2 that its previous agent process uploaded.
The end-to-end case, with real processes on stubs, is test_agent_restart.py.
"""

from __future__ import annotations

from dataclasses import replace

from tests.test_agent_lead import DEPOT, FRAME, ScriptedVehicle, _peer, _setup
from uav_bridge.mission_items import build_mission
from uav_bridge.peers import ACTIVE, PeerState
from uav_bridge.rejoin import releases_on_board, take_over_flight

TASKS = [(1, 2.0, 0.0), (2, 2.0, 1.5)]


class FlyingVehicle(ScriptedVehicle):
    """In the air in mission mode, its mission on board to tasks 1 then 2."""

    def __init__(self, current: int) -> None:
        super().__init__()
        points = [tuple(float(v) for v in FRAME.to_wgs84(x, y)) for _, x, y in TASKS]
        self.mission = build_mission(
            points, autopilot="px4", depot=DEPOT, task_ids=[1, 2], on_ground=False
        )
        self.place(1.0, 0.5)
        self.telemetry = replace(self.telemetry, mode="MISSION", mission_current=current)

    def download_mission(self, **_):
        return list(self.mission.items)


def _own(**kw) -> PeerState:
    """The previous process's last state: tasks 1 and 2 claimed (stamps 7 and 9)."""
    base = dict(claim=1, claim_stamp=7, next_claim=2, next_claim_stamp=9)
    return PeerState(1, 40, ACTIVE, 2.0, 1.5, 8.0, 90.0, 1, **{**base, **kw})


def _agent(current: int):
    bus, ground, _, agent = _setup(TASKS)
    agent.vehicle = vehicle = FlyingVehicle(current)
    return bus, ground, vehicle, agent


def test_the_release_items_on_board_are_matched_to_their_tasks_by_place():
    vehicle = FlyingVehicle(0)
    where = {t: tuple(float(v) for v in FRAME.to_wgs84(x, y)) for t, x, y in TASKS}
    got = releases_on_board(vehicle.mission.items, 211, where)
    assert got == dict(vehicle.mission.release_seq)
    far = {1: tuple(float(v) for v in FRAME.to_wgs84(2.0, 0.05))}  # 50 m off: not it
    assert releases_on_board(vehicle.mission.items, 211, far) == {}


def test_a_release_past_is_booked_once_and_the_next_task_adopted_with_its_old_stamp():
    _, ground, vehicle, agent = _agent(current=0)
    r1, r2 = sorted(vehicle.mission.release_seq)
    agent.vehicle.telemetry = replace(vehicle.telemetry, mission_current=r1 + 1)
    take_over_flight(agent, _own())
    assert [t for t, _ in agent.delivered] == [1] and agent.delivered[0][1] <= 8.0
    assert agent.task == 2 and agent.next_task is None and agent.claim_stamp == 9
    assert agent.state == "to_task" and agent.flight.release == r2
    assert ground.states[1].claim == 2 and ground.states[1].claim_stamp == 9
    assert ground.delivered()[1][0] == 1
    assert agent.payload == 2  # its last count (1 after both) plus the one still ahead


def test_a_release_its_last_state_counted_is_not_booked_again():
    _, _, vehicle, agent = _agent(current=0)
    r1, _ = sorted(vehicle.mission.release_seq)
    vehicle.telemetry = replace(vehicle.telemetry, mission_current=r1 + 1)
    agent.delivered = [(1, 5.0)]
    # Published between the delivery and the claim's update (a beat): 1 in both.
    take_over_flight(agent, _own(delivered=((1, 5.0),)))
    assert agent.delivered == [(1, 5.0)] and agent.stops == []
    assert agent.task == 2 and agent.claim_stamp == 9


def test_a_task_a_live_peer_claimed_since_is_not_adopted():
    bus, _, _, agent = _agent(current=0)
    bus.publish(_peer(2, claim=1, stamp=30))  # its hold ran out; a peer took task 1
    take_over_flight(agent, _own(next_claim=None))
    assert agent.task is None and agent.flight is None and agent.delivered == []
    assert any("task 1 still ahead on board, not adopted (claimed by vehicle 2" in e
               for e in agent.events), agent.events  # fmt: skip


def test_a_vehicle_out_of_its_mission_mode_is_not_reconciled():
    # Diverted (a take-over the kill cut short) or in RTL: its index says nothing.
    _, _, vehicle, agent = _agent(current=0)
    r1, _ = sorted(vehicle.mission.release_seq)
    vehicle.telemetry = replace(vehicle.telemetry, mode="GUIDED", mission_current=r1 + 1)
    take_over_flight(agent, _own())
    assert agent.delivered == [] and agent.task is None and agent.flight is None
    assert any("its vehicle in GUIDED, not flying a mission" in e for e in agent.events)


def test_nothing_to_reconcile_without_a_last_state_or_claims():
    _, _, _, agent = _agent(current=3)
    take_over_flight(agent, None)
    take_over_flight(agent, _own(claim=None, claim_stamp=0, next_claim=None))
    assert agent.delivered == [] and agent.task is None and agent.events == []
