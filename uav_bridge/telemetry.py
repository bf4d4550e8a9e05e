"""Per-vehicle telemetry: what the allocator and the operator need to know.

:class:`TelemetryTracker` folds incoming MAVLink messages into one vehicle's
state on the reader thread; :meth:`TelemetryTracker.snapshot` gives an
immutable :class:`Telemetry` that callers read without locks. A vehicle whose
HEARTBEAT stops for longer than the tracker's timeout is reported ``lost``.

A position is reported only once it is real: GPS_RAW_INT says the receiver has
a 3D fix (fix_type >= 3) and the estimator has an origin (HOME_POSITION or
GPS_GLOBAL_ORIGIN received). Before that an autopilot sends placeholders:
ArduCopter SITL sends GLOBAL_POSITION_INT with lat/lon 0 until its GPS is
detected (about 10 s after connect at speedup 1), then the GPS position, and
sets its EKF origin and home about 10 s later; PX4 SITL has its fix and home a
few seconds after boot. Until then :class:`Telemetry` has ``lat``/``lon`` None
and says why in ``position_note``; :func:`wait_position_ready` waits for it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.autopilot_habits import NO_MISSION_TOTAL
from uav_bridge.battery import RangeModel, remaining_fraction

__all__ = [
    "NO_FIX",
    "NO_ORIGIN",
    "NO_POSITION",
    "Telemetry",
    "TelemetryTracker",
    "autopilot_name",
    "wait_position_ready",
]

#: GPS_RAW_INT.fix_type from which a position is real (GPS_FIX_TYPE_3D_FIX).
MIN_FIX_TYPE = mavlink.GPS_FIX_TYPE_3D_FIX

#: Metres over home from which an armed vehicle is in the air, whatever its last
#: EXTENDED_SYS_STATE said (well above a barometer's drift on the ground).
CLIMBED_M = 5.0

#: Why a vehicle has no position yet (:attr:`Telemetry.position_note`).
NO_FIX = "no GPS fix yet"
NO_ORIGIN = "no EKF origin yet"
NO_POSITION = "no position reported yet"

_LANDED = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}


def autopilot_name(autopilot: int) -> str:
    """``"px4"``, ``"ardupilot"`` or ``"generic"`` from HEARTBEAT.autopilot."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return "generic"


