"""The lead-point decision of one agent, step by step, against a scripted vehicle.

The vehicle here is a stand-in that records uploads and starts and lets the test
say where the vehicle is and which items it reported; the agent and the peer
bus are the real ones. The end-to-end behaviour over MAVLink on stub vehicles is
in test_live_lead.py.
"""

from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace

import pytest

from mission.geodesy import LocalFrame
from uav_bridge.agent import Agent, AgentConfig, MissionClock
from uav_bridge.battery import RangeModel
from uav_bridge.mission_check import check_mission
from uav_bridge.mission_protocol import MissionAckError
from uav_bridge.peers import ACTIVE, LOST, RETIRED, InProcessBus, PeerState, PeerView, TaskNotice
from uav_bridge.telemetry import Telemetry
from uav_bridge.vehicle import UploadReport

DEPOT = (47.3977, 8.5456)
FRAME = LocalFrame(*DEPOT)
SPEED = 40.0 / 60.0  # km per minute


class ScriptedVehicle:
    """Records what the agent asks; the test sets its telemetry and reports."""

    autopilot = "px4"

    def __init__(self, sysid: int = 1) -> None:
        self.sysid = sysid
        self.range_model = RangeModel(full_range_km=140.0, reserve_km=0.0)
        self.uploads: list = []
        self.starts: list[int] = []
        self.verify: list[bool] = []
        self.mission = None
        self.refuse = False
        self.during_upload = None  # called inside upload_mission (a report before the ACK)
        self.during_start = None  # called inside start_mission (a report before its ACK)
        self._callbacks: list = []
        self.tracker = SimpleNamespace(current_reports=0)
        self.telemetry = Telemetry(1, 1, "px4", 2, armed=False, landed_state="on_ground")
        self.place(0.0, 0.0, on_ground=True)

    def place(self, x_km: float, y_km: float, *, on_ground: bool = False) -> None:
        lat, lon = FRAME.to_wgs84(x_km, y_km)
        self.telemetry = replace(
            self.telemetry,
            lat=float(lat),
            lon=float(lon),
            armed=not on_ground,
            landed_state="on_ground" if on_ground else "in_air",
            battery_fraction=1.0,
            remaining_range_km=100.0,
        )

    def report(self, seq: int) -> None:
        for cb in self._callbacks:
            cb(seq)

    # The Vehicle interface the agent uses.
    def on_item_reached(self, cb) -> None:
        self._callbacks.append(cb)

    def on_statustext(self, cb) -> None:
        pass

    def on_change(self, cb) -> None:
        pass  # the tests step the agent themselves

    def reset_battery(self, percent: float = 100.0) -> None:
        self.telemetry = replace(self.telemetry, battery_fraction=percent / 100)

    def gripper(self, action: int) -> None:
        pass

    def check_mission(self, mission) -> None:
        check_mission(list(mission.items))  # as Vehicle.check_mission, with no home known

    def upload_mission(self, mission, *, verify: bool = True):
        if self.refuse:
            raise MissionAckError("vehicle 1: mission refused: MAV_MISSION_DENIED")
        start = time.perf_counter()
        if self.during_upload is not None:
            self.during_upload()
            self.during_upload = None
        self.uploads.append(mission)
        self.verify.append(verify)
        self.mission = mission
        return UploadReport(len(mission), 0, time.perf_counter() - start, verify)

    def start_mission(self, *, first: int = 0, **_) -> None:
        self.starts.append(first)
        if self.during_start is not None:
            self.during_start()
            self.during_start = None

    def set_current_item(self, seq: int) -> None:
        self.starts.append(("current", seq))

    def wait_mission_current(self, seq: int, timeout: float, since: int | None = None) -> bool:
        return self.starts[-1] == ("current", seq)

    def reposition(self, lat: float, lon: float, alt: float) -> None:
        self.starts.append(("reposition", round(lat * 1e7), round(lon * 1e7), len(self.uploads)))

    def set_mode(self, mode: str) -> None:
        self.starts.append(("mode", mode))

    def download_mission(self):
        return list(self.mission.items)

    def return_to_launch(self) -> None:
        pass


