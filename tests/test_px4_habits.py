"""PX4's wire habits, handled on purpose (uav_bridge.autopilot_habits): on the stub's
PX4 flavour and, when the binaries are there, on PX4 SITL (SIH) at speed factor 5.

Peer lock, MISSION_ITEM_REACHED sent 11 times, DO_GRIPPER's IN_PROGRESS then
ACCEPTED, battery percentages that round differently, MISSION_CURRENT total
65535 without a mission.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import BatteryPack, Swarm
from sim_stub.battery import Battery
from tests.sitl import sitl
from uav_bridge.autopilot_habits import NO_MISSION_TOTAL, udpout_bind_port
from uav_bridge.connection import Connection, parse_url
from uav_bridge.mission_items import MissionItem
from uav_bridge.telemetry import TelemetryTracker
from uav_bridge.vehicle import Vehicle

REPO = Path(__file__).resolve().parents[1]
GRIPPER = mavlink.MAV_CMD_DO_GRIPPER
RELEASE, GRAB = mavlink.GRIPPER_ACTION_RELEASE, mavlink.GRIPPER_ACTION_GRAB
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def _stub_url(swarm: Swarm, sysid: int = 1, option: str = "") -> str:
    return f"udpout:127.0.0.1:{swarm.vehicle(sysid).address[1]}{option}"


def _watch(vehicle: Vehicle, kinds: set[str]) -> list:
    """Every message of `kinds` the vehicle's reader sees, repeats and all."""
    seen: list = []
    update = vehicle.tracker.update

    def hook(msg, now=None):
        update(msg, now)  # first: what `seen` shows, the telemetry has taken in
        if msg.get_type() in kinds:
            seen.append((time.monotonic(), msg))

    vehicle.tracker.update = hook
    return seen


