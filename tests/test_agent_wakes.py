"""When an agent steps (uav_bridge.agent_wakes): on its vehicle's turning points and at
the times it knows of, not on a 20 Hz clock."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.test_agent_lead import FRAME, ScriptedVehicle, _notice
from uav_bridge import agent_wakes
from uav_bridge.agent import Agent, AgentConfig, MissionClock
from uav_bridge.demo import DemoOptions, run_demo
from uav_bridge.peers import InProcessBus, PeerView, TaskNotice
from uav_bridge.telemetry import TelemetryTracker

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
SPEED = 40.0 / 60.0  # km per minute, AgentConfig's default cruise


def _agent(tasks, *, speedup: float, lead_min: float = 2.0):
    bus = InProcessBus()
    ground = PeerView(0)
    bus.subscribe(ground.receive)
    vehicle = ScriptedVehicle()
    cfg = AgentConfig(lead_min=lead_min)
    assert cfg.speed_km_min == pytest.approx(SPEED)
    agent = Agent(vehicle, bus, FRAME, MissionClock(speedup), cfg)
    bus.publish(tasks)
    return vehicle, agent


def _step(agent) -> float:
    """One step, as the loop runs it; the wall seconds it may then wait."""
    agent._due = math.inf
    agent._step()
    return agent._wait_s()


def test_a_lead_point_ahead_is_stepped_for_as_the_vehicle_nears_it():
    vehicle, agent = _agent([_notice(1, 2.0, 0.0)], speedup=200.0)
    _step(agent)  # at the depot: takes task 1
    assert agent.task == 1 and len(vehicle.uploads) == 1
    vehicle.place(0.5, 0.0)  # 1.5 km from A: 2.25 min at cruise, the lead point 0.25 min ahead
    wait = _step(agent)
    assert agent.next_task is None
    # 0.25 mission min at speedup 200 is 75 ms of wall time; stepped for after 70 % of it,
    # long before the fallback (without the lead point's time it waits that).
    assert wait == pytest.approx(agent_wakes.APPROACH * 0.25 * 60 / 200, abs=0.01)
    assert wait < agent_wakes.FALLBACK_S / 3


def test_with_nothing_due_the_loop_waits_the_fallback_and_never_less_than_the_floor():
    vehicle, agent = _agent([_notice(1, 30.0, 0.0)], speedup=1.0)
    _step(agent)
    vehicle.place(1.0, 0.0)  # 29 km out: the lead point 41 mission minutes ahead
    assert _step(agent) == pytest.approx(agent_wakes.FALLBACK_S, abs=0.01)
    agent._soon(-5.0)  # a time already past is stepped for soon, not in a busy loop
    assert agent._wait_s() == pytest.approx(agent_wakes.MIN_WAIT_S, abs=0.005)


def test_an_idle_agent_steps_when_an_announced_task_is_released():
    late = TaskNotice(1, 1.0, 0.0, deadline_min=300.0, release_min=0.5)
    _, agent = _agent([late], speedup=200.0)
    wait = _step(agent)
    assert agent.task is None and agent.state == "idle"
    # Released 0.5 mission min after the start: 150 ms of wall time at speedup 200,
    # less the moments since the clock started (the fallback would be 250 ms).
    assert 0.05 < wait <= 0.15
    time.sleep(wait)
    _step(agent)
    assert agent.task == 1


def _hb(armed: bool):
    mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, mode, 0, 4)


def test_the_tracker_says_which_messages_are_turning_points():
    t = TelemetryTracker(1, 1, "px4", 2, lost_timeout=3.0)
    assert t.update(_hb(False), now=0.0) is True  # heard for the first time, disarmed
    assert t.update(_hb(False), now=1.0) is False
    assert t.update(_hb(True), now=2.0) is True  # armed
    assert t.update(_hb(True), now=3.0) is False
    assert t.update(_hb(True), now=10.0) is True  # heard again after 7 s (lost after 3)
    pos = MAV.global_position_int_encode(0, 473977000, 85456000, 500000, 20000, 0, 0, 0, 0)
    assert t.update(pos, now=10.1) is False  # position: read at the next step
    air = MAV.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR)
    assert t.update(air, now=10.2) is True
    assert t.update(air, now=10.3) is False
    cur = MAV.mission_current_encode(2, 5)
    assert t.update(cur, now=10.4) is True
    assert t.update(cur, now=10.5) is False
    assert t.update(MAV.mission_current_encode(3, 5), now=10.6) is True


def test_agents_of_a_demo_step_a_few_times_a_second_and_still_lead(monkeypatch):
    steps = {}
    inner = Agent._step

    def counted(self):
        steps[self.id] = steps.get(self.id, 0) + 1
        inner(self)

    monkeypatch.setattr(Agent, "_step", counted)
    t0 = time.perf_counter()
    r = run_demo(DemoOptions(vehicles=3, tasks=8, seed=0, speedup=200, timeout_s=90, lead_min=1.0))
    wall = time.perf_counter() - t0
    d = r.to_dict()
    lv = d["live"]
    assert lv["ended"] == "complete" and lv["errors"] == [] and d["tasks_open"] == 0
    assert lv["lead_decisions"] > 0 and lv["double_releases"] == 0
    # The old loop stepped 20 times a second; the fallback alone is 4.
    per_s = sum(steps.values()) / len(steps) / wall
    assert per_s < 10, f"{per_s:.1f} steps per agent per second"
