"""Client side of the mission protocol against MAVSDK's vehicle side and scripted peers."""

from __future__ import annotations

import math
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle
from uav_bridge.connection import Connection
from uav_bridge.mission_items import MissionItem, build_mission
from uav_bridge.mission_protocol import (
    ACK_ERRORS,
    ITEM_TIMEOUT_S,
    MIN_HANDSHAKE_TIMEOUT_S,
    MIN_ITEM_TIMEOUT_S,
    MissionAckError,
    MissionGenericError,
    MissionInvalidParamError,
    MissionNoSpaceError,
    MissionTimeoutError,
    RttEstimator,
    Upload,
    run_transfer,
)
from uav_bridge.vehicle import ArmError, CommandError

FAST = {"timeout": 0.3, "item_timeout": 0.1}


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _mission(n_targets: int = 4, autopilot: str = "px4"):
    targets = [(47.39 + 0.001 * k, 8.54 + 0.0013 * k) for k in range(1, n_targets + 1)]
    return build_mission(targets, autopilot=autopilot, depot=(47.3977419, 8.5455938))


@pytest.fixture
def conn():
    with Connection("udpin:127.0.0.1:0", stream_rates={}) as c:
        c.port = c.links[0].local_address[1]
        yield c


# ----------------------------------------------------------------------------- MAVSDK


class _MavsdkVehicle:
    def __init__(self, port: int) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.mission_raw_server import MissionRawServer

        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self.sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        self.server = MissionRawServer(self.sdk.server_component())
        self.received = []
        self.event = threading.Event()
        self.server.subscribe_incoming_mission(self._incoming)

    def _incoming(self, result, plan, _):
        self.received.append((result, plan.mission_items))
        self.event.set()

    def close(self):
        self.sdk.destroy()


def test_mavsdk_receives_our_mission_item_by_item(conn):
    """MAVSDK's MissionRawServer is an independent implementation: what it stores
    must equal what we sent, field by field."""
    from mavsdk.plugins.mission_raw_server import MissionRawServerResult

    peer = _MavsdkVehicle(conn.port)
    try:
        vehicle = conn.wait_vehicle(timeout=10)
        mission = _mission(6)
        seen = []
        report = vehicle.upload_mission(mission, progress=lambda d, t: seen.append((d, t)))
        assert report.verified and report.count == len(mission.items) == 15
        assert seen[-1] == (15, 15) and [d for d, _ in seen] == sorted(d for d, _ in seen)
        assert peer.event.wait(10)
        result, got = peer.received[-1]
        assert result == MissionRawServerResult.SUCCESS
        assert len(got) == len(mission.items)
        for ours, theirs in zip(mission.items, got, strict=True):
            for name in ("seq", "frame", "command", "current", "autocontinue", "x", "y"):
                assert getattr(theirs, name) == getattr(ours, name), (ours.seq, name)
            for name in ("param1", "param2", "param3", "param4", "z"):
                a, b = _f32(getattr(ours, name)), getattr(theirs, name)
                assert (math.isnan(a) and math.isnan(b)) or a == b, (ours.seq, name)
            assert theirs.mission_type == 0
        # And it reads back the same (our download against MAVSDK's server).
        back = vehicle.download_mission()
        assert [(i.seq, i.command, i.x, i.y) for i in back] == [
            (i.seq, i.command, i.x, i.y) for i in mission.items
        ]
    finally:
        peer.close()


def test_mavsdk_second_upload_replaces_the_first(conn):
    peer = _MavsdkVehicle(conn.port)
    try:
        vehicle = conn.wait_vehicle(timeout=10)
        vehicle.upload_mission(_mission(5))
        small = _mission(1)
        vehicle.upload_mission(small)
        assert len(vehicle.download_mission()) == len(small.items) == 5
    finally:
        peer.close()


# ----------------------------------------------------------------------------- scripted peers


def test_legacy_mission_request_and_download(conn):
    with ScriptedVehicle(conn.port, legacy_requests=True) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        mission = _mission(3)
        vehicle.upload_mission(mission)
        assert [m.get_type() for m in peer.mission] == ["MISSION_ITEM_INT"] * len(mission.items)
        assert [m.seq for m in peer.mission] == list(range(len(mission.items)))


def test_out_of_order_requests(conn):
    order = [0, 2, 1, 4, 3, 6, 5, 8, 7, 9]  # the first is 0, as the spec says
    with ScriptedVehicle(conn.port, request_order=order) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        items = [
            MissionItem(k, 6, 16, x=470000000 + k, y=80000000 - k, z=float(k)) for k in range(10)
        ]
        vehicle.upload_mission(items)
        assert [(m.seq, m.x, m.y, m.z) for m in peer.mission] == [
            (i.seq, i.x, i.y, i.z) for i in items
        ]


