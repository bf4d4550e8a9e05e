"""An independent observer of a SITL vehicle: where it flew, where it released.

It listens on the vehicle's second MAVLink link (ArduPilot serial1, PX4's API
link) with its own pymavlink connection (nothing of uav_bridge), asks for its
own position stream there, and records the track and every release the vehicle
announces ("Gripper Released", ArduCopter's ModeAuto::do_gripper; PX4 announces
none) with the position last reported before it.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from pymavlink import mavutil


@dataclass
class Release:
    lat: float
    lon: float
    rel_alt_m: float
    wall: float


@dataclass
class Observer:
    url: str
    sysid: int
    releases: list[Release] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    position: tuple[float, float, float] | None = None
    max_rel_alt_m: float = 0.0
    armed: bool = False  # by the autopilot's heartbeat
    mode: int | None = None  # the heartbeat's custom_mode (ArduCopter: 3 AUTO, 4 GUIDED)
    track: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._conn = mavutil.mavlink_connection(
            self.url, source_system=250, source_component=191, autoreconnect=True
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _ask_streams(self) -> None:
        m = self._conn.mav
        for msg_id, hz in ((mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),):
            m.command_long_send(
                self.sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, 1e6 / hz, 0, 0, 0, 0, 0,
            )  # fmt: skip

    def _run(self) -> None:
        next_ask = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_ask:
                self._conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS, so it keeps streaming
                if self.position is None:
                    self._ask_streams()
                next_ask = now + 1.0
            msg = self._conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                self.position = (msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1e3)
                self.max_rel_alt_m = max(self.max_rel_alt_m, msg.relative_alt / 1e3)
                self.track.append(self.position)
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = msg.custom_mode
            elif kind == "STATUSTEXT":
                text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else msg.text.decode()
                self.texts.append(text)
                if text.strip().lower() == "gripper released" and self.position is not None:
                    self.releases.append(Release(*self.position, time.monotonic()))

    def closest(self, lat: float, lon: float, *, below_m: float) -> float:
        """Metres between (lat, lon) and the nearest point of the track flown below `below_m`."""
        near = [metres(lat, lon, a, b) for a, b, alt in self.track if alt <= below_m]
        return min(near, default=math.inf)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._conn.close()


def metres(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Distance on a sphere (plenty for tens of metres)."""
    r = 6371008.8
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))
