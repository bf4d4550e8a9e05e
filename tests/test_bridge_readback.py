"""The per-autopilot readback tables of uav_bridge.readback, without a vehicle.

tests/test_sitl_mission.py holds the same tables to ArduCopter and PX4 SITL;
here: the rules one by one, the messages of a real mismatch, and agreement with
the stub's own statement of the rules (sim_stub/readback.py).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import flavour_named
from sim_stub.mission_store import MissionItem as StubItem
from sim_stub.mission_store import check_item, stored_form
from uav_bridge.mission_items import (
    FlightProfile,
    MissionItem,
    build_mission,
    same_item,
    same_mission,
)
from uav_bridge.readback import READBACK, Keep, ParamRule, expected_readback, item_difference

DEPOT = (47.3977419, 8.5455938)
REL, REL_INT, MISSION = 3, 6, 2
NAN = math.nan


def _wp(**kw) -> MissionItem:
    base = dict(seq=1, frame=REL_INT, command=16, x=473977419, y=85455938, z=10.0)
    return MissionItem(**{**base, **kw})


def test_param_rules():
    u16 = ParamRule("t", Keep.INTEGER, 16)
    assert [u16.back(v) for v in (2.7, -1.0, 70000.0, NAN)] == [2.0, 65535.0, 4464.0, 0.0]
    assert ParamRule("n", Keep.INTEGER, 16, signed=True).back(40000.0) == 40000.0 - 65536.0
    sign = ParamRule("s", Keep.SIGN)
    assert [sign.back(v) for v in (-30.0, 7.0, 0.0, NAN)] == [-1.0, 1.0, 1.0, 1.0]
    flag = ParamRule("f", Keep.FLAG)
    assert [flag.back(v) for v in (7.0, 0.0, -1.0, NAN)] == [1.0, 0.0, 0.0, 0.0]
    yaw = ParamRule("y", Keep.ANGLE)
    assert yaw.back(-30.0) == pytest.approx(330.0) and yaw.back(-90.0) == pytest.approx(270.0)
    assert math.isnan(yaw.back(NAN)) and math.isnan(yaw.back(math.inf))
    assert ParamRule("r", Keep.SIGNED_MAGNITUDE, 16).back(-33.7) == -33.0
    assert ParamRule("x", Keep.EXACT).back(2.7) == pytest.approx(2.7, abs=1e-6)
    assert ParamRule("d", Keep.DROPPED).back(5.0) == 0.0
    assert not ParamRule("d", Keep.DROPPED).compared and ParamRule("x", Keep.EXACT).compared


def test_ardupilot_keeps_hold_as_integer_and_drops_the_rest():
    want = expected_readback(
        _wp(param1=2.7, param2=5.0, param3=1.0, param4=NAN, z=12.345), "ardupilot"
    )
    assert want.frame == REL and want.params == (2.0, 0.0, 0.0, 0.0)
    assert want.z == pytest.approx(12.34, abs=1e-6)  # whole centimetres, truncated
    land = expected_readback(_wp(command=21, param1=3, param2=4, param4=NAN), "ardupilot")
    assert land.params == (3.0, 0.0, 0.0, 1.0)
    assert expected_readback(_wp(command=21, param4=-30.0), "ardupilot").param4 == -1.0
    takeoff = expected_readback(_wp(command=22, param1=15, param2=2, param4=90), "ardupilot")
    assert takeoff.params == (15.0, 0.0, 0.0, 0.0)
    gripper = MissionItem(3, MISSION, 211, param1=1, param2=1, param3=5, x=123, y=456, z=7.0)
    got = expected_readback(gripper, "ardupilot")
    assert (got.frame, got.params, got.x, got.y, got.z) == (0, (1.0, 1.0, 0.0, 0.0), 0, 0, 0.0)
    assert expected_readback(replace(gripper, frame=REL_INT), "ardupilot").frame == 0
    assert expected_readback(_wp(frame=MISSION), "ardupilot").frame == 0
    assert expected_readback(_wp(frame=11), "ardupilot").frame == 10
    assert expected_readback(_wp(autocontinue=0), "ardupilot").autocontinue == 1
    home = MissionItem(0, 0, 16, x=1, y=2, z=3.0)
    assert expected_readback(home, "ardupilot") == home  # the vehicle's own


def test_px4_int_frames_nan_kept_yaw_wrapped():
    want = expected_readback(_wp(frame=REL, param1=2.7, param2=5, param3=1, param4=NAN), "px4")
    assert want.frame == REL_INT and want.params[:3] == pytest.approx((2.7, 5.0, 0.0))
    assert math.isnan(want.param4)
    assert expected_readback(_wp(frame=0), "px4").frame == 5
    assert expected_readback(_wp(command=21, param1=3, param2=4, param4=-30), "px4").params == (
        pytest.approx((0.0, 4.0, 0.0, 330.0))
    )
    assert expected_readback(_wp(command=22, param1=15, param4=90), "px4").params == (0, 0, 0, 90)
    rtl = MissionItem(2, MISSION, 20, x=-353632110, y=1491652800, z=3.3)
    got = expected_readback(rtl, "px4")
    assert (got.frame, got.x, got.y) == (MISSION, -353632096, 1491652864)  # float32 params 5, 6
    assert expected_readback(_wp(autocontinue=0), "px4").autocontinue == 0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_every_mission_the_bridge_builds_verifies_against_its_own_readback(autopilot):
    for profile in (FlightProfile(), FlightProfile(hold_s=2.5, acceptance_radius_m=3.0)):
        for on_ground in (True, False):
            m = build_mission(
                [(47.40, 8.55), (47.401, 8.551)],
                autopilot=autopilot,
                depot=DEPOT,
                on_ground=on_ground,
                profile=profile,
            )
            held = [expected_readback(it, autopilot) for it in m.items]
            assert same_mission(m.items, held, autopilot=autopilot) is None


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_real_mismatch_names_item_and_field(autopilot):
    m = build_mission([(47.40, 8.55)], autopilot=autopilot, depot=DEPOT)
    held = [expected_readback(it, autopilot) for it in m.items]
    wp_seq = next(it.seq for it in m.items if it.command == 16 and it.seq > 0)
    rel_seq = next(iter(m.release_seq))

    def with_(seq, **kw):
        return [replace(it, **kw) if it.seq == seq else it for it in held]

    text = same_mission(m.items, with_(wp_seq, x=held[wp_seq].x + 5), autopilot=autopilot)
    assert text.startswith(f"item {wp_seq} differs (MAV_CMD_NAV_WAYPOINT): x (latitude): ")
    assert "vehicle holds" in text
    text = same_mission(m.items, with_(rel_seq, param2=1.0), autopilot=autopilot)
    assert text == (
        f"item {rel_seq} differs (MAV_CMD_DO_GRIPPER): param2 (gripper action): "
        f"uploaded 0, {autopilot} hands back 0, vehicle holds 1"
    )
    assert "z (altitude m)" in same_mission(
        m.items, with_(wp_seq, z=held[wp_seq].z + 0.05), autopilot=autopilot
    )
    assert "command" in same_mission(m.items, with_(wp_seq, command=17), autopilot=autopilot)
    assert "frame" in same_mission(m.items, with_(wp_seq, frame=0), autopilot=autopilot)
    assert "holds 2 items" in same_mission(m.items, held[:2], autopilot=autopilot)


def test_what_a_command_does_not_keep_is_not_compared():
    sent = _wp(param1=5.0, param2=5.0, param4=NAN)
    # ArduPilot drops the acceptance radius: any value there is no mismatch ...
    assert same_item(
        sent, replace(expected_readback(sent, "ardupilot"), param2=9.0), autopilot="ardupilot"
    )
    # ... but the hold time it keeps is compared; PX4 compares the radius.
    held = expected_readback(sent, "ardupilot")
    assert "param1 (hold s)" in item_difference(sent, replace(held, param1=3.0), "ardupilot")
    held = expected_readback(sent, "px4")
    assert "param2 (acceptance radius m)" in item_difference(sent, replace(held, param2=9.0), "px4")
    # PX4 keeps NaN yaw: a 0 (north) is a different mission.
    assert "param4 (yaw deg)" in item_difference(sent, replace(held, param4=0.0), "px4")


def test_a_vehicle_holding_exactly_what_was_sent_also_verifies():
    m = build_mission([(47.40, 8.55)], autopilot="ardupilot", depot=DEPOT)
    assert same_mission(m.items, list(m.items), autopilot="ardupilot") is None
    assert (
        same_mission(m.items[1:], [replace(i, seq=k) for k, i in enumerate(m.items[1:])])
        is not None
    )


def test_unknown_commands():
    # ArduPilot: command, position (for located commands) and frame only.
    roi = MissionItem(1, REL_INT, 201, param1=3, param2=1, x=10, y=20, z=5.0)
    held = replace(expected_readback(roi, "ardupilot"), param1=0.0, param2=0.0)
    assert held.frame == REL and item_difference(roi, held, "ardupilot") is None
    assert "x (latitude)" in item_difference(roi, replace(held, x=99), "ardupilot")
    relay = MissionItem(1, MISSION, 181, param1=1, param2=1)
    held = expected_readback(relay, "ardupilot")
    assert (held.frame, held.x) == (0, 0) and item_difference(
        relay, replace(held, param2=0), "ardupilot"
    ) is None
    # PX4 keeps all seven params of a MAV_FRAME_MISSION item.
    trig = MissionItem(0, MISSION, 206, param1=25.0)
    assert "param1" in item_difference(trig, replace(trig, param1=20.0), "px4")
    assert same_mission([trig], [trig], autopilot="generic") is None
    with pytest.raises(ValueError, match="autopilot must be one of"):
        expected_readback(trig, "betaflight")


# ----------------------------------------------------------------------------- stub agreement

_COMMANDS = {
    "ardupilot": [16, 17, 19, 20, 21, 22, 178, 183, 211],
    "px4": [16, 17, 19, 20, 21, 22, 178, 211],
}
_param = st.floats(-1e5, 1e5, width=32) | st.just(NAN) | st.sampled_from([0.0, 1.0, -1.0, 2.5])


@settings(max_examples=300, deadline=None)
@given(
    autopilot=st.sampled_from(["px4", "ardupilot"]),
    pick=st.integers(0, 8),
    frame=st.sampled_from([0, 2, 3, 5, 6, 10, 11]),
    params=st.tuples(_param, _param, _param, _param),
    x=st.integers(-900_000_000, 900_000_000),
    y=st.integers(-1_800_000_000, 1_800_000_000),
    z=st.floats(-1000, 10_000, width=32),
    autocontinue=st.sampled_from([0, 1]),
)
def test_stub_stores_what_the_bridge_expects(autopilot, pick, frame, params, x, y, z, autocontinue):
    """Two statements of the same rules (the stub's and the bridge's) agree on every item
    the stub accepts; SITL settles which one is right (tests/test_sitl_mission.py)."""
    commands = _COMMANDS[autopilot]
    command = commands[pick % len(commands)]
    flavour = flavour_named(autopilot)
    stub = StubItem(1, frame, command, 0, autocontinue, *params, x, y, z)
    if check_item(stub, flavour) != mavlink.MAV_MISSION_ACCEPTED:
        return
    stored = stored_form(stub, flavour)
    want = expected_readback(
        MissionItem(1, frame, command, 0, autocontinue, *params, x, y, z), autopilot
    )
    got = MissionItem(
        stored.seq, stored.frame, stored.command, stored.current, stored.autocontinue,
        stored.param1, stored.param2, stored.param3, stored.param4, stored.x, stored.y, stored.z,
    )  # fmt: skip
    assert (got.frame, got.command, got.autocontinue, got.x, got.y) == (
        want.frame, want.command, want.autocontinue, want.x, want.y,
    )  # fmt: skip
    assert got.z == pytest.approx(want.z, abs=1e-6, nan_ok=True)
    for a, b in zip(got.params, want.params, strict=True):
        assert a == pytest.approx(b, abs=1e-4, nan_ok=True)
    assert (
        item_difference(
            MissionItem(1, frame, command, 0, autocontinue, *params, x, y, z), got, autopilot
        )
        is None
    )


def test_tables_name_every_row():
    for table in READBACK.values():
        for command, row in table.commands.items():
            assert command in mavlink.enums["MAV_CMD"] and len(row.params) == 4
