"""A small scripted MAVLink vehicle (pymavlink only) for the bridge's error-path tests.

It is deliberately independent of uav_bridge: its own socket, its own codec,
its own mission store. Behaviour is set by keyword: legacy MISSION_REQUEST,
the order items are requested in, the MISSION_ACK result, packet loss each
way, COMMAND_ACK results, telemetry values.
"""

from __future__ import annotations

import itertools
import os
import random
import socket
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# Ports below Linux's ephemeral range (32768-60999) and above the fixed ones of PX4
# SITL and the bridge (14540+, 18570+, 20580+, 24570+), 900 per xdist worker: a test
# leaves its port free between two binds (a module's vehicle, an ``mrta`` command
# per test), and an ephemeral one was taken meanwhile by a socket bound to port 0
# elsewhere ("connection 'udpin:127.0.0.1:39551': Address already in use", seen in
# CI with four workers).
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0) % 8
_PORTS = itertools.cycle(range(25_000 + 900 * _WORKER, 25_900 + 900 * _WORKER))


def free_udp_port() -> int:
    """A UDP port on loopback that is free now, which no other test worker picks
    and no socket bound to port 0 is given."""
    for _ in range(900):
        port = next(_PORTS)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free UDP port among this test worker's 900 from {port}")


class ScriptedVehicle:
    """A vehicle that sends to 127.0.0.1:`gcs_port` and answers whoever talks to it."""

    def __init__(
        self,
        gcs_port: int,
        *,
        sysid: int = 1,
        autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
        legacy_requests: bool = False,
        request_order: list[int] | None = None,
        ack_result: int = mavlink.MAV_MISSION_ACCEPTED,
        loss: float = 0.0,
        seed: int = 0,
        command_results: dict[int, list[int]] | None = None,
        silent_after_count: bool = False,
        drop_final_ack: int = 0,
        heartbeat_hz: float = 10.0,
        telemetry: dict | None = None,
    ) -> None:
        self.gcs = ("127.0.0.1", gcs_port)
        self.sysid = sysid
        self.autopilot = autopilot
        self.legacy = legacy_requests
        self.order = request_order
        self.ack_result = ack_result
        self.loss = loss
        self.rng = random.Random(seed)
        self.command_results = {k: list(v) for k, v in (command_results or {}).items()}
        self.silent_after_count = silent_after_count
        self.drop_final_ack = drop_final_ack
        self.telemetry = telemetry or {}
        self.mission: list = []
        self.incoming: list | None = None
        self.pending: list[int] = []
        self.commands: list = []
        self.received_types: list[str] = []
        self.armed = False
        self.heartbeats = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, sysid, 1)
        self.mav.robust_parsing = True
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.last_request = 0.0
        self.threads = [
            threading.Thread(target=self._rx, daemon=True),
            threading.Thread(target=self._tx, args=(heartbeat_hz,), daemon=True),
        ]
        for t in self.threads:
            t.start()

    # -- wire
    def send(self, msg) -> None:
        if self.loss and self.rng.random() < self.loss:
            return
        with self.lock:
            data = msg.pack(self.mav)
        self.sock.sendto(data, self.gcs)

    def _tx(self, hz: float) -> None:
        while not self.stop.wait(1.0 / hz):
            if self.heartbeats:
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                if self.armed:
                    base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                self.send(
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base, 0, 4, 3
                    )
                )
            t = self.telemetry
            if "lat" in t:
                # A real position comes with a 3D fix ("fix") and a home ("home").
                fix = t.get("fix", mavlink.GPS_FIX_TYPE_3D_FIX)
                lat, lon = int(t["lat"] * 1e7), int(t["lon"] * 1e7)
                self.send(
                    mavlink.MAVLink_gps_raw_int_message(0, fix, lat, lon, 500000, 80, 120, 0, 0, 10)
                )
                if t.get("home", True):
                    self.send(
                        mavlink.MAVLink_home_position_message(
                            lat, lon, 470000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                        )
                    )
                self.send(
                    mavlink.MAVLink_global_position_int_message(
                        0, lat, lon, 500000, 30000, 0, 0, 0, 0
                    )
                )
            if "battery" in t:
                self.send(
                    mavlink.MAVLink_battery_status_message(
                        0,
                        0,
                        0,
                        2500,
                        [4000] * 4 + [65535] * 6,
                        -1,
                        -1,
                        t.get("energy_hj", -1),
                        t["battery"],
                    )
                )
            if "landed" in t:
                self.send(mavlink.MAVLink_extended_sys_state_message(0, t["landed"]))
            # Re-request a missing item (the vehicle side of the protocol's retries).
            if self.pending and time.monotonic() - self.last_request > 0.1:
                self._request(self.pending[0])

    def _request(self, seq: int) -> None:
        self.last_request = time.monotonic()
        cls = (
            mavlink.MAVLink_mission_request_message
            if self.legacy
            else (mavlink.MAVLink_mission_request_int_message)
        )
        self.send(cls(255, 190, seq, 0))

    def _rx(self) -> None:
        while not self.stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if self.loss and self.rng.random() < self.loss:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                self.received_types.append(msg.get_type())
                self._handle(msg)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            if self.incoming is not None and len(self.incoming) == msg.count and self.pending:
                return  # a re-sent count for the transfer under way
            self.incoming = [None] * msg.count
            if self.silent_after_count:
                return
            if msg.count == 0:
                self.mission = []
                self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.ack_result, 0))
                return
            order = self.order if self.order and len(self.order) == msg.count else None
            self.pending = list(order if order else range(msg.count))
            self._request(self.pending[0])
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self.incoming is None:
                return
            if self.pending and msg.seq == self.pending[0]:
                self.incoming[msg.seq] = msg
                self.pending.pop(0)
                if self.ack_result != mavlink.MAV_MISSION_ACCEPTED and msg.seq >= 1:
                    self.pending = []
                    self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.ack_result, 0))
                    return
                if self.pending:
                    self._request(self.pending[0])
                    return
                self.mission = list(self.incoming)
            if not self.pending and self.incoming and all(self.incoming):
                # Done (or a re-sent last item whose ACK was lost): ACK again.
                if self.drop_final_ack > 0:
                    self.drop_final_ack -= 1
                    return
                self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.ack_result, 0))
        elif kind == "MISSION_REQUEST_LIST":
            self.send(mavlink.MAVLink_mission_count_message(255, 190, len(self.mission), 0))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if 0 <= msg.seq < len(self.mission):
                m = self.mission[msg.seq]
                self.send(
                    mavlink.MAVLink_mission_item_int_message(
                        255,
                        190,
                        m.seq,
                        m.frame,
                        m.command,
                        m.current,
                        m.autocontinue,
                        m.param1,
                        m.param2,
                        m.param3,
                        m.param4,
                        int(m.x),
                        int(m.y),
                        m.z,
                        0,
                    )
                )
        elif kind == "MISSION_CLEAR_ALL":
            self.mission = []
            self.send(mavlink.MAVLink_mission_ack_message(255, 190, self.ack_result, 0))
        elif kind == "COMMAND_LONG":
            self.commands.append(msg)
            results = self.command_results.get(msg.command)
            result = results.pop(0) if results else mavlink.MAV_RESULT_ACCEPTED
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    self.armed = msg.param1 == 1
                else:
                    self.send(
                        mavlink.MAVLink_statustext_message(
                            mavlink.MAV_SEVERITY_CRITICAL, b"PreArm: Need Position Estimate"
                        )
                    )
            self.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190))

    def reach(self, seq: int) -> None:
        self.send(mavlink.MAVLink_mission_item_reached_message(seq))

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=1)
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
