"""MAVLink 2 signing on ArduCopter SITL: keyed by the bridge with SETUP_SIGNING, a signed
upload and command work, an unsigned command from another port is ignored, and the zero
key switches signing off again (then the bridge, still signing, drops what it hears).

One fresh instance (its key is stored in the instance's own temporary folder). The
bridge talks on serial1, not serial0: ArduPilot takes unsigned messages on its first
port (channel 0, USB on a board) whatever the key; serial0 only starts the simulation
here, and the test records there that the vehicle signs on every port once keyed.
"""

from __future__ import annotations

import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.sitl import sitl
from uav_bridge.connection import Connection
from uav_bridge.mission_items import build_mission
from uav_bridge.signing import SigningError, disable_signing_message, start_signing

KEY = bytes.fromhex("5a" * 16 + "c3" * 16)
SPEEDUP = 5


class _Port:
    """A raw TCP client on one SITL serial port: records frames, sends unsigned."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.settimeout(0.1)
        self.codec = mavlink.MAVLink(None, 251, 1)
        self.parser = mavlink.MAVLink(None, 251, 1)
        self.parser.robust_parsing = True
        self.msgs: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, OSError):
                continue
            if not data:
                return
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.msgs.append(m)

    def send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.codec))

    def since(self, k: int, kind: str) -> list:
        return [m for m in self.msgs[k:] if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        self.sock.close()


def _signed(msg) -> bool:
    return bool(msg.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)


def _set_mode_unsigned(port: _Port, mode: int):
    return mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0,
    )  # fmt: skip


def test_signing_on_arducopter_sitl():
    with sitl("ardupilot", 1, speedup=SPEEDUP) as (v,):
        serial0 = int(v.url.rsplit(":", 1)[1])
        usb = _Port(serial0)  # starts the simulation
        try:
            with Connection(v.observer_url, signing_key=KEY) as conn:
                vehicle = conn.wait_vehicle(1, timeout=20)
                start_signing([vehicle], KEY, timeout=15)
                assert vehicle.filter.signs
                k = len(usb.msgs)
                time.sleep(1.5)
                beats = usb.since(k, "HEARTBEAT")
                assert beats and all(_signed(m) for m in beats)  # every port signs

                # A signed upload, read back signed, and a signed command.
                home = (-35.363261, 149.165230)
                mission = build_mission(
                    [(home[0] + 0.0005, home[1])], autopilot="ardupilot", depot=home
                )
                assert vehicle.upload_mission(mission).verified
            # A new ground station (every mrta command is one) finds it signing: no
            # SETUP_SIGNING needed, its first HEARTBEAT is signed with the key.
            with Connection(v.observer_url, signing_key=KEY) as conn:
                vehicle = conn.wait_vehicle(1, timeout=10)
                start_signing([vehicle], KEY, timeout=5)
                assert len(vehicle.download_mission()) == len(mission.items)
                vehicle.set_mode("ALT_HOLD")
                assert _wait(lambda: vehicle.telemetry.mode == "ALT_HOLD", 5)

                # An unsigned command on serial2 gets no answer and does nothing.
                other = _Port(serial0 + 3)
                try:
                    other.send(_set_mode_unsigned(other, 0))  # STABILIZE
                    time.sleep(2.0)
                    acks = [
                        m
                        for m in other.since(0, "COMMAND_ACK")
                        if m.command == mavlink.MAV_CMD_DO_SET_MODE and m.target_system == 251
                    ]
                    assert acks == [] and vehicle.telemetry.mode == "ALT_HOLD"
                    heard = other.since(0, "HEARTBEAT")  # a MAVLink port, signing
                    assert heard and all(_signed(m) for m in heard)
                finally:
                    other.close()

                # serial0 (channel 0) takes the same unsigned command: ArduPilot's rule.
                usb.send(_set_mode_unsigned(usb, 0))
                assert _wait(lambda: vehicle.telemetry.mode == "STABILIZE", 5)

                # Nothing of the vehicle's own was taken for a stranger's.
                d = vehicle.drops
                assert d.component == d.address == d.seq == d.bad_signature == 0, d

                # The zero key switches signing off: the vehicle's messages come
                # unsigned, and the bridge, still signing, drops them.
                before = vehicle.drops.unsigned
                vehicle.send(disable_signing_message(1, 1))
                k = len(usb.msgs)
                assert _wait(lambda: any(not _signed(m) for m in usb.since(k, "HEARTBEAT")), 5)
                assert _wait(lambda: vehicle.drops.unsigned > before + 5, 5)
        finally:
            usb.close()


def _wait(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_px4_sitl_ignores_setup_signing_so_the_bridge_refuses_a_key():
    with sitl("px4", 1) as (v,):
        with Connection(v.url, signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(v.sysid, timeout=30)  # PX4 instance N is N+1
            # Discovery sent SETUP_SIGNING; a PX4 without MAV_SIGN_CFG goes on unsigned,
            # so all but its HEARTBEATs are dropped.
            time.sleep(3.0)
            assert not vehicle.filter.signs and vehicle.drops.unsigned > 10
            assert vehicle.drops.bad_signature == vehicle.drops.component == 0
            assert vehicle.drops.address == 0
            try:
                start_signing([vehicle], KEY)
            except SigningError as exc:
                assert f"vehicle {v.sysid} is PX4" in str(exc)
            else:
                raise AssertionError("a key was accepted for PX4")