@pytest.mark.parametrize("result", sorted(ACK_ERRORS))
def test_each_error_ack_is_a_typed_exception(conn, result):
    with ScriptedVehicle(conn.port, ack_result=result):
        vehicle = conn.wait_vehicle(timeout=10)
        cls = ACK_ERRORS[result]
        with pytest.raises(cls) as info:
            # INVALID_SEQUENCE is waited out for a vehicle's 1 s re-request per re-send
            vehicle.upload_mission(_mission(2), **FAST, retries=2)
        name = mavlink.enums["MAV_MISSION_RESULT"][result].name
        assert name in str(info.value) and info.value.result_name == name
        assert isinstance(info.value, MissionAckError) and isinstance(info.value, ValueError)
        if cls is MissionInvalidParamError:
            assert info.value.param == result - mavlink.MAV_MISSION_INVALID_PARAM1 + 1


def test_error_ack_on_clear_and_distinct_classes(conn):
    assert len({ACK_ERRORS[r] for r in ACK_ERRORS}) == 9  # param1..7 share one class
    with ScriptedVehicle(conn.port, ack_result=mavlink.MAV_MISSION_NO_SPACE):
        vehicle = conn.wait_vehicle(timeout=10)
        with pytest.raises(MissionNoSpaceError, match="clear"):
            vehicle.clear_mission(**{"timeout": 0.3})


def test_silent_vehicle_times_out_after_retries(conn):
    with ScriptedVehicle(conn.port, silent_after_count=True) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        t0 = time.monotonic()
        with pytest.raises(MissionTimeoutError, match="no MISSION_REQUEST after MISSION_COUNT"):
            vehicle.upload_mission(_mission(1), retries=3, **FAST)
        assert time.monotonic() - t0 >= 4 * 0.3 - 0.05
        assert peer.received_types.count("MISSION_COUNT") == 4  # 1 + 3 retries


def test_lost_final_ack_is_settled_by_verification(conn):
    with ScriptedVehicle(conn.port, drop_final_ack=100):
        vehicle = conn.wait_vehicle(timeout=10)
        mission = _mission(2)
        report = vehicle.upload_mission(mission, retries=2, **FAST)
        assert report.verified
        with pytest.raises(MissionTimeoutError, match="no MISSION_ACK after the last item"):
            vehicle.upload_mission(mission, verify=False, retries=2, **FAST)


def test_upload_download_clear_over_30_percent_loss_each_way(conn):
    with ScriptedVehicle(conn.port, loss=0.3, seed=4) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        mission = _mission(5)
        report = vehicle.upload_mission(mission, retries=20, **FAST)
        assert report.verified and report.resends > 0
        assert len(peer.mission) == len(mission.items)
        assert len(vehicle.download_mission(retries=20, **FAST)) == len(mission.items)
        vehicle.clear_mission(retries=20, timeout=0.3)
        assert vehicle.download_mission(retries=20, **FAST) == []


def test_empty_upload_is_a_clear(conn):
    with ScriptedVehicle(conn.port) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        vehicle.upload_mission(_mission(1))
        assert peer.mission
        vehicle.upload_mission([])
        assert peer.mission == []


def test_items_must_be_numbered(conn):
    with ScriptedVehicle(conn.port):
        vehicle = conn.wait_vehicle(timeout=10)
        with pytest.raises(ValueError, match=r"item 1 .*seq.* 5"):
            vehicle.upload_mission([MissionItem(0, 6, 16), MissionItem(5, 6, 16)])


def test_command_refusal_and_timeout(conn):
    denied = {mavlink.MAV_CMD_MISSION_START: [mavlink.MAV_RESULT_DENIED]}
    with ScriptedVehicle(conn.port, command_results=denied) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        with pytest.raises(CommandError, match="MAV_CMD_MISSION_START refused: MAV_RESULT_DENIED"):
            vehicle.start_mission(arm=False)
        vehicle.start_mission(arm=False)
        assert [c.command for c in peer.commands] == [mavlink.MAV_CMD_MISSION_START] * 2
        peer.loss = 1.0
        with pytest.raises(TimeoutError, match="no COMMAND_ACK"):
            vehicle.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, timeout=0.1, retries=2)


