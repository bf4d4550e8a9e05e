"""The outgoing-mission sanity check: refused before anything goes on the wire."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle, free_udp_port
from uav_bridge.connection import Connection
from uav_bridge.mission_check import MissionCheckError, MissionLimits, check_mission
from uav_bridge.mission_items import MissionItem, build_mission
from uav_bridge.mission_protocol import MissionError

DEPOT = (47.3977419, 8.5455938)
GOOD = build_mission([(47.40, 8.55), (47.401, 8.551)], autopilot="px4", depot=DEPOT).items
WP = mavlink.MAV_CMD_NAV_WAYPOINT
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def _wp(seq=0, **kw):
    return replace(MissionItem(seq, REL, WP, x=474_000_000, y=85_500_000, z=20.0), **kw)


def test_a_built_mission_passes():
    check_mission(GOOD, home=DEPOT)
    check_mission(build_mission([(47.40, 8.55)], autopilot="ardupilot", depot=DEPOT).items)


@pytest.mark.parametrize(
    ("item", "fragment"),
    [
        (_wp(x=2_140_000_000), r"item 0 \(MAV_CMD_NAV_WAYPOINT\), field x \(latitude\): 214 is"),
        (_wp(y=-1_810_000_000), r"field y \(longitude\): -181 is outside \[-180, 180\]"),
        (_wp(x=2**31), r"field x: 2147483648 is not an int32"),
        (_wp(z=math.inf), r"field z \(altitude\): inf is not finite"),
        (_wp(z=math.nan), r"field z \(altitude\): is NaN \(missing\)"),
        (_wp(z=20000.0), r"field z \(altitude\): 20000 m is outside \[-1000, 10000\] m"),
        (_wp(param1=1e300), r"field param1: 1e\+300 does not fit a float32"),
        (_wp(param4=3.5e38), r"field param4: 3.5e\+38 does not fit a float32"),
        (_wp(command=70000), r"field command: 70000 is not a MAV_CMD \(0..65535\)"),
        (_wp(command=9999), r"field command: 9999 is no known MAV_CMD"),
        (_wp(frame=99), r"field frame: 99 is no known MAV_FRAME"),
        (_wp(autocontinue=2), r"field autocontinue: 2 must be 0 or 1"),
        (_wp(seq=3), r"field seq: 3 out of order \(expected 0\)"),
    ],
)
def test_each_bad_field_is_named(item, fragment):
    with pytest.raises(MissionCheckError, match=fragment) as info:
        check_mission([item])
    assert info.value.item == 0 and info.value.field is not None
    assert isinstance(info.value, ValueError) and isinstance(info.value, MissionError)


def test_nan_and_inf_params_are_left_to_the_vehicle():
    check_mission([_wp(param4=math.nan)])  # PX4's "keep the yaw"
    check_mission([_wp(param4=math.inf)])  # PX4 reads it as NaN; ArduPilot refuses it itself


def test_distance_from_home_and_from_the_first_item():
    far = _wp(1, x=round(8.55 * 1e7), y=round(47.40 * 1e7))  # lat/lon swapped
    with pytest.raises(MissionCheckError, match=r"item 1 .* km from item 0, more than the 200"):
        check_mission([_wp(), far])
    north = [_wp(x=round(47.7 * 1e7))]  # 34 km from the depot
    with pytest.raises(MissionCheckError, match=r"item 0 .* is 3\d km from home, more than the 20"):
        check_mission(north, home=DEPOT, limits=MissionLimits(max_distance_km=20))
    check_mission(north, home=DEPOT)


def test_item_count_against_the_capacity():
    items = [_wp(k) for k in range(6)]
    with pytest.raises(MissionCheckError, match="mission of 6 items: more than the 5"):
        check_mission(items, limits=MissionLimits(max_items=5))
    with pytest.raises(ValueError, match=r"max_items must be in 1\.\.65535"):
        MissionLimits(max_items=70000)


def test_vehicle_upload_sends_nothing_of_a_bad_mission():
    port = free_udp_port()
    with ScriptedVehicle(port, telemetry={"lat": DEPOT[0], "lon": DEPOT[1]}) as peer:
        with Connection(f"udpin:127.0.0.1:{port}", stream_rates={}) as conn:
            vehicle = conn.wait_vehicle(timeout=5)
            deadline = time.monotonic() + 3
            while not vehicle.telemetry.position_ready and time.monotonic() < deadline:
                time.sleep(0.05)
            bad = [*GOOD[:1], replace(GOOD[1], x=2_140_000_000)]
            with pytest.raises(MissionCheckError, match=r"vehicle 1: mission not sent: .*item 1"):
                vehicle.upload_mission(bad)
            far = [replace(i, x=i.x + 5_000_000) for i in GOOD]  # 55 km north of home
            vehicle.mission_limits = MissionLimits(max_distance_km=50)
            with pytest.raises(MissionCheckError, match=r"item 0 .* km from home"):
                vehicle.upload_mission(far)
            assert "MISSION_COUNT" not in peer.received_types
            vehicle.mission_limits = MissionLimits()
            assert vehicle.upload_mission(far).count == len(GOOD)


def test_takeover_in_flight_checks_before_it_diverts():
    """An insane mission must not divert a flying vehicle to one of its items."""
    from types import SimpleNamespace

    from uav_bridge.takeover import take_over
    from uav_bridge.vehicle import Vehicle

    calls = []
    vehicle = SimpleNamespace(
        sysid=1,
        mission_limits=MissionLimits(),
        telemetry=SimpleNamespace(airborne=True, position_ready=False, home=None),
        reposition=lambda *a: calls.append("reposition"),
        upload_mission=lambda *a, **k: calls.append("upload"),
    )
    vehicle.check_mission = lambda items: Vehicle.check_mission(vehicle, items)
    mission = build_mission([(47.40, 8.55)], autopilot="ardupilot", depot=DEPOT, on_ground=False)
    items = list(mission.items)
    items[-1] = replace(items[-1], x=2_140_000_000)
    with pytest.raises(MissionCheckError, match="vehicle 1: mission not sent"):
        take_over(vehicle, replace(mission, items=tuple(items)), start_seq=1)
    assert calls == []
