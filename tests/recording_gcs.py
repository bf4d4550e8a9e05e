"""A pymavlink ground station that records everything the vehicle says.

``recv_match`` drops every message it was not asked for, so a test that waits
for a COMMAND_ACK would lose the STATUSTEXTs and MISSION_ITEM_REACHED sent
meanwhile. This client reads the link in a thread and keeps all messages of
its target, so that a test can wait for one and look at the others afterwards.
It talks to any pymavlink URL: a stub (``udpin:``) or ArduCopter SITL (``tcp:``).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["Gcs", "Item"]

GCS_SYSID = 246
STREAMS_HZ = {
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
}


@dataclass(frozen=True)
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


class Gcs:
    """A recording ground station bound to one vehicle (`target`, component 1).

    Parameters
    ----------
    url : str
        pymavlink connection string.
    target : int
        System id of the vehicle.
    time_scale : float
        Simulated seconds per wall second of the vehicle, so that waits can be
        written in simulated seconds (:meth:`wait`).
    """

    def __init__(self, url: str, target: int = 1, time_scale: float = 1.0) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=GCS_SYSID, source_component=190, dialect="ardupilotmega"
        )
        self.mav = self.conn.mav
        self.target = target
        self.time_scale = time_scale
        self.log: list = []  # every message of the target, in arrival order
        self._cv = threading.Condition()
        self._stop = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    # Reading -----------------------------------------------------------------------

    def _read(self) -> None:
        while not self._stop:
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except Exception:  # a closed socket at the end of a test
                if self._stop:
                    return
                time.sleep(0.05)
                continue
            if msg is None or msg.get_srcSystem() != self.target:
                continue
            if msg.get_type() == "BAD_DATA":
                continue
            with self._cv:
                self.log.append(msg)
                self._cv.notify_all()

    def close(self) -> None:
        self._stop = True
        self._reader.join(timeout=2)
        with contextlib.suppress(Exception):
            self.conn.close()

    def mark(self) -> int:
        """A position in the log; pass it as `since` to look only at later messages."""
        with self._cv:
            return len(self.log)

    def messages(self, types: str | Iterable[str], since: int = 0) -> list:
        kinds = {types} if isinstance(types, str) else set(types)
        with self._cv:
            return [m for m in self.log[since:] if m.get_type() in kinds]

    def texts(self, since: int = 0) -> list[str]:
        return [_text(m) for m in self.messages("STATUSTEXT", since)]

    def reached(self, since: int = 0) -> list[int]:
        return [m.seq for m in self.messages("MISSION_ITEM_REACHED", since)]

    def last(self, kind: str):
        with self._cv:
            for m in reversed(self.log):
                if m.get_type() == kind:
                    return m
        return None

    def recv(self, types, timeout: float = 3.0, cond: Callable | None = None, since=None):
        """First message of `types` after `since` (default: now) that meets `cond`."""
        return self._recv_at(types, timeout, cond, since)[0]

    def _recv_at(self, types, timeout: float, cond: Callable | None, since):
        """(message, its index in the log + 1), or (None, None) on timeout."""
        kinds = {types} if isinstance(types, str) else set(types)
        deadline = time.monotonic() + timeout
        with self._cv:
            i = len(self.log) if since is None else since
            while True:
                while i < len(self.log):
                    m = self.log[i]
                    i += 1
                    if m.get_type() in kinds and (cond is None or cond(m)):
                        return m, i
                left = deadline - time.monotonic()
                if left <= 0:
                    return None, None
                self._cv.wait(min(left, 0.1))

    def wait_text(self, text: str, timeout: float, since: int = 0):
        """Wait (wall seconds) for a STATUSTEXT containing `text` after `since`."""
        return self.recv("STATUSTEXT", timeout, lambda m: text in _text(m), since=since)

    def wait(self, predicate: Callable[[], bool], sim_s: float, min_wall_s: float = 2.0) -> bool:
        """Poll `predicate` for up to `sim_s` simulated seconds (`min_wall_s` at least).

        The floor is for telemetry, which flows at wall-clock rates whatever
        the speedup (a HEARTBEAT comes once a second).
        """
        poll = 0.05
        deadline = time.monotonic() + max(sim_s / self.time_scale, min_wall_s)
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll)
        return predicate()

    # Telemetry views -------------------------------------------------------------------

    def heartbeat(self):
        return self.last("HEARTBEAT")

    def mode(self) -> str | None:
        hb = self.heartbeat()
        return None if hb is None else mavutil.mode_string_v10(hb)

    def armed(self) -> bool:
        hb = self.heartbeat()
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def rel_alt(self) -> float | None:
        m = self.last("GLOBAL_POSITION_INT")
        return None if m is None else m.relative_alt / 1000.0

    def position(self) -> tuple[float, float] | None:
        m = self.last("GLOBAL_POSITION_INT")
        return None if m is None or m.lat == 0 else (m.lat / 1e7, m.lon / 1e7)

    def current_seq(self) -> int | None:
        m = self.last("MISSION_CURRENT")
        return None if m is None else m.seq

    def battery_percent(self) -> int | None:
        m = self.last("BATTERY_STATUS")
        return None if m is None else m.battery_remaining

    # Commands ------------------------------------------------------------------------

    def request_streams(self, rates: dict[int, float] | None = None) -> None:
        for msg_id, hz in (rates or STREAMS_HZ).items():
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def command(self, command: int, *params: float, timeout: float = 1.5, tries: int = 3):
        """COMMAND_LONG with retries; the COMMAND_ACK result (None if never acked)."""
        p = [*params, *[0.0] * (7 - len(params))]
        for attempt in range(tries):
            since = self.mark()
            self.mav.command_long_send(self.target, 1, command, attempt, *p)
            ack = self.recv("COMMAND_ACK", timeout, lambda m: _final(m, command), since)
            if ack is not None:
                return ack.result
        return None

    def command_int(self, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
                    lat=0.0, lon=0.0, z=0.0, timeout: float = 1.5, tries: int = 3):  # fmt: skip
        """COMMAND_INT (x, y given in degrees); the COMMAND_ACK result."""
        x, y = round(lat * 1e7), round(lon * 1e7)
        for _ in range(tries):
            since = self.mark()
            self.mav.command_int_send(self.target, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
            ack = self.recv("COMMAND_ACK", timeout, lambda m: _final(m, command), since)
            if ack is not None:
                return ack.result
        return None

    def set_mode(self, custom_mode: int):
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode
        )

    def arm(self, timeout: float = 30.0) -> bool:
        """Arm, retrying while the vehicle is not ready (wall seconds)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0:
                return True
            time.sleep(0.5)
        return False

    # Missions ------------------------------------------------------------------------

    def _send_item(self, seq: int, it: Item) -> None:
        self.mav.mission_item_int_send(
            self.target, 1, seq, it.frame, it.command, 0, 1,
            it.p1, it.p2, it.p3, it.p4, round(it.lat * 1e7), round(it.lon * 1e7), it.alt, 0,
        )  # fmt: skip

    def upload(
        self,
        items: list[Item],
        timeout: float = 20.0,
        on_item: Callable[[int], None] | None = None,
    ) -> int:
        """Upload `items` (seq 0 first); the MISSION_ACK type.

        `on_item(seq)` is called after each item is sent, so a test can watch
        the vehicle between items of a non-atomic upload.
        """
        since = self.mark()
        self.mav.mission_count_send(self.target, 1, len(items), 0)
        last = None
        deadline = time.monotonic() + timeout
        kinds = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]
        while time.monotonic() < deadline:
            msg, after = self._recv_at(kinds, 0.5, None, since)
            if msg is None:
                if last is None:
                    self.mav.mission_count_send(self.target, 1, len(items), 0)
                else:
                    self._send_item(last, items[last])
                since = self.mark()
                continue
            since = after
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE and last is not None:
                    continue  # ArduPilot's answer to a duplicate item; the upload goes on
                return msg.type
            if msg.seq < len(items):
                last = msg.seq
                self._send_item(msg.seq, items[msg.seq])
                if on_item is not None:
                    on_item(msg.seq)
        raise TimeoutError("upload did not finish")


def _final(ack, command: int) -> bool:
    # MAV_RESULT_IN_PROGRESS is followed by the final result (PX4's DO_GRIPPER).
    return ack.command == command and ack.result != mavlink.MAV_RESULT_IN_PROGRESS


def _text(msg) -> str:
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    return text.rstrip("\x00")