def test_start_arms_first_retrying_until_the_position_estimate(conn):
    refusals = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [mavlink.MAV_RESULT_FAILED] * 2}
    with ScriptedVehicle(
        conn.port, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, command_results=refusals
    ) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        vehicle.start_mission(arm_timeout=10)
        sent = [c.command for c in peer.commands]
        assert sent[0] == mavlink.MAV_CMD_DO_SET_MODE  # ArduPilot arms in GUIDED
        assert sent.count(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 3
        assert sent[-1] == mavlink.MAV_CMD_MISSION_START


def test_arm_gives_up_quoting_the_statustext(conn):
    refusals = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [mavlink.MAV_RESULT_FAILED] * 100}
    with ScriptedVehicle(conn.port, command_results=refusals):
        vehicle = conn.wait_vehicle(timeout=10)
        with pytest.raises(ArmError, match=r"did not arm within 0.5 s.*Need Position Estimate"):
            vehicle.arm(timeout=0.5, retry_interval=0.1)


def test_item_reached_events(conn):
    with ScriptedVehicle(conn.port) as peer:
        vehicle = conn.wait_vehicle(timeout=10)
        seen = []
        vehicle.on_item_reached(seen.append)
        peer.reach(2)
        vehicle.wait_reached(2, timeout=10)
        assert vehicle.reached.get(timeout=5) == 2
        assert seen == [2] and vehicle.telemetry.items_reached == (2,)


# ----------------------------------------------------------------------------- timers


class _Sink:
    sysid, compid = 1, 1

    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def test_rtt_estimator_follows_rfc6298():
    rtt = RttEstimator()
    assert rtt.timeout(0.25) == 0.25  # nothing measured yet: the spec's timeout
    rtt.add(0.1)
    assert (rtt.srtt, rtt.rttvar) == pytest.approx((0.1, 0.05))
    rtt.add(0.2)
    assert rtt.rttvar == pytest.approx(0.75 * 0.05 + 0.25 * 0.1)
    assert rtt.srtt == pytest.approx(0.875 * 0.1 + 0.125 * 0.2)
    assert rtt.timeout(1.0) == pytest.approx(rtt.srtt + 4 * rtt.rttvar)
    assert rtt.timeout(0.2) == 0.2  # never above the spec's bound
    fast = RttEstimator()
    fast.add(0.0002)
    assert fast.timeout(0.25) == MIN_ITEM_TIMEOUT_S
    assert fast.timeout(1.5, MIN_HANDSHAKE_TIMEOUT_S) == MIN_HANDSHAKE_TIMEOUT_S


def test_item_waits_adapt_and_keep_karns_rule():
    rtt = RttEstimator()
    rtt.add(0.0002)
    sink = _Sink()
    items = [MissionItem(k, 6, 16) for k in range(3)]
    up = Upload(sink, items, rtt=rtt, retries=10)
    up.begin()
    assert up.wait_s == MIN_HANDSHAKE_TIMEOUT_S  # MISSION_COUNT, adapted
    request = mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0)
    up.handle(request)
    assert sink.sent[-1].get_type() == "MISSION_ITEM_INT" and sink.sent[-1].seq == 0
    assert up.wait_s == MIN_ITEM_TIMEOUT_S
    assert up.budget_s == pytest.approx(11 * ITEM_TIMEOUT_S)  # the spec's schedule
    srtt = rtt.srtt
    for _ in range(7):
        up.on_timeout()
    # A loss is noise, not congestion: the wait stays the link's, not doubled.
    assert up.wait_s == MIN_ITEM_TIMEOUT_S and sink.sent[-1].seq == 0
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 1, 0))
    assert rtt.srtt == srtt  # the answer to a re-sent item is no sample
    assert up.retries_left == 10  # progress resets the retry budget


class _SlowVehicle:
    """Answers every message of an upload `delay` seconds after it, on a thread of
    its own (as the link's reader thread would hand the answers in)."""

    sysid, compid = 1, 1

    def __init__(self, delay: float):
        self.delay = delay
        self.transfer = None
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            answer = mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0)
        elif kind == "MISSION_ITEM_INT" and msg.seq + 1 < len(self.transfer.items):
            answer = mavlink.MAVLink_mission_request_int_message(255, 190, msg.seq + 1, 0)
        elif kind == "MISSION_ITEM_INT":
            answer = mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0)
        else:
            return
        threading.Timer(self.delay, self.transfer.on_message, (answer,)).start()