def _count_commands(vehicle: Vehicle, command: int) -> list[int]:
    """The confirmation field of each COMMAND_LONG `command` the bridge sends."""
    sent: list[int] = []
    send = vehicle.send

    def counting(msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == command:
            sent.append(msg.confirmation)
        send(msg)

    vehicle.send = counting
    return sent


def _wait(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


# ----------------------------------------------------------------------------- peer lock


def test_bind_option_and_default_local_port():
    assert parse_url("udpout:127.0.0.1:18570?bind=24550").bind == 24550
    assert parse_url("udpout://127.0.0.1:18570?bind=0").bind == 0
    assert parse_url("udpout:127.0.0.1:18570").bind is None
    assert str(parse_url("udpout:127.0.0.1:18570?bind=7")) == "udpout:127.0.0.1:18570?bind=7"
    for bad, fragment in [
        ("udpin:127.0.0.1:14550?bind=1", "only for udpout"),
        ("udpout:127.0.0.1:14550?port=1", "unknown option"),
        ("udpout:127.0.0.1:14550?bind=x", "not a number"),
        ("udpout:127.0.0.1:14550?bind=70000", "outside"),
    ]:
        with pytest.raises(ValueError, match=fragment):
            parse_url(bad)
    assert [udpout_bind_port(p) for p in (18570, 18571, 14580, 65000)] == [
        24570,
        24571,
        20580,
        59000,
    ]


def test_stub_px4_answers_only_its_first_peer_and_a_new_connection_is_heard_again():
    with Swarm(1, autopilot="px4", speedup=20) as swarm:
        url = _stub_url(swarm)
        for _ in range(2):  # a reconnect: a new Connection, the same local port
            with Connection(url, stream_rates={}) as conn:
                assert conn.wait_vehicle(1, timeout=3).autopilot == "px4"
        port = udpout_bind_port(swarm.vehicle(1).address[1])
        assert swarm.vehicle(1).locked_peer == ("127.0.0.1", port)
        # From any other port it is silent, as PX4 SITL (what the default port is for) ...
        with Connection(url + "?bind=0", stream_rates={}) as conn:
            with pytest.raises(TimeoutError):
                conn.wait_vehicle(1, timeout=1.5)
            # ... yet it still executes what that port sends.
            conn.links[0].send(
                mavlink.MAVLink_command_long_message(1, 1, GRIPPER, 0, 1, RELEASE, 0, 0, 0, 0, 0)
            )
            assert _wait(lambda: swarm.state(1).payload == 4, 2)


def test_stub_ardupilot_has_no_peer_lock():
    with Swarm(1, autopilot="ardupilot", speedup=20) as swarm:
        for option in ("", "?bind=0"):
            with Connection(_stub_url(swarm, option=option), stream_rates={}) as conn:
                assert conn.wait_vehicle(1, timeout=3).autopilot == "ardupilot"


def test_local_port_taken_warns_by_default_and_fails_when_asked_for(caplog):
    with Swarm(1, autopilot="ardupilot", speedup=20) as swarm:
        url = _stub_url(swarm)
        port = udpout_bind_port(swarm.vehicle(1).address[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
            holder.bind(("127.0.0.1", port))
            with caplog.at_level(logging.WARNING), Connection(url, stream_rates={}) as conn:
                assert conn.links[0].local_address[1] != port
                conn.wait_vehicle(1, timeout=3)  # a vehicle without a lock still answers
            assert f"local port {port} is taken" in caplog.text
            with pytest.raises(OSError, match=f"local port {port}: .*bind=0"):
                Connection(f"{url}?bind={port}", stream_rates={})


# ----------------------------------------------------------------------------- items reached


def _bare_vehicle() -> Vehicle:
    conn = SimpleNamespace(source_system=255, source_component=190, lost_timeout=3.0)
    hb = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    hb._header = SimpleNamespace(srcSystem=1, srcComponent=1)
    return Vehicle(conn, "link", None, hb)


def _reached(seq: int):
    # As from the vehicle's autopilot (report_filter drops other components' reports).
    msg = mavlink.MAVLink_mission_item_reached_message(seq)
    msg._header = SimpleNamespace(srcSystem=1, srcComponent=1)
    return msg


def test_repeats_of_the_last_seq_are_dropped_until_another_seq_or_a_new_mission():
    v = _bare_vehicle()
    seen = []
    v.on_item_reached(seen.append)
    for seq in (0, 0, 0, 1, 1, 2, 2, 2, 0, 0):  # 0 again after 2: a restart
        v._on_message("link", _reached(seq), None)
    assert seen == [0, 1, 2, 0]
    assert [v.reached.get_nowait() for _ in range(4)] == [0, 1, 2, 0] and v.reached.empty()
    v._last_reached = None  # what an upload or a clear does (here without a link)
    v._on_message("link", _reached(0), None)
    assert seen[-1] == 0 and len(seen) == 5


def test_stub_px4_repeats_reached_ten_times_and_the_bridge_reports_each_once():
    with Swarm(1, autopilot="px4", speedup=50) as swarm, Connection(_stub_url(swarm)) as conn:
        v = conn.wait_vehicle(1, timeout=3)
        raw = _watch(v, {"MISSION_ITEM_REACHED"})
        lat, lon = swarm.state(1).home[:2]
        x, y = round(lat * 1e7), round(lon * 1e7)
        items = [
            MissionItem(0, FRAME, mavlink.MAV_CMD_NAV_TAKEOFF, x=x, y=y, z=10),
            MissionItem(1, FRAME, mavlink.MAV_CMD_NAV_WAYPOINT, x=x + 3000, y=y, z=10),
            MissionItem(2, FRAME, mavlink.MAV_CMD_NAV_LAND, x=x + 3000, y=y, z=0),
        ]
        copies = lambda seq: sum(m.seq == seq for _, m in raw)  # noqa: E731
        v.upload_mission(items)
        v.start_mission()
        assert _wait(lambda: swarm.state(1).reached == (0, 1, 2), 10)
        # The last item's copies: 10 more, 1 s apart in wall time, then no more.
        assert _wait(lambda: copies(2) == 11, 13)
        time.sleep(1.3)
        assert copies(2) == 11
        stamps = [t for t, m in raw if m.seq == 2]
        assert 0.8 < (stamps[-1] - stamps[1]) / 9 < 1.2
        assert [v.reached.get_nowait() for _ in range(v.reached.qsize())] == [0, 1, 2]
        assert v.telemetry.items_reached == (0, 1, 2)
        # A restart reaches 0 first: the same items are reported again.
        v.start_mission()
        assert _wait(lambda: v.reached.qsize() == 3, 10)
        assert [v.reached.get_nowait() for _ in range(3)] == [0, 1, 2]
        # A new mission stops the copies of the old one.
        assert _wait(lambda: copies(2) >= 13, 3)
        v.upload_mission(items)
        n = len(raw)
        time.sleep(1.5)
        assert len(raw) == n


# ----------------------------------------------------------------------------- COMMAND_ACK


def test_stub_px4_gripper_in_progress_then_accepted_is_one_command():
    with Swarm(1, autopilot="px4", speedup=1) as swarm, Connection(_stub_url(swarm)) as conn:
        v = conn.wait_vehicle(1, timeout=3)
        acks = _watch(v, {"COMMAND_ACK"})
        sent = _count_commands(v, GRIPPER)
        t0 = time.monotonic()
        # Far shorter than the 1 s to the final ACK: only IN_PROGRESS may hold off re-sends.
        assert v.command(GRIPPER, 1, RELEASE, timeout=0.2) == mavlink.MAV_RESULT_ACCEPTED
        assert time.monotonic() - t0 > 0.9
        assert sent == [0]  # no re-send
        results = [m.result for _, m in acks if m.command == GRIPPER]
        assert results == [IN_PROGRESS, mavlink.MAV_RESULT_ACCEPTED]
        assert swarm.state(1).payload == 4  # released once, not once per re-send
        # Already open: one ACCEPTED at once, as PX4 SITL.
        acks.clear()
        t0 = time.monotonic()
        v.command(GRIPPER, 1, RELEASE, timeout=0.2)
        assert time.monotonic() - t0 < 0.5
        assert [m.result for _, m in acks if m.command == GRIPPER] == [mavlink.MAV_RESULT_ACCEPTED]
        # IN_PROGRESS with no final ACK in time: an error, still no re-send.
        sent.clear()
        with pytest.raises(TimeoutError, match="IN_PROGRESS"):
            v.command(GRIPPER, 1, GRAB, timeout=0.2, progress_timeout=0.3)
        assert sent == [0]  # no re-send


# ----------------------------------------------------------------------------- battery, no mission


def _tracker() -> TelemetryTracker:
    return TelemetryTracker(1, 1, "px4", 2)


def _battery_status(percent: int):
    return mavlink.MAVLink_battery_status_message(
        0, 0, 0, 32767, [4000] * 4 + [65535] * 6, -100, -1, -1, percent
    )


def _sys_status(percent: int):
    return mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 16000, -100, percent, *[0] * 6)


def test_range_takes_battery_status_once_heard_and_never_flips_to_sys_status():
    t = _tracker()
    t.update(_sys_status(51))
    assert t.snapshot().battery_fraction == pytest.approx(0.51)  # all there is so far
    for msg in (_battery_status(50), _sys_status(51), _battery_status(50), _sys_status(51)):
        t.update(msg)
        assert t.snapshot().battery_fraction == pytest.approx(0.50)
    t.update(_battery_status(-1))  # unknown now: not SYS_STATUS's other rounding
    assert t.snapshot().battery_fraction is None


def test_mission_current_total_65535_is_no_mission():
    t = _tracker()
    t.update(mavlink.MAVLink_mission_current_message(0, NO_MISSION_TOTAL, 1))
    s = t.snapshot()
    assert s.mission_total == 0 and s.mission_current is None
    t.update(mavlink.MAVLink_mission_current_message(1, 3, mavlink.MISSION_STATE_ACTIVE))
    assert (t.snapshot().mission_total, t.snapshot().mission_current) == (3, 1)
    legacy = mavlink.MAVLink_mission_current_message(2)  # MAVLink 1: no total
    t.update(legacy)
    assert (t.snapshot().mission_total, t.snapshot().mission_current) == (3, 2)


def test_an_index_beyond_the_total_is_no_item_of_the_mission_on_board():
    # ArduCopter SITL, current item 6 of an 8-item mission, then a 3-item mission
    # uploaded: MISSION_CURRENT says seq 6, total 2 until the current item is set.
    t = _tracker()
    t.update(mavlink.MAVLink_mission_current_message(6, 7, mavlink.MISSION_STATE_ACTIVE))
    reports = t.current_reports
    t.update(mavlink.MAVLink_mission_current_message(6, 2, mavlink.MISSION_STATE_ACTIVE))
    s = t.snapshot()
    assert (s.mission_total, s.mission_current) == (2, None)  # not "past item 2"
    assert t.current_reports == reports
    t.update(mavlink.MAVLink_mission_current_message(1, 2, mavlink.MISSION_STATE_ACTIVE))
    assert (t.snapshot().mission_total, t.snapshot().mission_current) == (2, 1)


def test_stub_px4_battery_rounds_like_px4_and_the_bridge_keeps_one_source():
    with Swarm(1, autopilot="px4", speedup=1) as swarm, Connection(_stub_url(swarm)) as conn:
        v = conn.wait_vehicle(1, timeout=3)
        seen = _watch(v, {"BATTERY_STATUS", "SYS_STATUS", "MISSION_CURRENT"})
        swarm.vehicle(1).set_battery(0.502)
        time.sleep(2.5)
        last = {m.get_type(): m for _, m in seen}
        assert last["BATTERY_STATUS"].battery_remaining == 50
        assert last["SYS_STATUS"].battery_remaining == 51
        assert last["MISSION_CURRENT"].total == NO_MISSION_TOTAL
        for _ in range(20):
            assert v.telemetry.battery_fraction == pytest.approx(0.50)
            time.sleep(0.05)
        assert v.telemetry.mission_total == 0 and v.telemetry.mission_current is None


def test_stub_battery_floor_like_sim_bat_min_pct():
    battery = Battery(BatteryPack(hover_endurance_s=60, min_remaining=0.5))
    battery.hover(25)
    assert battery.remaining == pytest.approx(1 - 25 / 60)
    battery.hover(100)
    battery.fly(10_000)
    assert battery.remaining == pytest.approx(0.5)
    assert Battery(BatteryPack(hover_endurance_s=60)).remaining == 1.0


# ----------------------------------------------------------------------------- PX4 SITL

SPEED = 5.0  # SIH ran 4.7x the wall clock at factor 5 on 2 cores (ATTITUDE.time_boot_ms)


@pytest.fixture(scope="module")
def px4():
    # SIM_BAT_DRAIN 20 s: the 50 % clamp comes within the short flight below.
    with sitl("px4", 1, speedup=SPEED, params={"SIM_BAT_DRAIN": 20}) as vehicles:
        yield vehicles[0]


def _mrta_status(url: str, timeout: float) -> subprocess.CompletedProcess:
    code = "import sys; from uav_bridge.cli import main; sys.exit(main())"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    args = ["status", "--connect", url, "--timeout", f"{timeout:g}", "--listen", "0.3"]
    return subprocess.run(
        [sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=60
    )


def test_sitl_status_twice_in_a_row_sees_the_vehicle(px4):
    for _ in range(2):
        out = _mrta_status(px4.url, 10)
        assert out.returncode == 0, out.stderr
        assert " px4 " in out.stdout
    # The lock is real: from a new ephemeral port PX4 says nothing.
    out = _mrta_status(px4.url + "?bind=0", 1.5)
    assert out.returncode == 2 and "no HEARTBEAT" in out.stderr


def test_sitl_gripper_in_progress_then_accepted(px4):
    with Connection(px4.url, stream_rates={}) as conn:
        v = conn.wait_vehicle(px4.sysid, timeout=10)
        acks = _watch(v, {"COMMAND_ACK"})
        sent = _count_commands(v, GRIPPER)
        # The final ACK comes ~1 s simulated (0.2 s wall) after IN_PROGRESS: a
        # 0.1 s timeout would re-send, were IN_PROGRESS not heeded.
        assert v.command(GRIPPER, 1, RELEASE, timeout=0.1) == mavlink.MAV_RESULT_ACCEPTED
        assert sent == [0]  # no re-send
        results = [m.result for _, m in acks if m.command == GRIPPER]
        assert results == [IN_PROGRESS, mavlink.MAV_RESULT_ACCEPTED]
        v.command(GRIPPER, 1, GRAB, timeout=0.1)


def test_sitl_mission_reached_once_each_battery_from_one_source(px4):
    with Connection(px4.url) as conn:
        v = conn.wait_vehicle(px4.sysid, timeout=10)
        seen = _watch(v, {"MISSION_ITEM_REACHED", "BATTERY_STATUS", "SYS_STATUS"})
        assert _wait(lambda: v.telemetry.mission_total == 0 and v.telemetry.home, 10)
        assert v.telemetry.mission_current is None  # MISSION_CURRENT total 65535
        lat, lon = v.telemetry.home[:2]
        x, y = round(lat * 1e7), round(lon * 1e7)
        north = round(30 / 111_132 * 1e7)
        v.upload_mission(
            [
                MissionItem(0, FRAME, mavlink.MAV_CMD_NAV_TAKEOFF, x=x, y=y, z=10),
                MissionItem(1, FRAME, mavlink.MAV_CMD_NAV_WAYPOINT, x=x + north, y=y, z=10),
                MissionItem(2, FRAME, mavlink.MAV_CMD_NAV_LAND, x=x + north, y=y, z=0),
            ]
        )
        assert v.telemetry.mission_total == 3
        # PX4: arming in AUTO.MISSION starts the mission, no MISSION_START needed.
        v.set_mode("MISSION")
        v.arm(timeout=20)
        clamped = []  # range while BATTERY_STATUS says 50 and SYS_STATUS 51
        deadline = time.monotonic() + 25
        while v.telemetry.items_reached != (0, 1, 2) and time.monotonic() < deadline:
            last = {m.get_type(): m.battery_remaining for _, m in seen if "STATUS" in m.get_type()}
            if last == {"BATTERY_STATUS": 50, "SYS_STATUS": 51}:
                clamped.append(v.telemetry.battery_fraction)
            time.sleep(0.1)
        assert v.telemetry.items_reached == (0, 1, 2)
        copies = lambda seq: sum(  # noqa: E731
            m.get_type() == "MISSION_ITEM_REACHED" and m.seq == seq for _, m in seen
        )
        assert _wait(lambda: copies(2) == 11, 6), copies(2)
        assert [v.reached.get_nowait() for _ in range(v.reached.qsize())] == [0, 1, 2]
        # Clamped at SIM_BAT_MIN_PCT: 50 vs 51, and the range follows BATTERY_STATUS.
        assert len(clamped) > 5
        assert all(math.isclose(f, 0.50) for f in clamped), set(clamped)


def _sortie(v: Vehicle, east_m: float) -> list[MissionItem]:
    """Take off where the vehicle is, fly `east_m` east, land there."""
    x, y = round(v.telemetry.lat * 1e7), round(v.telemetry.lon * 1e7)
    e = round(east_m / 111_320 / math.cos(math.radians(v.telemetry.lat)) * 1e7)
    return [
        MissionItem(0, FRAME, mavlink.MAV_CMD_NAV_TAKEOFF, x=x, y=y, z=10),
        MissionItem(1, FRAME, mavlink.MAV_CMD_NAV_WAYPOINT, x=x, y=y + e, z=10),
        MissionItem(2, FRAME, mavlink.MAV_CMD_NAV_LAND, x=x, y=y + e, z=0),
    ]


@pytest.mark.parametrize("kind", ["sitl", "stub"])
def test_px4_ground_start_is_one_mission_start_that_arms_and_flies_from_item_0(kind, request):
    # A sortie that ends with a landing leaves PX4 disarmed in AUTO.MISSION, and
    # PX4 SITL keeps the current item (the landing) through the next upload. Armed
    # there it flew at once from that item, and the MISSION_START that followed
    # (late when the arm's ACK was lost) sent it back to item 0 past its release:
    # a second kit at 20 % loss (issue 13). PX4 arms for MISSION_START itself.
    with contextlib.ExitStack() as stack:
        if kind == "sitl":
            sitl_v = request.getfixturevalue("px4")
            url, sysid = sitl_v.url, sitl_v.sysid
        else:
            swarm = stack.enter_context(Swarm(1, autopilot="px4", speedup=20))
            url, sysid = _stub_url(swarm), 1
        conn = stack.enter_context(Connection(url))
        v = conn.wait_vehicle(sysid, timeout=10)
        assert _wait(lambda: v.telemetry.position_ready and not v.telemetry.armed, 30)
        v.upload_mission(_sortie(v, 30))
        v.start_mission(arm_timeout=20)
        assert _wait(lambda: 2 in v.telemetry.items_reached, 40), v.telemetry.items_reached
        assert _wait(lambda: not v.telemetry.armed and v.telemetry.mode == "MISSION", 30)
        v.upload_mission(_sortie(v, 30))
        arms = _count_commands(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        starts = _count_commands(v, mavlink.MAV_CMD_MISSION_START)
        while not v.reached.empty():
            v.reached.get_nowait()
        v.start_mission(arm_timeout=20)
        assert _wait(lambda: v.reached.qsize() >= 2, 40), v.telemetry.items_reached
        assert [v.reached.get_nowait() for _ in range(2)] == [0, 1]  # from item 0
        assert (arms, starts) == ([], [0])
