"""Telemetry stream rates of one vehicle, as SET_MESSAGE_INTERVAL sets them.

Rates are in wall-clock time (what a link carries does not grow with the
speedup). PX4 streams the default set at once; ArduPilot streams nothing but
HEARTBEAT until a client asks with MAV_CMD_SET_MESSAGE_INTERVAL or the legacy
REQUEST_DATA_STREAM.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["DEFAULT_RATES_HZ", "STREAM_GROUPS", "Streams"]

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE

# Default rates (Hz) of the streamed messages.
DEFAULT_RATES_HZ: dict[int, float] = {
    SYS_STATUS: 1.0,
    GPS_RAW_INT: 1.0,
    GLOBAL_POSITION_INT: 5.0,
    MISSION_CURRENT: 1.0,
    BATTERY_STATUS: 1.0,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 1.0,
}

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> messages, as ArduPilot groups them.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_ALL: tuple(DEFAULT_RATES_HZ),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        SYS_STATUS,
        GPS_RAW_INT,
        MISSION_CURRENT,
        EXTENDED_SYS_STATE,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (BATTERY_STATUS,),
}

_MIN_INTERVAL_S = 0.02  # 50 Hz at most per message, to bound the CPU used


class Streams:
    """Which messages are due when; intervals in wall-clock seconds.

    Each message is sent at once the first time it is due (HEARTBEAT twice, at
    boot and at the next tick), and its period then starts `phase` (a fraction
    of it) later: vehicles that boot together (a :class:`~sim_stub.Swarm`) do
    not send their streams in the same instant for ever, as no fleet of real
    autopilots does. With one phase for all, 100 stubs sent some 700 datagrams
    in one tick each second, and the bridge's reader fell up to 150 ms behind
    each time (``mrta demo --vehicles 100``, issue 15).
    """

    def __init__(self, streaming: bool, phase: float = 0.0) -> None:
        if not 0.0 <= phase < 1.0:
            raise ValueError(f"phase must be in [0, 1), got {phase!r}")
        self.heartbeat_interval = 1.0
        self.phase = phase
        self.intervals: dict[int, float] = {}
        if streaming:
            self.intervals = {m: 1.0 / hz for m, hz in DEFAULT_RATES_HZ.items()}
        self._next: dict[int, float] = {}
        self._next_heartbeat = 0.0
        self._heartbeats = 0  # sent so far: the first two go at boot and the next tick

    def supports(self, msg_id: int) -> bool:
        return msg_id == HEARTBEAT or msg_id in DEFAULT_RATES_HZ

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops, 0 restores the default rate."""
        if not math.isfinite(interval_us):
            return False
        if not self.supports(msg_id) or msg_id == HEARTBEAT:
            return msg_id == HEARTBEAT and interval_us in (0, 1_000_000)
        if interval_us < 0:
            self.intervals.pop(msg_id, None)
        elif interval_us == 0:
            self.intervals[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        else:
            self.intervals[msg_id] = max(_MIN_INTERVAL_S, interval_us / 1e6)
        self._next.pop(msg_id, None)  # sent at the next tick, then in its phase
        return True

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 when not streamed, 0 when unsupported."""
        if msg_id == HEARTBEAT:
            return 1_000_000
        if not self.supports(msg_id):
            return 0
        interval = self.intervals.get(msg_id)
        return -1 if interval is None else round(interval * 1e6)

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool, now: float) -> None:
        for msg_id in STREAM_GROUPS.get(stream_id, ()):
            if start and rate_hz > 0:
                self.set_interval(msg_id, 1e6 / rate_hz, now)
            else:
                self.intervals.pop(msg_id, None)

    def due(self, now: float) -> list[int]:
        """Messages to send now (HEARTBEAT first), advancing their schedules."""
        out = []
        if now >= self._next_heartbeat:
            out.append(HEARTBEAT)
            self._heartbeats += 1
            if self._heartbeats == 1:
                # Again at the next tick: a client that binds its port just after
                # the first (a swarm and its test start together) hears one at once.
                self._next_heartbeat = now
            elif self._heartbeats == 2:
                self._next_heartbeat = now + self._first_period(self.heartbeat_interval)
            else:
                self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_interval, now)
        for msg_id, interval in self.intervals.items():
            nxt = self._next.get(msg_id)
            if nxt is None:
                out.append(msg_id)
                self._next[msg_id] = now + self._first_period(interval)
            elif now >= nxt:
                out.append(msg_id)
                # Keep the long-run rate, but never burst to catch up after a stall.
                self._next[msg_id] = max(nxt + interval, now - interval)
        return out

    def _first_period(self, interval: float) -> float:
        return interval * self.phase if self.phase > 0 else interval
