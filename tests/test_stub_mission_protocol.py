"""Vehicle side of the mission protocol, with pymavlink as the client."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm, VehicleConfig
from tests.test_stub_client import HOME, Client, Item, offset, release, rtl, takeoff, waypoint

ACCEPTED = mavlink.MAV_MISSION_ACCEPTED


def _mission(n: int = 4) -> list[Item]:
    items = [takeoff(25.0)]
    for k in range(1, n - 1):
        items.append(waypoint(*offset(*HOME, 100.0 * k, 50.0 * k), alt=20.0 + k, hold=k))
    items.append(release())
    return items


def _same(msgs, items: list[Item], frames=None, first: int = 0):
    assert len(msgs) == len(items)
    for seq, (m, it) in enumerate(zip(msgs, items, strict=True), start=first):
        assert m.seq == seq
        assert m.command == it.command
        assert m.frame == (it.frame if frames is None else frames(it.frame))
        assert (m.x, m.y) == (round(it.lat * 1e7), round(it.lon * 1e7))
        assert m.z == pytest.approx(it.alt)
        assert (m.param1, m.param2) == (pytest.approx(it.p1), pytest.approx(it.p2))


def _vehicle(autopilot="px4", **kw):
    swarm = Swarm(1, autopilot=autopilot, home=HOME, **kw).start()
    c = Client(swarm.endpoints[0][1])
    c.wait_heartbeat()
    return swarm, c


@pytest.fixture
def px4():
    swarm, c = _vehicle(config=VehicleConfig(max_items=20))
    yield swarm, c
    c.close()
    swarm.stop()


@pytest.fixture
def ardupilot():
    swarm, c = _vehicle("ardupilot")
    yield swarm, c
    c.close()
    swarm.stop()


def test_upload_then_download_returns_the_same_items(px4):
    swarm, c = px4
    items = _mission(6)
    result, kinds = c.upload(items)
    assert result == ACCEPTED
    assert kinds == {"MISSION_REQUEST_INT"}
    _same(c.download(), items)
    state = swarm.state(1)
    assert [it.command for it in state.mission] == [it.command for it in items]


def test_legacy_mission_item_path_both_ways(px4):
    _swarm, c = px4
    items = _mission(4)
    result, kinds = c.upload(items, legacy=True)
    assert result == ACCEPTED
    # PX4 asks with MISSION_REQUEST_INT first, then answers a legacy client in kind.
    assert "MISSION_REQUEST" in kinds
    got = c.download(legacy=True)
    assert [m.get_type() for m in got] == ["MISSION_ITEM"] * len(items)
    for m, it in zip(got, items, strict=True):
        # float32 on the wire: ~4e-6 degrees of resolution at these latitudes.
        assert m.x == pytest.approx(it.lat, abs=5e-6) and m.y == pytest.approx(it.lon, abs=5e-6)
    # The INT download of a legacy upload gives the degE7 coordinates.
    ints = c.download()
    assert ints[1].x == pytest.approx(items[1].lat * 1e7, abs=50)


def test_ardupilot_home_at_seq0_legacy_requests_and_plain_frames(ardupilot):
    swarm, c = ardupilot
    bogus_home = Item(mavlink.MAV_CMD_NAV_WAYPOINT, 10.0, 10.0, 5.0)
    items = [bogus_home, *_mission(4)]
    result, kinds = c.upload(items)
    assert result == ACCEPTED
    assert kinds == {"MISSION_REQUEST"}  # even though we answer with MISSION_ITEM_INT
    got = c.download()
    assert len(got) == len(items)
    home = got[0]
    assert (home.x, home.y) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
    assert home.frame == mavlink.MAV_FRAME_GLOBAL and home.z == pytest.approx(488.0)
    # GLOBAL_RELATIVE_ALT_INT comes back as GLOBAL_RELATIVE_ALT, and DO_GRIPPER's
    # MAV_FRAME_MISSION as 0, as on ArduCopter SITL.
    _same(got[1:], items[1:], frames=lambda f: {6: 3, 5: 0, 2: 0}.get(f, f), first=1)
    assert swarm.state(1).current_seq == 1


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        (Item(16, *HOME, 10, frame=mavlink.MAV_FRAME_LOCAL_NED), "UNSUPPORTED_FRAME"),
        (Item(mavlink.MAV_CMD_DO_SET_SERVO, frame=2, p1=1, p2=1500), "UNSUPPORTED"),
        (Item(16, 95.0, 8.0, 10), "INVALID_PARAM5_X"),
        (Item(16, 47.0, 181.0, 10), "INVALID_PARAM6_Y"),
        (Item(16, *HOME, math.nan), "INVALID_PARAM7"),
        (Item(mavlink.MAV_CMD_NAV_LOITER_TIME, *HOME, 10, p1=-5), "INVALID_PARAM1"),
    ],
)
def test_bad_items_get_their_error_ack_and_leave_the_old_mission(px4, item, expected):
    _swarm, c = px4
    old = _mission(3)
    assert c.upload(old)[0] == ACCEPTED
    result, _ = c.upload([takeoff(), item, release()])
    assert result == getattr(mavlink, f"MAV_MISSION_{expected}")
    _same(c.download(), old)


def test_too_many_items_is_no_space(px4):
    _swarm, c = px4
    c.mav.mission_count_send(1, 1, 21, 0)
    ack = c.recv("MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE


def test_item_beyond_the_count_is_not_taken_and_the_upload_goes_on(px4, ardupilot):
    # As ArduPilot and PX4 do (MissionItemProtocol.cpp, mavlink_mission.cpp): an
    # item other than the one expected is dropped; ArduPilot says
    # INVALID_SEQUENCE, PX4 nothing; the upload goes on.
    for (_swarm, c), nack in ((px4, None), (ardupilot, mavlink.MAV_MISSION_INVALID_SEQUENCE)):
        c.mav.mission_count_send(1, 1, 2, 0)
        first = c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST"])
        assert first.seq == 0
        c.send_item(5, waypoint(*HOME))
        ack = c.recv("MISSION_ACK", 0.5)
        assert (ack.type if ack else None) == nack
        c.send_item(0, takeoff())  # (PX4's timer has asked for 0 again meanwhile)
        assert c.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST"], cond=lambda m: m.seq == 1)
        c.send_item(1, waypoint(*HOME))
        assert c.recv("MISSION_ACK").type == ACCEPTED


def test_fence_and_rally_are_refused_with_their_mission_type(px4):
    _swarm, c = px4
    for mtype in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY):
        c.mav.mission_count_send(1, 1, 3, mtype)
        ack = c.recv("MISSION_ACK")
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, mtype)
        c.mav.mission_request_list_send(1, 1, mtype)
        ack = c.recv("MISSION_ACK")
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, mtype)


def test_refused_uploads_are_denied_and_change_nothing(px4):
    swarm, c = px4
    old = _mission(3)
    assert c.upload(old)[0] == ACCEPTED
    swarm.vehicle(1).refuse_uploads()
    assert c.upload(_mission(5))[0] == mavlink.MAV_MISSION_DENIED
    c.mav.mission_clear_all_send(1, 1, 0)
    assert c.recv("MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    swarm.vehicle(1).refuse_uploads(False)
    _same(c.download(), old)


def test_abandoned_upload_is_re_requested_then_given_up_silently_and_old_mission_kept(px4):
    _swarm, c = px4
    old = _mission(3)
    assert c.upload(old)[0] == ACCEPTED
    c.mav.mission_count_send(1, 1, 4, 0)
    first = c.recv("MISSION_REQUEST_INT")
    c.send_item(0, takeoff())
    t0 = time.monotonic()
    requests, acks, gave_up = [], [], None
    while time.monotonic() - t0 < 10 and gave_up is None:
        msg = c.recv(["MISSION_REQUEST_INT", "MISSION_ACK", "STATUSTEXT"], 5)
        if msg is None:
            break
        if msg.get_type() == "MISSION_ACK":
            acks.append(msg.type)
        elif msg.get_type() == "STATUSTEXT":
            gave_up = msg.text if msg.text.startswith("Operation timeout") else None
        else:
            requests.append(msg.seq)
    assert first.seq == 0
    # As PX4 (mavlink_mission.cpp): re-request the missing item every 250 ms, give
    # up after 5 s without an item, with a STATUSTEXT and no MISSION_ACK.
    waited = time.monotonic() - t0
    assert gave_up == "Operation timeout\t" and acks == [], (gave_up, acks)
    assert set(requests) == {1} and 15 <= len(requests) <= 21, requests
    assert 4.5 <= waited <= 6.5, waited
    assert c.recv("MISSION_ACK", 0.5) is None
    # The item the uploader sends next finds no transfer: MAV_MISSION_ERROR.
    c.send_item(1, waypoint(*offset(*HOME, 100.0, 50.0)))
    ack = c.recv("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ERROR
    _same(c.download(), old)


def test_abandoned_upload_on_ardupilot_is_cancelled_with_its_text(ardupilot):
    # As ArduPilot (MissionItemProtocol::update), held to SITL in
    # tests/test_sitl_mission.py: 8 s after the last item, OPERATION_CANCELLED and
    # "Mission upload timeout"; an item after it gets MAV_MISSION_ERROR.
    swarm, c = ardupilot
    c.mav.mission_count_send(1, 1, 3, 0)
    assert c.recv("MISSION_REQUEST").seq == 0
    c.send_item(0, takeoff())
    t0 = time.monotonic()
    ack = c.recv("MISSION_ACK", 12)
    assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert 7.0 <= time.monotonic() - t0 <= 9.5
    assert "Mission upload timeout" in swarm.vehicle(1).statustexts()
    c.send_item(1, waypoint(*offset(*HOME, 100.0, 50.0)))
    ack = c.recv("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ERROR


def test_duplicates_and_out_of_order_items_are_dropped_the_upload_goes_on(px4, ardupilot):
    for (_swarm, c), nack in ((px4, None), (ardupilot, mavlink.MAV_MISSION_INVALID_SEQUENCE)):
        items = _mission(4)
        request = ["MISSION_REQUEST_INT", "MISSION_REQUEST"]
        c.mav.mission_count_send(1, 1, 4, 0)
        assert c.recv(request).seq == 0
        c.send_item(0, items[0])
        assert c.recv(request, cond=lambda m: m.seq == 1) is not None
        for seq in (2, 0, 3):  # out of order, a duplicate, out of order
            c.send_item(seq, items[seq])
            ack = c.recv("MISSION_ACK", 0.3)
            assert (ack.type if ack else None) == nack
        for seq in (1, 2, 3):
            c.send_item(seq, items[seq])
            if seq < 3:
                assert c.recv(request, cond=lambda m, s=seq: m.seq == s + 1) is not None
        assert c.recv("MISSION_ACK").type == ACCEPTED
        # The last item again (our ACK lost): PX4 ACKs it again, ArduPilot says
        # ERROR as it does for any item when no upload runs.
        c.send_item(3, items[3])
        again = mavlink.MAV_MISSION_ERROR if nack else ACCEPTED
        assert c.recv("MISSION_ACK").type == again
        # A COUNT from the uploader again after item 0: ArduPilot restarts at
        # item 0, PX4 says it is busy and goes on with item 1.
        c.mav.mission_count_send(1, 1, 2, 0)
        assert c.recv(request).seq == 0
        c.send_item(0, items[0])
        assert c.recv(request, cond=lambda m: m.seq == 1) is not None
        c.mav.mission_count_send(1, 1, 2, 0)
        if nack:
            assert c.recv(request, cond=lambda m: m.seq == 0) is not None
        else:
            assert c.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ERROR
        c.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)


def test_download_beyond_count_is_invalid_sequence(px4):
    _swarm, c = px4
    assert c.upload(_mission(3))[0] == ACCEPTED
    c.mav.mission_request_int_send(1, 1, 7, 0)
    assert c.recv("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_clear_all_px4_and_ardupilot(px4, ardupilot):
    for (swarm, c), left in ((px4, 0), (ardupilot, 1)):
        items = _mission(3) if left == 0 else [waypoint(*HOME), *_mission(3)]
        assert c.upload(items)[0] == ACCEPTED
        c.mav.mission_clear_all_send(1, 1, 0)
        assert c.recv("MISSION_ACK").type == ACCEPTED
        assert len(c.download()) == left  # ArduPilot keeps its home item
        assert len(swarm.state(1).mission) == left


def test_set_current_by_message_and_by_command(px4):
    swarm, c = px4
    assert c.upload(_mission(4))[0] == ACCEPTED
    c.mav.mission_set_current_send(1, 1, 2)
    cur = c.recv("MISSION_CURRENT", cond=lambda m: m.seq == 2)
    assert cur is not None and cur.total == 4
    # PX4 SIH SITL has no DO_SET_MISSION_CURRENT (test_sitl_mission.py); ArduPilot's
    # is tested in test_stub_ardupilot_flight.py.
    unsupported = mavlink.MAV_RESULT_UNSUPPORTED
    assert c.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == unsupported
    assert swarm.state(1).current_seq == 2


def test_upload_and_download_under_30_percent_loss_each_way():
    swarm, c = _vehicle(loss=0.3, seed=7)
    try:
        items = _mission(12)
        result, _ = c.upload(items, timeout=60)
        assert result == ACCEPTED
        _same(c.download(timeout=60), items)
        stats = swarm.vehicle(1).link_stats()
        assert stats["lost_in"] > 0 and stats["lost_out"] > 0
    finally:
        c.close()
        swarm.stop()


def test_empty_upload_clears(px4):
    _swarm, c = px4
    assert c.upload(_mission(3))[0] == ACCEPTED
    c.mav.mission_count_send(1, 1, 0, 0)
    assert c.recv("MISSION_ACK").type == ACCEPTED
    assert c.download() == []


def test_failed_upload_keeps_flying_the_old_mission():
    swarm, c = _vehicle(speedup=20)
    try:
        far = offset(*HOME, 3000.0)
        assert c.upload([takeoff(20), waypoint(*far, alt=20), rtl()])[0] == ACCEPTED
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == 0
        assert swarm.wait_until(lambda s: s.state(1).reached == (0,), 10)
        result, _ = c.upload([takeoff(), Item(16, *HOME, 10, frame=1)])
        assert result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        state = swarm.state(1)
        assert len(state.mission) == 3 and state.current_seq == 1 and not state.landed
    finally:
        c.close()
        swarm.stop()
