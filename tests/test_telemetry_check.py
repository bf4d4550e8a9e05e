"""Impossible telemetry is dropped and counted, never folded into a vehicle's state
(uav_bridge.telemetry_check); real vehicles' values all pass. And a stale report
does not outvote a fresh one (airborne)."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle
from uav_bridge.connection import Connection
from uav_bridge.telemetry_check import insane_field

I32 = st.integers(-(2**31), 2**31 - 1)


def _position(lat=47.3977, lon=8.5456, alt_m=500.0, rel_m=30.0):
    return mavlink.MAVLink_global_position_int_message(
        0, int(lat * 1e7), int(lon * 1e7), int(alt_m * 1e3), int(rel_m * 1e3), 0, 0, 0, 0
    )


def _battery(percent=50, energy=-1, charge=-1):
    return mavlink.MAVLink_battery_status_message(
        0, 0, 0, 2500, [4000] * 4 + [65535] * 6, -1, charge, energy, percent
    )


def _gps(fix, lat=47.3977, lon=8.5456):
    return mavlink.MAVLink_gps_raw_int_message(
        0, fix, int(lat * 1e7), int(lon * 1e7), 0, 80, 120, 0, 0, 10
    )


@pytest.mark.parametrize(
    ("msg", "why"),
    [
        (_position(lat=214.0), "GLOBAL_POSITION_INT.lat 214"),
        (_position(lat=-90.5), "GLOBAL_POSITION_INT.lat -90.5"),
        (_position(lon=180.5), "GLOBAL_POSITION_INT.lon 180.5"),
        (_position(alt_m=2e6), "GLOBAL_POSITION_INT.alt 2e+06 m"),
        (_position(rel_m=-5000), "GLOBAL_POSITION_INT.relative_alt -5000 m"),
        (_battery(percent=120), "BATTERY_STATUS.battery_remaining 120 %"),
        (_battery(percent=-2), "BATTERY_STATUS.battery_remaining -2 %"),
        (_gps(mavlink.GPS_FIX_TYPE_3D_FIX, lat=95.0), "GPS_RAW_INT.lat 95"),
        (_gps(42), "GPS_RAW_INT.fix_type 42"),
        (
            mavlink.MAVLink_home_position_message(
                0, 1_900_000_000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
            ),
            "HOME_POSITION.longitude 190",
        ),
    ],
)
def test_impossible_fields_are_named(msg, why):
    assert insane_field(msg) == why


@pytest.mark.parametrize(
    "msg",
    [
        _position(),
        _position(lat=-89.9, lon=-179.9, alt_m=-400, rel_m=0),  # the Dead Sea shore
        _battery(percent=-1),  # unknown
        _battery(percent=100, energy=12000, charge=3000),
        _battery(percent=95, charge=-20),  # PX4 SIH at rest (seen)
        _gps(mavlink.GPS_FIX_TYPE_NO_FIX, lat=0, lon=0),  # placeholders before a fix
        mavlink.MAVLink_mission_current_message(0, 65535, 1, 0),  # PX4 without a mission
        mavlink.MAVLink_mission_current_message(5, 5, 3, 0),  # ArduPilot past its last item
        # ArduCopter SITL after a shorter mission went up: its old index (seen, seq 6 of 2)
        mavlink.MAVLink_mission_current_message(6, 2, 3, 0),
        mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),  # not checked
    ],
)
def test_values_real_vehicles_send_pass(msg):
    assert insane_field(msg) is None


@settings(max_examples=300, deadline=None)
@given(lat=I32, lon=I32, alt=I32, rel=I32)
def test_a_position_that_passes_is_on_the_earth(lat, lon, alt, rel):
    msg = mavlink.MAVLink_global_position_int_message(0, lat, lon, alt, rel, 0, 0, 0, 0)
    if insane_field(msg) is None:
        assert -90 <= lat / 1e7 <= 90 and -180 <= lon / 1e7 <= 180
        assert -1000 <= alt / 1e3 <= 100_000 and -1000 <= rel / 1e3 <= 100_000


def test_an_impossible_report_over_udp_is_dropped_and_the_last_good_state_kept():
    # A vehicle that reports a good position and battery, then a latitude of 214
    # degrees and a battery at 120 %: the bridge keeps the good ones and counts
    # the others (live.dropped["insane"] in a run's summary).
    with Connection("udpin:127.0.0.1:0", stream_rates={}) as conn:
        port = conn.links[0].local_address[1]
        telemetry = {"lat": 47.3977, "lon": 8.5456, "battery": 50}
        with ScriptedVehicle(port, telemetry=telemetry) as peer:
            vehicle = conn.wait_vehicle(timeout=10)
            deadline = time.monotonic() + 10
            while vehicle.telemetry.lat is None or vehicle.telemetry.battery_fraction is None:
                assert time.monotonic() < deadline
                time.sleep(0.02)
            assert vehicle.drops.insane == 0
            peer.telemetry.update(lat=214.0, battery=120)
            while vehicle.drops.insane < 6:  # each kind, a few times
                assert time.monotonic() < deadline + 10, vehicle.drops
                time.sleep(0.02)
            t = vehicle.telemetry
            assert t.lat == pytest.approx(47.3977) and t.battery_fraction == pytest.approx(0.5)
            assert vehicle.last_insane is not None
            assert vehicle.last_insane.split(".")[0] in {
                "GPS_RAW_INT", "HOME_POSITION", "GLOBAL_POSITION_INT", "BATTERY_STATUS"
            }
            assert vehicle.drops.as_dict()["insane"] == vehicle.drops.insane


@pytest.mark.parametrize(
    ("armed", "rel_m", "landed", "airborne"),
    [
        (True, 25.0, mavlink.MAV_LANDED_STATE_ON_GROUND, True),  # the landed state is stale
        (True, 2.0, mavlink.MAV_LANDED_STATE_ON_GROUND, False),  # a barometer's drift
        (False, 25.0, mavlink.MAV_LANDED_STATE_ON_GROUND, False),  # disarmed: on the ground
        (True, 0.0, mavlink.MAV_LANDED_STATE_IN_AIR, True),
        (True, 3.0, mavlink.MAV_LANDED_STATE_UNDEFINED, True),
    ],
)
def test_airborne_trusts_a_climb_over_an_old_landed_state(armed, rel_m, landed, airborne):
    # EXTENDED_SYS_STATE comes at 1 Hz, the position at 5 Hz: on a lossy link an
    # armed vehicle at cruise height can still be "on_ground" by the former (a
    # vehicle so taken got the ground take-over and dropped a second kit).
    from uav_bridge.telemetry import TelemetryTracker

    t = TelemetryTracker(1, 1, "px4", mavlink.MAV_TYPE_QUADROTOR)
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    t.update(mavlink.MAVLink_heartbeat_message(2, 12, base, 0, 4, 3))
    t.update(_gps(mavlink.GPS_FIX_TYPE_3D_FIX))
    home = [473977000, 85456000, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0]
    t.update(mavlink.MAVLink_home_position_message(*home))
    t.update(_position(rel_m=rel_m))
    t.update(mavlink.MAVLink_extended_sys_state_message(0, landed))
    assert t.snapshot().airborne is airborne
