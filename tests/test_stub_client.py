"""A small pymavlink ground station for the stub tests, and tests of discovery.

The client does what the MAVLink mission-protocol spec asks of a GCS: it
re-sends MISSION_COUNT or its last item when the vehicle is quiet, and re-sends
requests during a download, so that the tests can run over lossy links.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm

HOME = (47.397742, 8.545594)
GCS_SYSID = 245


@dataclass
class Item:
    """A mission item as a test writes it (coordinates in degrees)."""

    command: int
    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    p1: float = 0.0
    p2: float = 0.0
    p3: float = 0.0
    p4: float = 0.0


def waypoint(lat, lon, alt=30.0, hold=0.0) -> Item:
    return Item(mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, alt, p1=hold)


def release() -> Item:
    return Item(mavlink.MAV_CMD_DO_GRIPPER, frame=mavlink.MAV_FRAME_MISSION, p1=1, p2=0)


def rtl() -> Item:
    return Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_MISSION)


def takeoff(alt=30.0) -> Item:
    return Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=alt)


def offset(lat, lon, north_m, east_m=0.0):
    """A point `north_m`, `east_m` away (small distances; tests check with pyproj)."""
    import math

    return (
        lat + north_m / 111_132.0,
        lon + east_m / (111_320.0 * math.cos(math.radians(lat))),
    )


class Client:
    """pymavlink GCS bound to a stub vehicle's port."""

    def __init__(self, url: str, target: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=GCS_SYSID, source_component=190, dialect="ardupilotmega"
        )
        self.mav = self.conn.mav
        self.target = target

    def close(self) -> None:
        self.conn.close()

    def recv(self, types, timeout: float = 3.0, cond=None):
        """Next message of `types` from the target vehicle (None on timeout)."""
        types = [types] if isinstance(types, str) else list(types)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(left, 0.25))
            if msg is None or msg.get_srcSystem() != self.target:
                continue
            if cond is None or cond(msg):
                return msg

    def flush(self) -> None:
        """Drop what is queued, so that the next message is fresh."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def collect(self, seconds: float) -> list:
        out = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None and msg.get_srcSystem() == self.target:
                out.append(msg)
        return out

    def wait_heartbeat(self, timeout: float = 10.0):
        hb = self.recv("HEARTBEAT", timeout)
        assert hb is not None, "no heartbeat from the vehicle"
        return hb

    def command(self, command: int, *params: float, timeout: float = 1.0, tries: int = 5):
        """COMMAND_LONG with retries; the final COMMAND_ACK result (None if never acked).

        After IN_PROGRESS (PX4's gripper) it waits for the final ACK without
        re-sending, which would start the action again.
        """
        p = [*params, *[0.0] * (7 - len(params))]
        for attempt in range(tries):
            self.mav.command_long_send(self.target, 1, command, attempt, *p)
            ack = self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)
            if ack is not None and ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                ack = self.recv(
                    "COMMAND_ACK",
                    10.0,
                    cond=lambda m: (
                        m.command == command and m.result != mavlink.MAV_RESULT_IN_PROGRESS
                    ),
                )
                return None if ack is None else ack.result
            if ack is not None:
                return ack.result
        return None

    def command_int(self, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0,
                    z=0.0, timeout: float = 1.0):  # fmt: skip
        self.mav.command_int_send(self.target, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        ack = self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)
        return None if ack is None else ack.result

    def send_item(self, seq: int, it: Item, legacy: bool = False, count: int | None = None):
        if legacy:
            self.mav.mission_item_send(
                self.target, 1, seq, _plain(it.frame), it.command, int(seq == 0), 1,
                it.p1, it.p2, it.p3, it.p4, it.lat, it.lon, it.alt, 0,
            )  # fmt: skip
        else:
            self.mav.mission_item_int_send(
                self.target, 1, seq, it.frame, it.command, int(seq == 0), 1,
                it.p1, it.p2, it.p3, it.p4, round(it.lat * 1e7), round(it.lon * 1e7), it.alt, 0,
            )  # fmt: skip

    def upload(self, items: list[Item], legacy: bool = False, timeout: float = 30.0,
               quiet_s: float = 0.4, mission_type: int = 0):  # fmt: skip
        """Upload; returns (ack type, kinds of the requests the vehicle sent)."""
        self.mav.mission_count_send(self.target, 1, len(items), mission_type)
        last = None
        kinds = set()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], quiet_s)
            if msg is None:
                if last is None:
                    self.mav.mission_count_send(self.target, 1, len(items), mission_type)
                else:
                    self.send_item(last, items[last], legacy)
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg.type, kinds
            kinds.add(msg.get_type())
            if msg.seq < len(items):
                last = msg.seq
                self.send_item(msg.seq, items[msg.seq], legacy)
        raise TimeoutError("upload did not finish")

    def download(self, legacy: bool = False, timeout: float = 30.0, quiet_s: float = 0.4):
        """Download the mission; a list of MISSION_ITEM_INT (or MISSION_ITEM) messages."""
        deadline = time.monotonic() + timeout
        count = None
        while count is None:
            if time.monotonic() > deadline:
                raise TimeoutError("no MISSION_COUNT")
            self.mav.mission_request_list_send(self.target, 1, 0)
            msg = self.recv("MISSION_COUNT", quiet_s)
            count = None if msg is None else msg.count
        items = []
        kind = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        while len(items) < count:
            if time.monotonic() > deadline:
                raise TimeoutError("download did not finish")
            seq = len(items)
            if legacy:
                self.mav.mission_request_send(self.target, 1, seq, 0)
            else:
                self.mav.mission_request_int_send(self.target, 1, seq, 0)
            msg = self.recv(kind, quiet_s, cond=lambda m, s=seq: m.seq == s)
            if msg is not None:
                items.append(msg)
        self.mav.mission_ack_send(self.target, 1, 0, 0)
        return items

    def request_stream(self, msg_id: int, hz: float):
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def set_mode(self, custom_main: int, custom_sub: int = 0):
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_main, custom_sub,
        )  # fmt: skip


def _plain(frame: int) -> int:
    return {5: 0, 6: 3, 11: 10}.get(frame, frame)


@pytest.fixture
def px4():
    with Swarm(1, autopilot="px4", speedup=50, home=HOME) as swarm:
        client = Client(swarm.endpoints[0][1])
        client.wait_heartbeat()
        yield swarm, client
        client.close()


def test_endpoints_follow_the_px4_sitl_convention_and_are_free_ports():
    with Swarm(3, home=HOME) as swarm:
        ports = [int(url.rsplit(":", 1)[1]) for _, url in swarm.endpoints]
        assert [s for s, _ in swarm.endpoints] == [1, 2, 3]
        assert len(set(ports)) == 3
        assert all(url.startswith("udpin:127.0.0.1:") for _, url in swarm.endpoints)
        assert next(u for _, u in swarm.mavsdk_endpoints) == f"udpin://127.0.0.1:{ports[0]}"
        # Each vehicle sends to its own port with its own system id.
        for sysid, url in swarm.endpoints:
            c = Client(url, target=sysid)
            hb = c.wait_heartbeat()
            assert hb.get_srcComponent() == 1
            c.close()


def test_fixed_base_port_maps_sysid_k_to_base_plus_k_minus_1():
    from sim_stub import free_udp_ports

    base = free_udp_ports(1)[0]
    if base > 65000:
        base -= 1000
    try:
        swarm = Swarm(2, base_port=base, home=HOME)
    except OSError:
        pytest.skip("port range busy")
    with swarm:
        assert swarm.ports == {1: base, 2: base + 1}


def test_heartbeat_is_px4_and_streams_flow_at_their_rates(px4):
    _swarm, c = px4
    hb = c.wait_heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert mavutil.mode_string_v10(hb) == "LOITER"
    msgs = c.collect(3.2)
    kinds = [m.get_type() for m in msgs]
    for kind in ("SYS_STATUS", "BATTERY_STATUS", "GLOBAL_POSITION_INT", "HOME_POSITION",
                 "EXTENDED_SYS_STATE", "MISSION_CURRENT"):  # fmt: skip
        assert kind in kinds, kind
    # 1 Hz heartbeats, 5 Hz position (generous bounds: the machine is shared).
    assert 2 <= kinds.count("HEARTBEAT") <= 5
    assert kinds.count("GLOBAL_POSITION_INT") >= 8
    home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
    assert (home.latitude, home.longitude) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
    pos = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
    assert pos.relative_alt == 0 and pos.alt == 488_000
    ext = next(m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