def _notice(tid: int, x: float, y: float) -> TaskNotice:
    return TaskNotice(tid, x, y, deadline_min=300.0)


def _setup(tasks, *, lead_min: float = 2.0, vehicle=None):
    bus = InProcessBus()
    ground = PeerView(0)
    bus.subscribe(ground.receive)
    vehicle = vehicle or ScriptedVehicle()
    agent = Agent(vehicle, bus, FRAME, MissionClock(1.0), AgentConfig(lead_min=lead_min))
    bus.publish([_notice(*t) for t in tasks])
    return bus, ground, vehicle, agent


def _fly_to_first(vehicle, agent, a=(1, 2.0, 0.0)) -> None:
    """From the depot the agent takes task `a` (the only one known yet)."""
    agent._step()  # starting -> idle at the depot -> decides
    assert agent.task == a[0] and agent.next_task is None
    assert list(vehicle.uploads[-1].release_seq.values()) == [a[0]]
    vehicle.place(0.5, 0.0)  # airborne, 1.5 km (2.25 min) from A: before the lead point
    agent._step()
    assert agent.next_task is None and len(vehicle.uploads) == 1


def _peer(agent_id: int, claim=None, next_claim=None, stamp: int = 0, seq: int = 1) -> PeerState:
    return PeerState(
        agent_id,
        seq,
        ACTIVE,
        -5.0,
        -5.0,
        0.0,
        100.0,
        3,
        claim=claim,
        claim_stamp=stamp,
        next_claim=next_claim,
        next_claim_stamp=stamp,
    )


def _lead_choice(peer_claims) -> tuple[ScriptedVehicle, Agent, PeerView]:
    # A at (2, 0); tasks 2 and 3 just past A, task 4 far away: Dec-MRTA's pick
    # from A is 2 or 3 unless both are held by a peer.
    bus, ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0), _notice(3, 2.6, 0.3), _notice(4, -6.0, 6.0)])
    if peer_claims:
        bus.publish(_peer(2, claim=2, next_claim=3))
    vehicle.place(1.0, 0.0)  # 1.0 km = 1.5 min from A: inside the 2-minute lead
    agent._step()
    return vehicle, agent, ground


def test_lead_point_decides_from_the_predicted_state_and_uploads_both():
    vehicle, agent, ground = _lead_choice(peer_claims=False)
    assert agent.task == 1 and agent.next_task in (2, 3)
    mission = vehicle.uploads[-1]
    assert list(mission.release_seq.values()) == [1, agent.next_task]
    # In flight: diverted first (no item of either mission runs during the upload),
    # the upload verified, then started at A's waypoint.
    assert vehicle.starts[-2][0] == "reposition" and vehicle.starts[-1] == 0
    assert vehicle.verify[-1] is True
    assert agent.lead_decisions == 1
    mine = ground.snapshot()[0][0]
    assert (mine.claim, mine.next_claim) == (1, agent.next_task)
    assert mine.next_claim_stamp > mine.claim_stamp > 0
    # Its next-free state is after B: at B, two kits spent.
    b = {2: (2.5, 0.0), 3: (2.6, 0.3)}[agent.next_task]
    assert (mine.x_km, mine.y_km) == pytest.approx(b)
    assert mine.payload == agent.cfg.capacity - 2


def test_no_lead_decision_until_the_vehicle_is_up():
    # A task near the depot is within the lead time at once. On the ground (the
    # take-off still to come) the mission would go up by the ground path, which
    # PX4 flies from its first item before the start that skips A: not yet.
    bus, _ground, vehicle, agent = _setup([(1, 0.5, 0.0)])
    agent._step()
    assert agent.task == 1 and len(vehicle.uploads) == 1
    bus.publish([_notice(2, 0.8, 0.0)])
    vehicle.place(0.0, 0.0, on_ground=True)  # armed at the depot, not up yet
    vehicle.telemetry = replace(vehicle.telemetry, armed=True)
    agent._step()
    assert agent.next_task is None and len(vehicle.uploads) == 1
    vehicle.place(0.1, 0.0)  # in the air, 0.4 km from task 1
    agent._step()
    assert agent.next_task == 2 and agent.lead_decisions == 1
    assert vehicle.starts[-2][0] == "reposition"  # the divert path