def test_the_wait_for_an_answer_runs_from_the_message_last_sent():
    # Each answer comes 0.12 s after its message, well within the 0.3 s wait. Timed
    # from when the caller began to wait, the wait ended 0.06 s after item 1 went
    # out and re-sent it (and so on): re-sends on a link that lost nothing.
    vehicle = _SlowVehicle(0.12)
    items = [MissionItem(k, 6, 16) for k in range(5)]
    up = Upload(vehicle, items, timeout=0.3, item_timeout=0.3, retries=3)
    vehicle.transfer = up
    t0 = time.perf_counter()
    assert run_transfer(up, lambda transfer: None) == 0
    assert up.resends == 0
    assert [m.get_type() for m in vehicle.sent] == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 5
    assert time.perf_counter() - t0 == pytest.approx(6 * 0.12, abs=0.15)


def test_retries_go_on_until_the_time_budget_is_spent_then_cancel():
    rtt = RttEstimator()
    rtt.add(0.0002)
    sink = _Sink()
    up = Upload(sink, [MissionItem(0, 6, 16), MissionItem(1, 6, 16)], rtt=rtt, retries=2)
    up.begin()
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0))
    t0 = time.perf_counter()
    while not up.done.is_set():
        time.sleep(up.wait_s)
        up.on_timeout()
    spent = time.perf_counter() - t0
    # Far more than 2 re-sends, within the 3 * 250 ms the spec's schedule takes.
    assert up.resends > 10 and 3 * ITEM_TIMEOUT_S <= spent < 3 * ITEM_TIMEOUT_S + 0.2
    assert isinstance(up.error, MissionTimeoutError)
    last = sink.sent[-1]
    assert last.get_type() == "MISSION_ACK"
    assert last.type == mavlink.MAV_MISSION_OPERATION_CANCELLED


def test_ardupilot_nacks_of_duplicates_do_not_end_an_upload():
    sink = _Sink()
    up = Upload(sink, [MissionItem(0, 6, 16), MissionItem(1, 6, 16)], retries=3)
    up.begin()
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0))
    nack = mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_INVALID_SEQUENCE, 0)
    up.handle(nack)  # our item 0 re-sent: ArduPilot says so and goes on
    assert not up.done.is_set()
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 1, 0))
    up.on_timeout()  # the final ACK lost: item 1 again, which ArduPilot no longer expects
    up.handle(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ERROR, 0))
    assert up.done.is_set() and up.error is None
    assert isinstance(up.unconfirmed, MissionGenericError)
    # The same error before any re-send may be PX4 busy with an upload our ids
    # left: cancelled and started afresh, once; the second is the vehicle's verdict.
    sink = _Sink()
    other = Upload(sink, [MissionItem(0, 6, 16)], retries=3)
    other.begin()
    error = mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ERROR, 0)
    for _ in range(2):
        other.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0))
        other.handle(error)
        if not other.done.is_set():
            sent = [m.get_type() for m in sink.sent[-2:]]
            assert sent == ["MISSION_ACK", "MISSION_COUNT"], sent
            assert sink.sent[-2].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert isinstance(other.error, MissionGenericError)


def test_a_request_beyond_item_0_before_item_0_is_another_uploads_and_unanswered():
    # PX4 re-asks every 250 ms for the items of an upload a killed ground station
    # with our ids left; answered, it took our items into that one (PX4 SITL).
    sink = _Sink()
    up = Upload(sink, [MissionItem(k, 6, 16) for k in range(3)], retries=3)
    up.begin()
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 1, 0))
    assert [m.get_type() for m in sink.sent] == ["MISSION_COUNT"]
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0))
    up.handle(mavlink.MAVLink_mission_request_int_message(255, 190, 1, 0))
    assert [getattr(m, "seq", None) for m in sink.sent[1:]] == [0, 1]


def test_any_request_order_gives_the_exact_mission(conn):
    """Property: whatever order the vehicle asks for the items in after item 0
    (duplicates of the transfer's own retries included), it ends up holding
    exactly ours."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    with ScriptedVehicle(conn.port) as peer:
        vehicle = conn.wait_vehicle(timeout=10)

        # Item 0 first (the spec; a request for another first is not ours), then any.
        orders = st.permutations(range(1, 8)).map(lambda rest: [0, *rest])

        @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
        @given(order=orders, lat0=st.integers(-900_000_000, 899_999_000))
        def check(order, lat0):
            peer.order = list(order)
            items = [MissionItem(k, 6, 16, x=lat0 + k, y=-k, z=float(k)) for k in range(8)]
            vehicle.upload_mission(items, verify=True)
            assert [(m.seq, m.x, m.y, m.z) for m in peer.mission] == [
                (i.seq, i.x, i.y, i.z) for i in items
            ]

        check()
