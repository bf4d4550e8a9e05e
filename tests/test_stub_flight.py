"""Flight, commands, battery, payload and speedup of PX4-flavour stub vehicles."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pyproj import Geod

from sim_stub import BatteryPack, Swarm, VehicleConfig
from tests.test_stub_client import HOME, Client, offset, release, rtl, takeoff, waypoint

GEOD = Geod(ellps="WGS84")
ACC = mavlink.MAV_RESULT_ACCEPTED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
START = mavlink.MAV_CMD_MISSION_START
CRUISE = 40.0 / 3.6


def _geodesic(a, b) -> float:
    return GEOD.inv(a[1], a[0], b[1], b[0])[2]


@pytest.fixture
def vehicle(request):
    kwargs = getattr(request, "param", {})
    with Swarm(1, home=HOME, **{"speedup": 100, **kwargs}) as swarm:
        c = Client(swarm.endpoints[0][1])
        c.wait_heartbeat()
        yield swarm, c
        c.close()


def _fly(swarm, c, items, timeout=30.0):
    assert c.upload(items)[0] == mavlink.MAV_MISSION_ACCEPTED
    assert c.command(ARM, 1) == ACC
    assert c.command(START, 0, 0) == ACC
    n = len(items)
    assert swarm.wait_until(lambda s: len(s.state(1).reached) == n and s.state(1).landed, timeout)
    return swarm.state(1)


def test_delivery_mission_flies_releases_at_the_victim_and_returns(vehicle):
    swarm, c = vehicle
    victim = offset(*HOME, 1500.0, -800.0)
    state = _fly(swarm, c, [takeoff(20), waypoint(*victim, alt=20), release(), rtl()])
    assert state.reached == (0, 1, 2, 3)
    assert state.payload == 4 and len(state.releases) == 1
    rel = state.releases[0]
    assert rel.seq == 2
    assert _geodesic((rel.lat, rel.lon), victim) < 1.0
    assert rel.alt_m == pytest.approx(20.0)
    assert _geodesic((state.lat, state.lon), HOME) < 1.0
    assert state.landed and not state.armed
    # Horizontal distance flown: out and back, as an independent geodesic says.
    assert state.distance_m == pytest.approx(2 * _geodesic(HOME, victim), rel=2e-3)


def test_wire_reports_items_reached_in_order_and_mode_and_landed_state(vehicle):
    _swarm, c = vehicle
    victim = offset(*HOME, 3000.0)
    assert c.upload([takeoff(20), waypoint(*victim, alt=20), release(), rtl()])[0] == 0
    assert c.command(ARM, 1) == ACC
    assert c.command(START, 0, 0) == ACC
    seqs, modes, landed_states = [], set(), set()
    deadline = time.monotonic() + 30
    while len(seqs) < 4 and time.monotonic() < deadline:
        m = c.recv(["MISSION_ITEM_REACHED", "HEARTBEAT", "EXTENDED_SYS_STATE"], 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ITEM_REACHED":
            if not seqs or seqs[-1] != m.seq:  # PX4 repeats each report 10 times
                seqs.append(m.seq)
        elif m.get_type() == "HEARTBEAT" and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            modes.add(mavutil.mode_string_v10(m))
        elif m.get_type() == "EXTENDED_SYS_STATE":
            landed_states.add(m.landed_state)
    assert modes == {"MISSION"}
    assert mavlink.MAV_LANDED_STATE_IN_AIR in landed_states
    assert seqs == [0, 1, 2, 3]
    cur = c.recv("MISSION_CURRENT")
    assert cur.total == 4 and cur.mission_state == mavlink.MISSION_STATE_COMPLETE


def test_speedup_scales_simulated_time_and_timing_matches_kinematics():
    speedup = 200
    with Swarm(1, home=HOME, speedup=speedup) as swarm:
        c = Client(swarm.endpoints[0][1])
        c.wait_heartbeat()
        far = offset(*HOME, 2000.0)
        d = _geodesic(HOME, far)
        items = [takeoff(20), waypoint(*far, alt=20, hold=30), rtl()]
        assert c.upload(items)[0] == 0
        assert c.command(ARM, 1) == ACC
        t0 = time.monotonic()
        sim0 = swarm.state(1).sim_time_s
        assert c.command(START, 0, 0) == ACC
        assert c.recv("MISSION_ITEM_REACHED", 30, cond=lambda m: m.seq == 2) is not None
        wall = time.monotonic() - t0
        state = swarm.state(1)
        c.close()
    # Kinematics by hand: climb 20 m at 3 m/s, fly d at cruise, hold 30 s; RTL climbs to
    # 30 m, flies d back and descends 30 m at 2 m/s.
    expected = 20 / 3 + d / CRUISE + 30 + 10 / 3 + d / CRUISE + 30 / 2
    started = state.reached_at[0][1] - 20 / 3
    assert state.reached_at[-1][1] - started == pytest.approx(expected, rel=1e-3)
    # Wall time is simulated time over the speedup (plus the client's latency).
    sim_elapsed = state.reached_at[-1][1] - sim0
    assert sim_elapsed / speedup <= wall + 0.1
    assert wall < sim_elapsed / speedup + 1.5


@pytest.mark.parametrize("vehicle", [{"config": VehicleConfig(turnaround_s=1e6)}], indirect=True)
def test_battery_drains_with_distance_plus_hover_and_the_wire_agrees(vehicle):
    swarm, c = vehicle
    far = offset(*HOME, 4000.0, 3000.0)
    state = _fly(swarm, c, [takeoff(20), waypoint(*far, alt=20, hold=60), rtl()])
    pack = BatteryPack()
    d = 2 * _geodesic(HOME, far)
    hover_s = 20 / 3 + 60 + 10 / 3 + 30 / 2
    expected = d / pack.full_range_m + hover_s / pack.hover_endurance_s
    assert state.energy_used == pytest.approx(expected, rel=3e-3)
    assert state.battery_remaining == pytest.approx(1 - expected, abs=1e-4)
    c.flush()
    bat = c.recv("BATTERY_STATUS")
    # PX4 rounds BATTERY_STATUS's percentage and ceils SYS_STATUS's (seen on SITL).
    percent = 100 * (1 - state.energy_used)
    assert bat.battery_remaining == math.floor(percent + 0.5)
    assert bat.current_consumed == pytest.approx(state.energy_used * pack.capacity_mah, abs=1)
    assert bat.energy_consumed == pytest.approx(state.energy_used * pack.capacity_j / 100, abs=1)
    assert bat.time_remaining == pytest.approx(
        (1 - state.energy_used) * pack.full_range_m / CRUISE, abs=2
    )
    sys_status = c.recv("SYS_STATUS")
    assert sys_status.battery_remaining == math.ceil(percent)


@pytest.mark.parametrize("vehicle", [{"config": VehicleConfig(turnaround_s=120)}], indirect=True)
def test_payload_and_battery_refilled_after_turnaround_at_home(vehicle):
    swarm, c = vehicle
    victim = offset(*HOME, 500.0)
    state = _fly(swarm, c, [takeoff(20), waypoint(*victim), release(), release(), rtl()])
    assert state.payload == 3 and state.refills == 0 and state.battery_remaining < 1
    assert swarm.wait_until(lambda s: s.state(1).refills == 1, 10)
    state = swarm.state(1)
    assert state.payload == 5 and state.battery_remaining == 1.0 and state.distance_m == 0
    assert "Battery swapped, payload refilled" in swarm.vehicle(1).statustexts()


def test_empty_battery_lands_in_place_and_refuses_to_arm(vehicle):
    swarm, c = vehicle
    far = offset(*HOME, 20000.0)
    assert c.upload([takeoff(20), waypoint(*far, alt=20), rtl()])[0] == 0
    assert c.command(ARM, 1) == ACC
    assert c.command(START, 0, 0) == ACC
    assert swarm.wait_until(lambda s: s.state(1).reached == (0,), 10)
    swarm.vehicle(1).set_battery(0.001)
    assert swarm.wait_until(lambda s: s.state(1).landed, 10)
    state = swarm.state(1)
    assert state.failsafe and state.mode == "AUTO.LAND"
    assert 100 < _geodesic((state.lat, state.lon), HOME) < 19000
    assert "Battery empty: landing" in swarm.vehicle(1).statustexts()
    c.flush()
    hb = c.recv("HEARTBEAT")
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    assert c.command(ARM, 1) == mavlink.MAV_RESULT_DENIED


def test_command_refusals(vehicle):
    swarm, c = vehicle
    assert c.command(START, 0, 0) == mavlink.MAV_RESULT_DENIED  # no mission
    assert "Mission start denied: no mission" in swarm.vehicle(1).statustexts()
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mavlink.MAV_RESULT_DENIED
    assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
    assert c.set_mode(42) == mavlink.MAV_RESULT_DENIED
    swarm.vehicle(1).set_payload(0)
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 0) == mavlink.MAV_RESULT_FAILED
    swarm.vehicle(1).set_payload(2)
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 0) == ACC
    assert swarm.state(1).payload == 1
    # In the air, disarming is refused.
    assert c.command(ARM, 1) == ACC
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                     488.0 + 15) == ACC  # fmt: skip
    assert swarm.wait_until(lambda s: s.state(1).alt_m == pytest.approx(15.0), 10)
    assert swarm.state(1).mode == "AUTO.LOITER"  # PX4 holds after take-off
    assert c.command(ARM, 0) == mavlink.MAV_RESULT_DENIED
    assert c.command(mavlink.MAV_CMD_NAV_LAND) == ACC
    assert swarm.wait_until(lambda s: s.state(1).landed and not s.state(1).armed, 10)


def test_command_int_reposition_and_set_mode_rtl(vehicle):
    swarm, c = vehicle
    assert c.command(ARM, 1) == ACC
    target = offset(*HOME, 300.0, 400.0)
    result = c.command_int(
        mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_INT, -1, 0, 0, math.nan,
        round(target[0] * 1e7), round(target[1] * 1e7), 488.0 + 25,
    )  # fmt: skip
    assert result == ACC

    def there(s):
        st = s.state(1)
        return _geodesic((st.lat, st.lon), target) < 0.5 and st.alt_m == pytest.approx(25.0)

    assert swarm.wait_until(there, 10)
    assert c.set_mode(4, 5) == ACC  # AUTO.RTL
    hb = c.recv("HEARTBEAT", cond=lambda m: mavutil.mode_string_v10(m) == "RTL")
    assert hb is not None
    assert swarm.wait_until(lambda s: s.state(1).landed, 10)
    assert _geodesic((swarm.state(1).lat, swarm.state(1).lon), HOME) < 0.5


def test_message_interval_request_message_and_autopilot_version(vehicle):
    _swarm, c = vehicle
    assert c.request_stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20) == ACC
    kinds = [m.get_type() for m in c.collect(1.0)]
    assert kinds.count("GLOBAL_POSITION_INT") >= 12
    assert c.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == ACC
    c.collect(0.2)
    assert "GLOBAL_POSITION_INT" not in [m.get_type() for m in c.collect(0.8)]
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACC
    ver = c.recv("AUTOPILOT_VERSION")
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999) == mavlink.MAV_RESULT_UNSUPPORTED


def test_several_vehicles_fly_independently():
    with Swarm(3, home=HOME, speedup=100, spacing_m=10) as swarm:
        clients = [Client(url, sysid) for sysid, url in swarm.endpoints]
        for k, c in enumerate(clients):
            c.wait_heartbeat()
            victim = offset(*HOME, 400.0 * (k + 1))
            assert c.upload([takeoff(20), waypoint(*victim), release(), rtl()])[0] == 0
            assert c.command(ARM, 1) == ACC
            assert c.command(START, 0, 0) == ACC
        assert swarm.wait_until(
            lambda s: all(st.landed and len(st.reached) == 4 for st in s.states()), 20
        )
        for k, st in enumerate(swarm.states()):
            victim = offset(*HOME, 400.0 * (k + 1))
            assert _geodesic((st.releases[0].lat, st.releases[0].lon), victim) < 1.0
        for c in clients:
            c.close()