def test_a_release_reported_before_the_start_is_acknowledged_counts():
    # On a lossy link the start's ACK can come seconds after the vehicle set off:
    # a release reported meanwhile belongs to the new mission (nothing else runs
    # after the upload's ACK on the ground) and is booked, not flown again.
    _bus, ground, vehicle, agent = _setup([(1, 0.3, 0.0)])

    def fly_and_release():
        release = vehicle.uploads[-1].release_of(1)
        vehicle.report(release - 1)
        vehicle.report(release)

    vehicle.during_start = fly_and_release
    agent._step()  # decides task 1, uploads, starts: the release comes before the ACK
    vehicle.place(0.3, 0.0)
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1]
    assert 1 in ground.delivered()


def test_lead_point_excludes_both_claims_of_a_peer_and_its_own_task():
    vehicle, agent, _ = _lead_choice(peer_claims=True)
    assert agent.next_task == 4  # 2 and 3 held by peer 2 (claim, next claim); 1 is its own
    assert list(vehicle.uploads[-1].release_seq.values()) == [1, 4]


def test_lead_point_fires_once_and_not_without_a_lead_time():
    vehicle, agent, _ = _lead_choice(peer_claims=False)
    agent._step()
    agent._step()
    assert agent.lead_decisions == 1 and len(vehicle.uploads) == 2
    _bus, _, vehicle, agent = _setup([(1, 2.0, 0.0), (2, 2.5, 0.0)], lead_min=0.0)
    agent._step()
    vehicle.place(1.99, 0.0)
    agent._step()
    assert agent.next_task is None and len(vehicle.uploads) == 1
    with pytest.raises(ValueError, match="lead_min"):
        AgentConfig(lead_min=float("nan"))
    with pytest.raises(ValueError, match="lead_min"):
        AgentConfig(lead_min=-1.0)


def test_release_of_the_current_task_moves_on_to_the_next_without_an_upload():
    bus, ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 5.0, 0.0), _notice(3, 8.0, 0.0)])  # B 4.5 min past A
    vehicle.place(1.0, 0.0)
    agent._step()
    assert (agent.task, agent.next_task) == (1, 2)
    mission = vehicle.uploads[-1]
    release = {tid: seq for seq, tid in mission.release_seq.items()}
    vehicle.place(2.0, 0.0)
    vehicle.report(release[1])
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1]
    assert agent.task == 2 and agent.next_task is None
    assert len(vehicle.uploads) == 2  # nothing new on board: B was already there
    assert agent.release_gaps_s == [0.0]
    mine = ground.snapshot()[0][0]
    assert (mine.claim, mine.next_claim) == (2, None)
    vehicle.report(release[1])  # a repeated report of A's release changes nothing
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1]
    # B's lead point: the same again, [B, C] from here.
    vehicle.place(4.0, 0.0)
    agent._step()
    assert (agent.task, agent.next_task) == (2, 3)
    assert list(vehicle.uploads[-1].release_seq.values()) == [2, 3]
    assert agent.lead_decisions == 2
    vehicle.report(next(s for s, t in vehicle.uploads[-1].release_seq.items() if t == 2))
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1, 2] and agent.task == 3


def test_one_later_report_settles_both_tasks_when_the_first_is_lost():
    vehicle, agent, _ = _lead_choice(peer_claims=False)
    b = agent.next_task
    mission = vehicle.uploads[-1]
    release_b = next(s for s, t in mission.release_seq.items() if t == b)
    vehicle.report(release_b)  # A's release report lost; B's release implies A's
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1, b]


def test_a_peers_earlier_claim_on_the_next_task_is_yielded_and_a_new_one_decided():
    bus, ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0), _notice(3, 2.0, 2.0)])
    vehicle.place(1.0, 0.0)
    agent._step()
    assert agent.next_task == 2
    # Peer 3's claim on 2 was stamped earlier (it arrives late, as over a slow link).
    bus.publish(_peer(3, claim=2, stamp=1))
    agent._step()
    assert agent.yields == 1 and agent.task == 1
    # It decides again at once (still inside the lead time): 3 goes on board instead.
    assert agent.next_task == 3
    assert list(vehicle.uploads[-1].release_seq.values()) == [1, 3]
    mine = next(p for p in ground.snapshot()[0] if p.agent == 1)
    assert (mine.claim, mine.next_claim) == (1, 3)


