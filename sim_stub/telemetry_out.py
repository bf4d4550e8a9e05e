"""What a stub vehicle sends of its own accord: heartbeat and telemetry, as SITL does.

A part of :class:`~sim_stub.vehicle.Vehicle` (which holds the link, the parser
and the flight): one ``send_*`` per message the streams send
(:mod:`sim_stub.streams`), with the field values and placeholders that ArduCopter
and PX4 SITL send (before a GPS fix, without a mission, battery rounding).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import streams as st
from sim_stub.flavour import Behaviour

__all__ = ["TelemetryOut"]

_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_SW_VERSION = {"px4": (1, 14, 0), "ardupilot": (4, 5, 0)}
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
_AUTO_BEHAVIOURS = {Behaviour.MISSION, Behaviour.RTL, Behaviour.LAND, Behaviour.TAKEOFF}

# ArduCopter SITL at speedup 1 (../shared/sitl): GPS_RAW_INT fix_type 0 and
# GLOBAL_POSITION_INT lat/lon 0 until the GPS is detected ~10 s after start,
# EKF origin and the first HOME_POSITION at ~20 s, "EKF3 IMU0 is using GPS" and
# arming at ~41 s. The ArduPilot flavour keeps these shares of position_delay_s.
_GPS_FIX_SHARE = 0.25
_ORIGIN_SHARE = 0.5


class TelemetryOut:
    """The ``send_*`` methods of :class:`~sim_stub.vehicle.Vehicle` (see the module docs)."""

    def _time_boot_ms(self) -> int:
        return int(self.flight.sim_time * 1000) & 0xFFFFFFFF

    def send_heartbeat(self) -> None:
        f = self.flight
        b = f.behaviour
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if b is not Behaviour.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if b in _AUTO_BEHAVIOURS:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        if f.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if f.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if f.armed else mavlink.MAV_STATE_STANDBY
        self.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, self.flavour.autopilot, base, f.custom_mode, status
            )
        )

    def send_sys_status(self) -> None:
        bat = self.flight.battery
        self.send(
            self.mav.sys_status_encode(
                _SENSORS,
                _SENSORS,
                _SENSORS,
                200,
                round(bat.voltage_v * 1000),
                _clip16(bat.current_a * 100),  # int16 cA: a tiny pack draws beyond it
                bat.percent_as(self.flavour.sys_status_rounding),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def send_gps_raw(self) -> None:
        f = self.flight
        if not self.position_ready(self.now, _GPS_FIX_SHARE):
            # As ArduCopter SITL before its GPS is detected: no GPS, all zero.
            self.send(
                self.mav.gps_raw_int_encode(
                    int(f.sim_time * 1e6), 0, 0, 0, 0, 65535, 65535, 0, 65535, 0
                )
            )
            return
        lat, lon = f.lat_lon
        self.send(
            self.mav.gps_raw_int_encode(
                int(f.sim_time * 1e6),
                mavlink.GPS_FIX_TYPE_3D_FIX,
                round(lat * 1e7),
                round(lon * 1e7),
                round((f.home_alt_amsl + f.alt) * 1000),
                80,
                120,
                round(math.hypot(f.vn, f.ve) * 100),
                _course_cdeg(f.vn, f.ve),
                12,
            )
        )

    def send_global_position(self) -> None:
        f = self.flight
        lat, lon = f.lat_lon
        fixed = self.position_ready(self.now, _GPS_FIX_SHARE)
        if not fixed:
            lat = lon = 0.0  # ArduCopter SITL's placeholder before the GPS fix
        self.send(
            self.mav.global_position_int_encode(
                self._time_boot_ms(),
                round(lat * 1e7),
                round(lon * 1e7),
                round((f.home_alt_amsl + f.alt) * 1000) if fixed else 0,
                round(f.alt * 1000),
                _clip16(f.vn * 100),
                _clip16(f.ve * 100),
                _clip16(f.vd * 100),
                _course_cdeg(f.vn, f.ve),
            )
        )

    def send_mission_current(self) -> None:
        f = self.flight
        total = self.missions.count
        if not f.mission:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif f.mission_done:
            state = mavlink.MISSION_STATE_COMPLETE
        elif f.behaviour is Behaviour.MISSION and f.armed:
            state = mavlink.MISSION_STATE_ACTIVE
        elif f.current == self.flavour.first_item and not f.reached:
            state = mavlink.MISSION_STATE_NOT_STARTED
        else:
            state = mavlink.MISSION_STATE_PAUSED
        in_mission = 1 if f.behaviour is Behaviour.MISSION else 2
        if self.flavour.home_in_mission and total:
            # ArduPilot: its home (item 0) is not counted, and the index is its own,
            # kept through the upload of a shorter mission (ArduCopter SITL: seq 6 of
            # a total of 2 until the current item is set).
            # Past the last item it stays there (seq == total).
            wire_total = total - 1
            seq = wire_total if f.current == total else f.current
        else:
            # At the end the current item stays the last one, as on PX4.
            seq = min(f.current, max(self.flavour.first_item, total - 1)) if total else 0
            wire_total = total or self.flavour.no_mission_total
        self.send(self.mav.mission_current_encode(seq, wire_total, state, in_mission))

    def send_battery(self) -> None:
        bat = self.flight.battery
        cells = min(bat.pack.cells, 10)
        cell_mv = round(bat.voltage_v / bat.pack.cells * 1000)
        voltages = [cell_mv] * cells + [65535] * (10 - cells)
        pct = bat.percent_as(self.flavour.battery_status_rounding)
        if pct <= 0:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif pct < 10:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif pct < 20:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        self.send(
            self.mav.battery_status_encode(
                0,
                mavlink.MAV_BATTERY_FUNCTION_ALL,
                mavlink.MAV_BATTERY_TYPE_LION,
                32767,
                voltages,
                _clip16(bat.current_a * 100),  # int16 cA: a tiny pack draws beyond it
                round(bat.consumed_mah),
                round(bat.consumed_hj),
                pct,
                round(bat.time_remaining_s),
                charge,
            )
        )

    def send_home(self) -> None:
        f = self.flight
        if not self.position_ready(self.now, _ORIGIN_SHARE):
            return  # ArduPilot has no home before its EKF origin, and says nothing
        lat, lon = f.home_lat_lon
        self.send(
            self.mav.home_position_encode(
                round(lat * 1e7),
                round(lon * 1e7),
                round(f.home_alt_amsl * 1000),
                f.home_n,
                f.home_e,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(f.sim_time * 1e6),
            )
        )

    def send_extended_sys_state(self) -> None:
        self.send(
            self.mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, self.flight.landed_state()
            )
        )

    def send_autopilot_version(self) -> None:
        major, minor, patch = _SW_VERSION[self.flavour.name]
        version = (
            (major << 24) | (minor << 16) | (patch << 8) | 255
        )  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        self.send(
            self.mav.autopilot_version_encode(
                _CAPABILITIES,
                version,
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                self.sysid,
            )
        )

    _SENDERS: ClassVar[dict[int, Callable[[TelemetryOut], None]]] = {
        st.HEARTBEAT: send_heartbeat,
        st.SYS_STATUS: send_sys_status,
        st.GPS_RAW_INT: send_gps_raw,
        st.GLOBAL_POSITION_INT: send_global_position,
        st.MISSION_CURRENT: send_mission_current,
        st.BATTERY_STATUS: send_battery,
        st.HOME_POSITION: send_home,
        st.EXTENDED_SYS_STATE: send_extended_sys_state,
        _AUTOPILOT_VERSION: send_autopilot_version,
    }


def _course_cdeg(vn: float, ve: float) -> int:
    """Course over ground in centidegrees; 65535 (unknown) when nearly still."""
    if math.hypot(vn, ve) <= 0.1:
        return 65535
    return round(math.degrees(math.atan2(ve, vn)) % 360 * 100)


def _clip16(value: float) -> int:
    return max(-32768, min(32767, round(value)))
