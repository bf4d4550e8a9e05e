"""ArduCopter flavour: streams on request, arming checks, auto-disarm, AUTO missions."""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm, VehicleConfig
from tests.test_stub_client import HOME, Client, offset, release, rtl, takeoff, waypoint

ACC = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
GUIDED, AUTO = 4, 3


@pytest.fixture
def copter(request):
    config = getattr(request, "param", VehicleConfig(position_delay_s=1.5, disarm_delay_s=1.0))
    with Swarm(1, autopilot="ardupilot", speedup=100, home=HOME, config=config) as swarm:
        c = Client(swarm.endpoints[0][1])
        yield swarm, c
        c.close()


def test_heartbeat_only_until_streams_are_requested(copter):
    _swarm, c = copter
    hb = c.wait_heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    kinds = {m.get_type() for m in c.collect(1.5)}
    assert kinds <= {"HEARTBEAT", "STATUSTEXT"}
    assert c.request_stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10) == ACC
    c.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA3, 2, 1)
    kinds = [m.get_type() for m in c.collect(1.5)]
    assert kinds.count("GLOBAL_POSITION_INT") >= 8
    assert "BATTERY_STATUS" in kinds
    assert "SYS_STATUS" not in kinds


def test_arming_in_guided_waits_for_the_position_estimate(copter):
    swarm, c = copter
    c.wait_heartbeat()
    assert c.set_mode(GUIDED) == ACC
    assert c.command(ARM, 1) == FAILED
    assert "PreArm: Need Position Estimate" in swarm.vehicle(1).statustexts()
    assert swarm.wait_until(lambda s: "EKF3 IMU0 is using GPS" in s.vehicle(1).statustexts(), 5)
    assert c.command(ARM, 1) == ACC


def test_armed_on_the_ground_disarms_itself(copter):
    swarm, c = copter
    c.wait_heartbeat()
    assert c.command(ARM, 1) == ACC  # STABILIZE needs no position
    assert swarm.state(1).armed
    assert swarm.wait_until(lambda s: not s.state(1).armed, 5)
    assert "Disarming motors: auto disarm" in swarm.vehicle(1).statustexts()


def test_refusals_mode_not_armable_and_mission_start_disarmed(copter):
    swarm, c = copter
    c.wait_heartbeat()
    time.sleep(1.6)
    assert c.upload([waypoint(*HOME), takeoff(), rtl()])[0] == 0
    assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == FAILED
    assert "Mission start denied: disarmed" in swarm.vehicle(1).statustexts()
    assert c.set_mode(AUTO) == ACC
    assert c.command(ARM, 1) == FAILED
    assert "Arm: Mode not armable" in swarm.vehicle(1).statustexts()
    # Take-off wants GUIDED; its altitude is relative to home.
    assert c.set_mode(GUIDED) == ACC
    assert c.command(ARM, 1) == ACC
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 12.0) == ACC
    assert swarm.wait_until(lambda s: s.state(1).alt_m == pytest.approx(12.0), 5)
    assert swarm.state(1).mode == "GUIDED"


@pytest.mark.parametrize("copter", [VehicleConfig(position_delay_s=0.5)], indirect=True)
def test_guided_arm_mission_start_flies_auto_from_seq1(copter):
    swarm, c = copter
    c.wait_heartbeat()
    victim = offset(*HOME, 800.0, 200.0)
    items = [waypoint(*HOME), takeoff(20), waypoint(*victim, alt=20), release(), rtl()]
    assert c.upload(items)[0] == 0
    assert c.set_mode(GUIDED) == ACC
    deadline = time.monotonic() + 5
    while c.command(ARM, 1) != ACC:
        assert time.monotonic() < deadline
        time.sleep(0.2)
    assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == ACC
    hb = c.recv("HEARTBEAT", cond=lambda m: mavutil.mode_string_v10(m) == "AUTO")
    assert hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert swarm.wait_until(lambda s: s.state(1).landed and len(s.state(1).reached) == 3, 20)
    state = swarm.state(1)
    # ArduCopter SITL reports NAV items only: no MISSION_ITEM_REACHED for the DO_GRIPPER.
    assert state.reached == (1, 2, 4)
    assert len(state.releases) == 1 and state.releases[0].seq == 3