def test_next_task_yielded_with_none_left_uploads_the_depot_mission_at_the_release():
    bus, _ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.place(1.0, 0.0)
    agent._step()
    assert agent.next_task == 2
    bus.publish(_peer(3, next_claim=2, stamp=1))  # earlier, as its next claim
    agent._step()
    assert agent.next_task is None and agent.flight.stale
    uploads = len(vehicle.uploads)
    vehicle.report(1)  # A's release in [A, release, 2, release, depot, land]
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1]
    # The mission on board still goes to task 2: it is replaced by the way home.
    assert len(vehicle.uploads) == uploads + 1
    assert vehicle.uploads[-1].release_seq == {} and agent.state == "returning"


def test_a_peers_earlier_claim_on_the_current_task_skips_to_the_next():
    vehicle, agent, ground = _lead_choice(peer_claims=False)
    b = agent.next_task
    bus = agent.bus
    bus.publish(_peer(3, claim=1, stamp=1))
    agent._step()
    assert agent.task == b and agent.next_task is None and agent.yields == 1
    assert list(vehicle.uploads[-1].release_seq.values()) == [b]
    mine = next(p for p in ground.snapshot()[0] if p.agent == 1)
    assert (mine.claim, mine.next_claim) == (b, None)


def test_release_reported_during_the_upload_counts_and_the_new_mission_starts_at_b():
    bus, _ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    old = vehicle.uploads[-1]
    old_release = next(iter(old.release_seq))
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.place(1.0, 0.0)
    # The old mission's release of A is reported while [A, B] goes up.
    vehicle.during_upload = lambda: vehicle.report(old_release)
    agent._step()
    new = vehicle.uploads[-1]
    release = {tid: seq for seq, tid in new.release_seq.items()}
    assert [tid for tid, _ in agent.delivered] == [1]
    assert agent.task == 2 and agent.lead_races == 1
    assert vehicle.starts[-1] == release[1] + 1  # B's waypoint, past A's items
    # If the vehicle released over A again anyway, that is no second delivery.
    vehicle.report(release[1])
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1]
    assert agent.double_releases == 1 and agent.task == 2
    vehicle.report(release[2])
    agent._step()
    assert [tid for tid, _ in agent.delivered] == [1, 2]


def test_refused_lead_upload_hands_both_tasks_back():
    bus, ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.refuse = True
    vehicle.place(1.0, 0.0)
    agent._step()
    assert agent.state == "retired" and agent.task is None and agent.next_task is None
    mine = ground.snapshot()[1][0]
    assert mine.status == RETIRED and mine.claim is None and mine.next_claim is None
    assert "handed back" in agent.events[-1] and "[1, 2]" in agent.events[-1]


def test_a_mission_that_never_takes_off_hands_both_tasks_back_and_flies_again(monkeypatch):
    # A slow, lossy upload outlasts the old mission: the vehicle has landed at the
    # depot by the ACK, and the [A, B] mission (no take-off) leaves it there.
    bus, _, vehicle, agent = _setup([(1, 2.0, 0.0)])
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.place(1.0, 0.0)  # inside the lead

    def land():  # and the start arms it again on the ground
        vehicle.place(0.0, 0.0, on_ground=True)
        vehicle.telemetry = replace(vehicle.telemetry, armed=True)

    vehicle.during_upload = land
    agent._step()
    assert (agent.task, agent.next_task) == (1, 2) and len(vehicle.uploads) == 2
    agent._step()  # within the grace: a start from the ground may still be coming
    assert (agent.state, agent.task, agent.next_task) == ("to_task", 1, 2)
    monkeypatch.setattr(agent, "cfg", replace(agent.cfg, start_grace_s=0.0))
    agent._step()
    assert any("not taking off" in e and "handed back" in e for e in agent.events)
    # back in the pool, and decided again from the ground: a mission with a take-off
    assert agent.state == "to_task" and agent.task in (1, 2) and len(vehicle.uploads) == 3
    assert vehicle.uploads[-1].items[0].command == 22  # MAV_CMD_NAV_TAKEOFF


