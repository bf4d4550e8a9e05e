"""Connection URLs, transports and vehicle discovery on real loopback sockets."""

from __future__ import annotations

import os
import threading
import time

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle, free_udp_port
from uav_bridge.connection import Connection, Endpoint, parse_url


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udpout:127.0.0.1:14555", Endpoint("udpout", "127.0.0.1", 14555)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpin:127.0.0.1:5760", Endpoint("tcpin", "127.0.0.1", 5760)),
        ("/dev/ttyUSB0,57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
        ("udpin://127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),
        ("udp://:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14555", Endpoint("udpout", "127.0.0.1", 14555)),
        ("tcp://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpout://127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpin://127.0.0.1:5760", Endpoint("tcpin", "127.0.0.1", 5760)),
        ("serial:///dev/ttyUSB0:921600", Endpoint("serial", device="/dev/ttyUSB0", baud=921600)),
    ],
)
def test_parse_both_url_forms(url, expected):
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    ("url", "fragment"),
    [
        ("", "empty"),
        ("udpin:127.0.0.1", "HOST:PORT"),
        ("udpin:127.0.0.1:port", "not a number"),
        ("udpin://127.0.0.1:70000", "outside 0..65535"),
        ("http://127.0.0.1:80", "unknown scheme"),
        ("/dev/ttyUSB0,fast", "baud rate"),
        ("serial:///dev/ttyUSB0", "serial://DEVICE:BAUD"),
        ("vehicle", "not a connection URL"),
        # Issue 13: what int() or a bare socket would have let through.
        ("udpin:127.0.0.1: 14550", "port ' 14550' is not a number"),
        ("udpin:127.0.0.1:+14550", "port '\\+14550' is not a number"),
        ("udpin:127.0.0.1:1_4550", "port '1_4550' is not a number"),
        ("udpin:127.0.0.1:\uff11\uff14\uff15\uff15\uff10", "is not a number"),
        ("udpin:127.0.0.1:-1", "port '-1' is not a number"),
        ("udpin:256.1.1.1:14550", "'256.1.1.1' is not an IPv4 address"),
        ("udpin:1.2.3:14550", "'1.2.3' is not an IPv4 address"),
        ("tcp:host name:5760", "'host name' is not a host name"),
        ("udpin:[::1]:14550", "IPv6 links are not supported"),
        ("udpin:127.0.0.1:14550:1", "is not a host name or IPv4 address"),
        ("tcp:127.0.0.1:0", "port 0 is only for udpin/tcpin"),
        ("udpout://127.0.0.1:0", "port 0 is only for udpin/tcpin"),
        ("udpout:127.0.0.1:14550?bind=70000", "bind port 70000 is outside 0..65535"),
        ("udpout:127.0.0.1:14550?bind=x", "bind port 'x' is not a number"),
        ("udpin:127.0.0.1:14550?bind=1", "only for udpout"),
        ("udpout:127.0.0.1:14550?speed=1", "unknown option"),
        ("/dev/ttyUSB0,0", "baud rate must be positive"),
        ("UDPIN:127.0.0.1:14550", "not a connection URL"),
    ],
)
def test_parse_errors_name_the_url(url, fragment):
    with pytest.raises(ValueError, match=fragment) as info:
        parse_url(url)
    assert url.strip() in str(info.value) or not url.strip()


@settings(max_examples=300, derandomize=True)
@given(
    url=st.text(max_size=30)
    | st.builds(
        "{}{}{}".format,
        st.sampled_from(
            ["udpin:", "udpout://", "tcp:", "tcpin://", "serial://", "/dev/x,", "udp:"]
        ),
        st.text(max_size=12),
        st.sampled_from(["", ":14550", ":0", ":70000", "?bind=1", ":1?bind=x"]),
    )
)
@example(url="?bind=1")  # no address, only a query: once said "empty" without naming it
def test_any_text_parses_or_is_one_line_naming_it(url):
    try:
        endpoint = parse_url(url)
    except ValueError as exc:
        message = str(exc)
        assert "\n" not in message and (repr(url) in message or not url.strip()), message
    else:
        assert 0 <= endpoint.port <= 65535 and (endpoint.kind != "serial" or endpoint.baud > 0)


def test_opening_errors_name_the_url():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
        # Was a bare "[Errno 98] Address already in use", naming no link.
        with pytest.raises(OSError, match=f"^connection '{url}': Address already in use$"):
            Connection(url, stream_rates={})


@given(
    kind=st.sampled_from(["udpin", "udpout", "tcp", "tcpin"]),
    host=st.sampled_from(["127.0.0.1", "localhost", "0.0.0.0"]),
    port=st.integers(0, 65535),
)
def test_url_forms_round_trip(kind, host, port):
    if port == 0 and kind in ("udpout", "tcp"):
        port = 1  # a vehicle's port: 0 is only for the listening kinds
    endpoint = Endpoint(kind, host, port)
    assert parse_url(endpoint.pymavlink_url()) == endpoint
    assert parse_url(endpoint.mavsdk_url()) == endpoint


@given(device=st.sampled_from(["/dev/ttyUSB0", "/dev/serial/by-id/x"]), baud=st.integers(1, 10**7))
def test_serial_forms_round_trip(device, baud):
    endpoint = Endpoint("serial", device=device, baud=baud)
    assert parse_url(endpoint.pymavlink_url()) == endpoint
    assert parse_url(endpoint.mavsdk_url()) == endpoint


