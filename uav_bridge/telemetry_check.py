"""Telemetry that cannot be true is dropped before it becomes a vehicle's state.

The agents plan from what a vehicle reports: its position is the start of every
leg, its battery the range ``l^r`` of Eq. (1). A corrupted or forged report
(a latitude of 214 degrees, a battery at 250 %) would otherwise become a
position the allocator plans from or a range it spends. The MAVLink message
definitions give each field's meaning and so its valid range; a message with
any field outside it is dropped whole (its other fields are suspect too) and
counted under ``insane`` in the vehicle's drop counts
(:class:`~uav_bridge.report_filter.DropCounts`, ``live.dropped`` in ``run --json``).

===================  ============================================================
message              dropped when
===================  ============================================================
GLOBAL_POSITION_INT  lat beyond ±90°, lon beyond ±180°, alt or relative_alt
                     beyond -1 km .. 100 km
GPS_RAW_INT          fix_type not a GPS_FIX_TYPE; with a fix, lat/lon out of range
GPS_GLOBAL_ORIGIN,   latitude/longitude out of range
HOME_POSITION
BATTERY_STATUS,      battery_remaining beyond -1 .. 100 (-1: unknown)
SYS_STATUS
MISSION_CURRENT      total beyond 65535 (a mission has at most 65535 items; PX4
                     without a mission says 65535). A seq beyond the total is
                     not impossible: ArduCopter SITL keeps its index when a
                     shorter mission is uploaded (seq 6 of 2 seen) and says so
                     until the current item is set; the telemetry takes it for
                     no position in the mission on board
===================  ============================================================

Fields are integers on the wire, so none is NaN; the bounds are the message
definitions' own (common.xml), wide enough for every real vehicle. The charge
and energy consumed are not checked: PX4 SIH SITL reports a negative
current_consumed (-2 .. -20 mAh seen) on a vehicle at rest, which
:func:`uav_bridge.battery.remaining_fraction` takes for unknown.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["insane_field"]

_LAT_E7, _LON_E7 = 900_000_000, 1_800_000_000
_ALT_MM = (-1_000_000, 100_000_000)  # -1 km .. 100 km
_FIX_TYPES = max(v for k, v in vars(mavlink).items() if k.startswith("GPS_FIX_TYPE_"))


def _latlon(msg, lat: str, lon: str) -> str | None:
    if not -_LAT_E7 <= getattr(msg, lat) <= _LAT_E7:
        return f"{lat} {getattr(msg, lat) / 1e7:g}"
    if not -_LON_E7 <= getattr(msg, lon) <= _LON_E7:
        return f"{lon} {getattr(msg, lon) / 1e7:g}"
    return None


def _global_position(msg) -> str | None:
    for name in ("alt", "relative_alt"):
        if not _ALT_MM[0] <= getattr(msg, name) <= _ALT_MM[1]:
            return f"{name} {getattr(msg, name) / 1000:g} m"
    return _latlon(msg, "lat", "lon")


def _gps_raw(msg) -> str | None:
    if not 0 <= msg.fix_type <= _FIX_TYPES:
        return f"fix_type {msg.fix_type}"
    if msg.fix_type >= mavlink.GPS_FIX_TYPE_2D_FIX:
        return _latlon(msg, "lat", "lon")
    return None


def _battery_percent(msg) -> str | None:
    if not -1 <= msg.battery_remaining <= 100:
        return f"battery_remaining {msg.battery_remaining} %"
    return None


def _mission_current(msg) -> str | None:
    total = getattr(msg, "total", 0)  # 0: a MAVLink 1 message, without the field
    if total > 65535:
        return f"total {total}"
    return None


_CHECKS = {
    "GLOBAL_POSITION_INT": _global_position,
    "GPS_RAW_INT": _gps_raw,
    "GPS_GLOBAL_ORIGIN": lambda m: _latlon(m, "latitude", "longitude"),
    "HOME_POSITION": lambda m: _latlon(m, "latitude", "longitude"),
    "BATTERY_STATUS": _battery_percent,
    "SYS_STATUS": _battery_percent,
    "MISSION_CURRENT": _mission_current,
}


def insane_field(msg) -> str | None:
    """The field of `msg` that cannot be true, as ``"MESSAGE.field value"``, or None.

    Parameters
    ----------
    msg : pymavlink message

    Returns
    -------
    str or None
        None when every checked field is in its range (or the type is not checked).
    """
    check = _CHECKS.get(msg.get_type())
    if check is None:
        return None
    why = check(msg)
    return None if why is None else f"{msg.get_type()}.{why}"