class _LandsBeforeTheDivert(ScriptedVehicle):
    """The vehicle released A, flew home and landed before the lead point's divert
    came (speedup 200, 20 % loss); A's release reports were lost. It refuses the
    divert as PX4 does, and answers a request for MISSION_CURRENT with its item
    now (`current`)."""

    def __init__(self) -> None:
        super().__init__()
        self.current: int | None = None
        self.tracker = SimpleNamespace(current_reports=0, snapshot=lambda: self.telemetry)

    def reposition(self, lat: float, lon: float, alt: float) -> None:
        from uav_bridge.vehicle import CommandError

        self.starts.append("reposition refused")
        self.place(0.0, 0.0, on_ground=True)  # disarmed at the depot
        raise CommandError("vehicle 1: MAV_CMD_DO_REPOSITION refused: MAV_RESULT_DENIED", 2)

    def request_message(self, msg_id: int) -> None:
        self.telemetry = replace(self.telemetry, mission_current=self.current)
        self.tracker.current_reports += 1

    def wait_mission_current(self, seq: int, timeout: float, since: int | None = None) -> bool:
        return True  # started where asked (what is tested is what was uploaded)


@pytest.mark.parametrize("released", [True, False])
def test_a_vehicle_landed_before_the_lead_divert_flies_nothing_built_for_the_air(released):
    # Seen at 20 % loss: the lead mission [A, release, B, ...] (no take-off) went
    # up to a vehicle that had landed meanwhile; PX4 armed in AUTO.MISSION and flew
    # it from A, a second kit there. Now nothing goes up; B is handed back, A is
    # settled from the vehicle's MISSION_CURRENT, and the agent decides again
    # from the ground, with a take-off.
    bus, ground, vehicle, agent = _setup([(1, 2.0, 0.0)], vehicle=_LandsBeforeTheDivert())
    _fly_to_first(vehicle, agent)
    old = vehicle.uploads[-1]
    # Landed through the old mission's land item, or (not released) short of A.
    vehicle.current = len(old.items) - 1 if released else old.release_of(1) - 1
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.place(1.0, 0.0)  # inside the lead
    agent._step()
    assert len(vehicle.uploads) == 1 and "reposition refused" in vehicle.starts
    assert agent.next_task is None
    mine = ground.snapshot()[0][0]
    assert mine.next_claim is None
    assert [tid for tid, _ in agent.delivered] == ([1] if released else [])
    agent._step()  # landed at the depot: idle; A handed back if it was not released
    assert agent.state in ("idle", "to_task")
    if not released:
        assert any("without a report of task 1 released; handed back" in e for e in agent.events)
    for _ in range(3):
        agent._step()
    # Decided again from the ground: a mission with a take-off, never A twice.
    assert len(vehicle.uploads) == 2 and vehicle.uploads[-1].items[0].command == 22
    flown = set(vehicle.uploads[-1].release_seq.values())
    assert flown == ({2} if released else {1}) or (not released and 1 in flown)


@pytest.mark.parametrize("upload_s, fires", [(0.0, False), (0.2, True)])
def test_slow_uploads_move_the_lead_point_earlier(upload_s, fires):
    # At speedup 300 a 0.2 s upload is a mission minute: with a 2-minute lead the
    # agent decides 3 minutes out, so the mission with B is on board in time.
    import time as _time

    bus = InProcessBus()
    vehicle = ScriptedVehicle()
    agent = Agent(vehicle, bus, FRAME, MissionClock(300.0), AgentConfig(lead_min=2.0))
    bus.publish([_notice(1, 2.0, 0.0), _notice(2, 2.5, 0.0)])
    vehicle.during_upload = lambda: _time.sleep(upload_s)
    agent._step()  # from the depot to task 1 (the nearer one), a slow or fast upload
    assert agent.task == 1 and len(vehicle.uploads) == 1
    vehicle.place(0.3, 0.0)  # 1.7 km = 2.55 min from task 1: outside the bare lead
    agent._step()
    assert (agent.next_task is not None) is fires
    assert len(vehicle.uploads) == (2 if fires else 1)