def test_several_vehicles_on_one_link_and_several_links():
    with Connection("udpin:127.0.0.1:0", stream_rates={}) as conn:
        port_a = conn.links[0].local_address[1]
        link_b = conn.add_link("udpin://127.0.0.1:0")
        port_b = link_b.local_address[1]
        with (
            ScriptedVehicle(port_a, sysid=3, autopilot=mavlink.MAV_AUTOPILOT_PX4),
            ScriptedVehicle(port_a, sysid=7, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
            ScriptedVehicle(port_b, sysid=9, autopilot=mavlink.MAV_AUTOPILOT_PX4),
        ):
            vehicles = conn.wait_vehicles(3, timeout=10)
            assert [(v.sysid, v.compid, v.autopilot) for v in vehicles] == [
                (3, 1, "px4"),
                (7, 1, "ardupilot"),
                (9, 1, "px4"),
            ]
            # Each is answered on its own address: a clear reaches the right one only.
            vehicles[1].clear_mission()
            vehicles[2].clear_mission()


def test_wait_for_absent_vehicle_times_out_naming_the_link():
    with Connection("udpin:127.0.0.1:0", stream_rates={}) as conn:
        with pytest.raises(TimeoutError, match=r"no HEARTBEAT from vehicle 4 on udpin"):
            conn.wait_vehicle(4, timeout=0.3)
        with pytest.raises(TimeoutError, match="heard 0 of 2"):
            conn.wait_vehicles(2, timeout=0.2)


def test_vehicle_reported_lost_when_heartbeat_stops():
    with Connection("udpin:127.0.0.1:0", stream_rates={}, lost_timeout=0.5) as conn:
        port = conn.links[0].local_address[1]
        with ScriptedVehicle(port) as peer:
            vehicle = conn.wait_vehicle(timeout=10)
            assert not vehicle.lost
            peer.heartbeats = False
            deadline = time.monotonic() + 10
            while not vehicle.lost and time.monotonic() < deadline:
                time.sleep(0.05)
            assert vehicle.lost
            assert vehicle.telemetry.heartbeat_age_s > 0.5
            peer.heartbeats = True
            deadline = time.monotonic() + 10
            while vehicle.lost and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not vehicle.lost


def _mavsdk_autopilot(url: str):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    sdk.add_any_connection(url)
    sdk.mission_server = MissionRawServer(sdk.server_component())
    return sdk


def test_udpout_link_to_a_mavsdk_vehicle():
    port = free_udp_port()
    sdk = _mavsdk_autopilot(f"udpin://127.0.0.1:{port}")
    try:
        # MAVSDK's vehicle answers only once it heard us: our heartbeat goes first.
        with Connection(f"udpout:127.0.0.1:{port}", stream_rates={}, heartbeat_interval=0.2) as c:
            vehicle = c.wait_vehicle(timeout=10)
            assert vehicle.sysid == 1
            assert vehicle.download_mission() == []
    finally:
        sdk.destroy()


def test_tcp_link_to_a_mavsdk_vehicle():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sdk = _mavsdk_autopilot(f"tcpin://127.0.0.1:{port}")
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                conn = Connection(f"tcp://127.0.0.1:{port}", stream_rates={})
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        with conn:
            assert conn.wait_vehicle(timeout=10).sysid == 1
    finally:
        sdk.destroy()


def test_tcp_refused_is_a_clear_oserror():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(OSError, match=f"cannot connect to tcp:127.0.0.1:{port}"):
        Connection(f"tcp:127.0.0.1:{port}")


def test_serial_link_over_a_pty():
    master, slave = os.openpty()
    device = os.ttyname(slave)
    encoder = mavlink.MAVLink(None, 5, 1)
    stop = threading.Event()

    def vehicle_side():
        hb = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
        )
        while not stop.wait(0.1):
            os.write(master, hb.pack(encoder))

    thread = threading.Thread(target=vehicle_side, daemon=True)
    thread.start()
    try:
        with Connection(f"{device},115200", stream_rates={}) as conn:
            vehicle = conn.wait_vehicle(timeout=10)
            assert (vehicle.sysid, vehicle.autopilot) == (5, "ardupilot")
            # Our heartbeats come out of the other end of the line.
            decoder = mavlink.MAVLink(None)
            got = []
            deadline = time.monotonic() + 10
            while not any(m.get_type() == "HEARTBEAT" for m in got):
                assert time.monotonic() < deadline
                got += decoder.parse_buffer(os.read(master, 4096)) or []
            hb = next(m for m in got if m.get_type() == "HEARTBEAT")
            assert (hb.get_srcSystem(), hb.type) == (255, mavlink.MAV_TYPE_GCS)
    finally:
        stop.set()
        thread.join()
        os.close(master)
        os.close(slave)


def test_missing_serial_device_is_a_clear_oserror(tmp_path):
    with pytest.raises(OSError, match="cannot open serial port"):
        Connection(f"{tmp_path}/ttyNONE,57600")


def test_tcpin_link_accepts_a_mavsdk_vehicle():
    with Connection("tcpin:127.0.0.1:0", stream_rates={}) as conn:
        port = conn.links[0].local_address[1]
        sdk = _mavsdk_autopilot(f"tcpout://127.0.0.1:{port}")
        try:
            assert conn.wait_vehicle(timeout=10).sysid == 1
        finally:
            sdk.destroy()