@dataclass(frozen=True)
class Telemetry:
    """One vehicle's last known state. ``None`` means not reported yet.

    Attributes
    ----------
    sysid, compid : int
        The vehicle's MAVLink system and component ids.
    autopilot : str
        ``"px4"``, ``"ardupilot"`` or ``"generic"``.
    lat, lon : float or None
        Position in WGS84 degrees (GLOBAL_POSITION_INT); None until
        `position_ready`.
    alt_m, relative_alt_m : float or None
        Altitude above mean sea level and above home, metres; None until
        `position_ready`.
    gps_fix : int or None
        GPS_RAW_INT.fix_type (GPS_FIX_TYPE: 0 no GPS, 1 no fix, 2 2D, 3 3D, ...).
    origin : (lat, lon, alt_m) or None
        The estimator's origin (GPS_GLOBAL_ORIGIN), when the vehicle sends it.
    position_ready : bool
        The position is real: a 3D GPS fix (`gps_fix` >= 3), an origin or home,
        and a GLOBAL_POSITION_INT received with both (earlier ones are dropped).
    position_note : str or None
        Why not, while not `position_ready`: :data:`NO_FIX`, :data:`NO_ORIGIN`
        or :data:`NO_POSITION`.
    armed : bool
    mode : str
        Flight mode name (pymavlink's naming, e.g. ``"AUTO"``, ``"MISSION"``).
    landed_state : str or None
        ``"on_ground"``, ``"in_air"``, ``"takeoff"``, ``"landing"`` or ``"undefined"``
        (EXTENDED_SYS_STATE).
    battery_fraction : float or None
        Remaining battery in [0, 1] (see :mod:`uav_bridge.battery`).
    remaining_range_km : float or None
        ``l^r`` from the vehicle's :class:`~uav_bridge.battery.RangeModel`.
    voltage_v : float or None
    mission_current : int or None
        Sequence number of the mission item being flown (MISSION_CURRENT);
        None while the vehicle has no mission.
    mission_total : int or None
        Number of items in the vehicle's mission, when it reports it; 0 for
        none (PX4's MISSION_CURRENT.total 65535, mission_state NO_MISSION).
    items_reached : tuple of int
        Sequence numbers reported by MISSION_ITEM_REACHED since the last upload.
    home : (lat, lon, alt_m) or None
    last_heartbeat : float
        ``time.monotonic()`` of the last HEARTBEAT.
    heartbeat_age_s : float
        Seconds since then, when the snapshot was taken.
    lost : bool
        No HEARTBEAT for longer than the connection's ``lost_timeout``.
    last_statustext : str or None
    boot_clock : (int, float) or None
        The vehicle's last ``time_boot_ms`` (GLOBAL_POSITION_INT, ATTITUDE or
        SYSTEM_TIME) and the ``time.monotonic()`` it arrived at.
    """

    sysid: int
    compid: int
    autopilot: str
    vehicle_type: int
    lat: float | None = None
    lon: float | None = None
    alt_m: float | None = None
    relative_alt_m: float | None = None
    gps_fix: int | None = None
    origin: tuple[float, float, float] | None = None
    position_ready: bool = False
    position_note: str | None = None
    armed: bool = False
    mode: str = "UNKNOWN"
    landed_state: str | None = None
    battery_fraction: float | None = None
    remaining_range_km: float | None = None
    voltage_v: float | None = None
    mission_current: int | None = None
    mission_total: int | None = None
    items_reached: tuple[int, ...] = ()
    home: tuple[float, float, float] | None = None
    last_heartbeat: float = 0.0
    heartbeat_age_s: float = 0.0
    lost: bool = False
    last_statustext: str | None = None
    boot_clock: tuple[int, float] | None = None

    @property
    def airborne(self) -> bool:
        """In the air, by EXTENDED_SYS_STATE; without it, armed and above 1 m over home.

        Armed and more than :data:`CLIMBED_M` over home is in the air whatever
        EXTENDED_SYS_STATE said last: it comes at 1 Hz, the position at 5 Hz, and
        on a lossy link "on_ground" can be seconds old (seen in ``mrta demo`` at
        20 % loss and speedup 200: a vehicle at its cruise height taken for one on
        the ground got the ground take-over, flew its new mission from the first
        item at once and dropped a second kit over a victim it had served).
        """
        if self.landed_state in ("in_air", "takeoff", "landing"):
            return True
        if self.armed and (self.relative_alt_m or 0.0) > CLIMBED_M:
            return True
        if self.landed_state == "on_ground":
            return False
        return self.armed and (self.relative_alt_m or 0.0) > 1.0

    def position_km(self, frame) -> tuple[float, float] | None:
        """Position in the allocator's depot-centred frame (km), or None if not real yet.

        `frame` is a :class:`mission.geodesy.LocalFrame`.
        """
        if self.lat is None or self.lon is None:
            return None
        x, y = frame.to_local(self.lat, self.lon)
        return float(x), float(y)

    def as_dict(self) -> dict:
        """Plain JSON-ready dict (for ``--json`` and logs)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["items_reached"] = list(self.items_reached)
        out["home"] = list(self.home) if self.home else None
        out["origin"] = list(self.origin) if self.origin else None
        return out


@dataclass
class TelemetryTracker:
    """Mutable telemetry of one vehicle, updated from its messages.

    Parameters
    ----------
    sysid, compid, autopilot, vehicle_type
        From the vehicle's first HEARTBEAT.
    range_model : RangeModel
        Turns the battery state into ``l^r``.
    lost_timeout : float
        Seconds without HEARTBEAT after which the vehicle counts as lost.
    """

    sysid: int
    compid: int
    autopilot: str
    vehicle_type: int
    range_model: RangeModel = field(default_factory=RangeModel)
    lost_timeout: float = 3.0
    _state: dict = field(default_factory=dict, repr=False)
    _reached: list = field(default_factory=list, repr=False)
    _battery: dict = field(default_factory=dict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def update(self, msg, now: float | None = None) -> bool:
        """Fold one message into the state (unknown message types are ignored).

        Returns True when the message changed what a vehicle's agent acts on
        at once (:data:`TURNING_POINTS`): armed, landed state or the current
        mission item, or a HEARTBEAT after the vehicle counted as lost.
        """
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None and kind not in _BOOT_CLOCK_TYPES:
            return False
        now = time.monotonic() if now is None else now
        key = TURNING_POINTS.get(kind)
        with self._lock:
            state = self._state
            before = None if key is None else state.get(key)
            last = state.get("last_heartbeat")
            if kind in _BOOT_CLOCK_TYPES:
                # The vehicle's clock (ms since boot) as it arrived: how fast it runs.
                state["boot_clock"] = (int(msg.time_boot_ms), now)
            if handler is not None:
                handler(self, msg, now)
            if key is None:
                return False
            if kind == "HEARTBEAT" and last is not None and now - last > self.lost_timeout:
                return True  # back after a silence
            return before != state.get(key)

    #: MISSION_CURRENT messages taken so far (to tell a fresh report from an old one).
    current_reports: int = 0

    def reset_mission(self, total: int | None = None) -> None:
        """Forget the items reached (a new mission was uploaded)."""
        with self._lock:
            self._reached.clear()
            self._state["mission_total"] = total

    def snapshot(self, now: float | None = None) -> Telemetry:
        """An immutable copy of the current state."""
        now = time.monotonic() if now is None else now
        with self._lock:
            state = dict(self._state)
            reached = tuple(self._reached)
            battery = dict(self._battery)
        # One source for the percentage: PX4 rounds BATTERY_STATUS's and ceils
        # SYS_STATUS's (50 vs 51), so mixing them would make the range flip.
        by_status = battery.get("status_percent_seen", False)
        fraction = remaining_fraction(
            percent=battery.get("percent"),
            sys_percent=None if by_status else battery.get("sys_percent"),
            energy_consumed_hj=battery.get("energy_hj"),
            charge_consumed_mah=battery.get("charge_mah"),
            capacity_wh=self.range_model.capacity_wh,
            capacity_mah=self.range_model.capacity_mah,
        )
        last = state.pop("last_heartbeat", 0.0)
        age = max(0.0, now - last)
        note = _position_note(state)
        if note is not None:
            _forget_position(state)  # e.g. the fix or the link came and went
        return Telemetry(
            sysid=self.sysid,
            compid=self.compid,
            autopilot=self.autopilot,
            vehicle_type=self.vehicle_type,
            battery_fraction=fraction,
            remaining_range_km=self.range_model.range_from_fraction(fraction),
            voltage_v=battery.get("voltage_v"),
            items_reached=reached,
            last_heartbeat=last,
            heartbeat_age_s=age,
            lost=age > self.lost_timeout,
            position_ready=note is None,
            position_note=note,
            **state,
        )


#: The state key whose change a vehicle's agent acts on at once, by the message
#: that carries it. The rest of the telemetry (position, battery) changes with
#: every message and is read when the agent steps for any reason
#: (:mod:`uav_bridge.agent_wakes`).
TURNING_POINTS: dict[str, str] = {
    "HEARTBEAT": "armed",
    "EXTENDED_SYS_STATE": "landed_state",
    "MISSION_CURRENT": "mission_current",
}

_POSITION_KEYS = ("lat", "lon", "alt_m", "relative_alt_m")


def _position_note(state: dict, *, need_position: bool = True) -> str | None:
    """Why the position in `state` is not real yet, or None when it is."""
    fix = state.get("gps_fix")
    if fix is None or fix < MIN_FIX_TYPE:
        return NO_FIX
    if state.get("home") is None and state.get("origin") is None:
        return NO_ORIGIN
    if need_position and state.get("lat") is None:
        return NO_POSITION
    return None


def _forget_position(state: dict) -> None:
    for key in _POSITION_KEYS:
        state.pop(key, None)


def wait_position_ready(
    vehicles: Sequence,
    timeout: float,
    *,
    report: Callable[[str], None] | None = None,
    check: Callable[[], None] | None = None,
    report_every_s: float = 10.0,
    poll_s: float = 0.1,
) -> None:
    """Block until every vehicle's position is real (3D GPS fix and an EKF origin).

    Parameters
    ----------
    vehicles : sequence of Vehicle
        Anything with ``sysid`` and a ``telemetry`` snapshot.
    timeout : float
        Wall seconds to wait.
    report : callable, optional
        ``report(line)`` with "waiting for GPS fix: vehicle 1, 2 ...", when the
        vehicles waited for change and every `report_every_s` seconds.
    check : callable, optional
        Called at each poll; what it raises ends the wait (e.g. a system id
        heard on two links).

    Raises
    ------
    TimeoutError
        Naming each vehicle still without a position and why.
    """
    start = time.monotonic()
    last_line, last_report = "", -math.inf
    while True:
        if check is not None:
            check()
        snapshots = [v.telemetry for v in vehicles]
        waiting = [(t.sysid, why) for t in snapshots if (why := _not_ready(t)) is not None]
        if not waiting:
            return
        elapsed = time.monotonic() - start
        if elapsed >= timeout:
            which = ", ".join(
                f"vehicle {t.sysid} ({_not_ready(t, detail=True)})"
                for t in snapshots
                if _not_ready(t) is not None
            )
            raise TimeoutError(f"no GPS fix and EKF origin within {timeout:g} s: {which}")
        line = "waiting for GPS fix: vehicle " + _grouped(waiting)
        if report is not None and (line != last_line or elapsed - last_report >= report_every_s):
            report(f"{line} ... {elapsed:.0f} s")
            last_line, last_report = line, elapsed
        time.sleep(poll_s)


def _not_ready(t: Telemetry, *, detail: bool = False) -> str | None:
    """Why `t` has no position; `detail` adds what changes (for the final error)."""
    if t.lost and t.last_heartbeat > 0:  # 0: the first one is still being handled
        return f"no HEARTBEAT for {t.heartbeat_age_s:.0f} s" if detail else "no HEARTBEAT"
    if t.position_ready:
        return None
    if detail and t.position_note == NO_FIX:
        fix = "no GPS_RAW_INT" if t.gps_fix is None else f"GPS_RAW_INT fix type {t.gps_fix}"
        return f"{NO_FIX}: {fix}"
    return t.position_note


def _grouped(waiting: list[tuple[int, str]]) -> str:
    """Waiting vehicles as `1, 2 (no GPS fix yet), 3 (no EKF origin yet)`."""
    groups: dict[str, list[int]] = {}
    for sysid, why in waiting:
        groups.setdefault(why, []).append(sysid)
    return ", ".join(f"{', '.join(map(str, ids))} ({why})" for why, ids in groups.items())


def _heartbeat(t: TelemetryTracker, msg, now: float) -> None:
    t._state["last_heartbeat"] = now
    t._state["armed"] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    t._state["mode"] = mavutil.mode_string_v10(msg)


def _global_position(t: TelemetryTracker, msg, now: float) -> None:
    if _position_note(t._state, need_position=False) is not None:
        # Sent before the fix or the origin: placeholders, never kept, so a
        # position is only ever one computed with both.
        _forget_position(t._state)
        return
    t._state["lat"] = msg.lat / 1e7
    t._state["lon"] = msg.lon / 1e7
    t._state["alt_m"] = msg.alt / 1000.0
    t._state["relative_alt_m"] = msg.relative_alt / 1000.0


def _gps_raw(t: TelemetryTracker, msg, now: float) -> None:
    t._state["gps_fix"] = int(msg.fix_type)
    if msg.fix_type < MIN_FIX_TYPE:
        _forget_position(t._state)


def _gps_origin(t: TelemetryTracker, msg, now: float) -> None:
    t._state["origin"] = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)


def _extended_sys_state(t: TelemetryTracker, msg, now: float) -> None:
    t._state["landed_state"] = _LANDED.get(msg.landed_state, "undefined")


def _battery_status(t: TelemetryTracker, msg, now: float) -> None:
    if msg.id != 0 and "percent" in t._battery:
        return  # the first battery speaks for the vehicle
    t._battery["percent"] = msg.battery_remaining
    if msg.battery_remaining >= 0:
        t._battery["status_percent_seen"] = True
    t._battery["energy_hj"] = msg.energy_consumed
    t._battery["charge_mah"] = msg.current_consumed
    cells = [v for v in msg.voltages if v != 65535]
    if cells:
        t._battery["voltage_v"] = sum(cells) / 1000.0


def _sys_status(t: TelemetryTracker, msg, now: float) -> None:
    t._battery["sys_percent"] = msg.battery_remaining
    if msg.voltage_battery not in (0, 65535) and "voltage_v" not in t._battery:
        t._battery["voltage_v"] = msg.voltage_battery / 1000.0


def _mission_current(t: TelemetryTracker, msg, now: float) -> None:
    total = getattr(msg, "total", 0)  # 0: a MAVLink 1 message, without the field
    if total == NO_MISSION_TOTAL or (
        getattr(msg, "mission_state", 0) == mavlink.MISSION_STATE_NO_MISSION
    ):
        # PX4 without a mission: not a 65535-item one, and seq 0 means nothing.
        t._state["mission_total"] = 0
        t._state["mission_current"] = None
        return
    if 0 < total < NO_MISSION_TOTAL and msg.seq > total:
        # ArduPilot's index of an earlier, longer mission (kept through the upload of
        # a shorter one until the current item is set): no item of this one.
        t._state["mission_total"] = total
        t._state["mission_current"] = None
        return
    t._state["mission_current"] = msg.seq
    t.current_reports += 1
    if total:
        t._state["mission_total"] = total


def _item_reached(t: TelemetryTracker, msg, now: float) -> None:
    if msg.seq not in t._reached:
        t._reached.append(msg.seq)


def _home(t: TelemetryTracker, msg, now: float) -> None:
    t._state["home"] = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)


def _statustext(t: TelemetryTracker, msg, now: float) -> None:
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    t._state["last_statustext"] = text.rstrip("\x00")


#: Messages whose ``time_boot_ms`` is the vehicle's clock (uav_bridge.preflight).
_BOOT_CLOCK_TYPES = frozenset({"GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME"})

_HANDLERS = {
    "HEARTBEAT": _heartbeat,
    "GLOBAL_POSITION_INT": _global_position,
    "GPS_RAW_INT": _gps_raw,
    "GPS_GLOBAL_ORIGIN": _gps_origin,
    "EXTENDED_SYS_STATE": _extended_sys_state,
    "BATTERY_STATUS": _battery_status,
    "SYS_STATUS": _sys_status,
    "MISSION_CURRENT": _mission_current,
    "MISSION_ITEM_REACHED": _item_reached,
    "HOME_POSITION": _home,
    "STATUSTEXT": _statustext,
}