def test_lost_vehicle_holds_both_tasks_until_expected_there_then_hands_them_back():
    # Silent, it still flies the mission [A, release, B, release, depot, land] on
    # board: peers may not take A or B before it is expected there plus the margin.
    vehicle, agent, ground = _lead_choice(peer_claims=False)
    a, b = agent.task, agent.next_task
    assert b is not None
    vehicle.telemetry = replace(vehicle.telemetry, lost=True, last_heartbeat=1.0)
    agent._step()
    mine = ground.snapshot()[1][0]
    assert mine.status == LOST and (mine.claim, mine.next_claim) == (a, b)
    now = agent.clock.now_min()
    # 1 km to A at 40 km/h, then the service time and the leg A-B, plus 5 minutes.
    assert mine.hold_until_min > now + 1.5 + 5.0 and mine.holds_at(now)
    assert "holds task" in agent.events[-1] and "handed back" not in agent.events[-1]
    agent.clock.start -= (mine.hold_until_min - now + 0.1) * 60.0  # speedup 1
    agent._step()
    mine = ground.snapshot()[1][0]
    assert mine.claim is None and mine.next_claim is None and not mine.holds_at(now)
    assert agent.task is None and agent.next_task is None
    assert sum("handed back: no word" in e for e in agent.events) == 2


def test_lost_vehicle_that_was_not_flying_to_a_task_holds_nothing():
    _, ground, vehicle, agent = _setup([(1, 2.0, 0.0)])
    vehicle.telemetry = replace(vehicle.telemetry, lost=True, last_heartbeat=1.0)
    agent._step()
    mine = ground.snapshot()[1][0]
    assert mine.status == LOST and mine.claim is None and mine.hold_until_min is None


def test_ardupilot_is_diverted_before_the_upload_and_resumed_at_the_new_item():
    # ArduPilot writes an in-flight upload item by item at its current index
    # (a release written there runs): the vehicle is diverted to A in GUIDED
    # first, then the new mission is made current at A's waypoint and resumed.
    bus, _, vehicle, agent = _setup([(1, 2.0, 0.0)])
    vehicle.autopilot = "ardupilot"
    _fly_to_first(vehicle, agent)
    bus.publish([_notice(2, 2.5, 0.0)])
    vehicle.place(1.0, 0.0)
    agent._step()
    mission = vehicle.uploads[-1]
    release = {tid: seq for seq, tid in mission.release_seq.items()}
    assert mission.items[0].seq == 0 and release[1] == 2  # seq 0 is ArduPilot's home
    a_wp = mission.items[release[1] - 1]
    diverted = ("reposition", a_wp.x, a_wp.y, len(vehicle.uploads) - 1)
    assert vehicle.starts[-3:] == [diverted, ("current", a_wp.seq), ("mode", "AUTO")]


def test_an_idle_agent_with_nothing_feasible_decides_again_only_when_a_task_opens():
    # Tasks 1-3 are 80 km out: beyond the 100 km of range there and back. A peer's
    # claims and deliveries only take tasks away, so they leave it idle without a
    # decision; a task that opens (handed back, or new) is decided on.
    bus, _, vehicle, agent = _setup([(1, 80.0, 0.0), (2, 81.0, 0.0), (3, 82.0, 0.0)])
    peer = PeerState(7, 1, ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=2)
    bus.publish(peer)
    agent._step()
    assert agent.state == "idle" and agent.task is None
    decided = len(agent.decision_ms)
    assert decided >= 1
    bus.publish(replace(peer, seq=2, next_claim=3))
    agent._step()
    bus.publish(replace(peer, seq=3, delivered=((3, 2.0),)))  # 3 delivered, 2 still held
    agent._step()
    assert len(agent.decision_ms) == decided and vehicle.uploads == []
    bus.publish(replace(peer, seq=4, claim=None, delivered=((3, 2.0),)))  # 2 handed back
    agent._step()
    assert len(agent.decision_ms) == decided + 1 and vehicle.uploads == []  # still too far
    bus.publish([_notice(4, 2.0, 0.0)])
    agent._step()
    assert agent.task == 4 and len(vehicle.uploads) == 1
