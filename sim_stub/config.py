"""Per-vehicle settings of a stub vehicle (airframe, payload, timings)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_stub.battery import BatteryPack

__all__ = ["VehicleConfig"]


@dataclass(frozen=True)
class VehicleConfig:
    """Settings of one stub vehicle; the defaults are the paper's UAV.

    Parameters
    ----------
    cruise_speed_ms : float
        Horizontal speed (40 km/h, the reference implementation's UAV).
    climb_rate_ms, descent_rate_ms : float
        Vertical speeds.
    takeoff_alt_m : float
        Take-off altitude above home when NAV_TAKEOFF gives none (PX4's
        MIS_TAKEOFF_ALT).
    rtl_alt_m : float
        Return altitude above home (RTL climbs to it first if lower).
    payload_capacity : int
        Survival kits carried when full; DO_GRIPPER releases one.
    battery : BatteryPack, optional
        Range-calibrated battery; None (the default) takes the flavour's pack:
        PX4 the paper's 140 km range, ArduPilot ArduCopter SITL's drain
        (:data:`sim_stub.battery.SITL_COPTER_PACK`, about 5 km).
    turnaround_s : float
        Simulated seconds on the ground at home, disarmed, before the battery
        is swapped and the payload refilled (PX4 flavour; an ArduPilot vehicle
        waits for MAV_CMD_BATTERY_RESET and a DO_GRIPPER grab).
    max_items : int
        Mission capacity (larger uploads get MAV_MISSION_NO_SPACE).
    position_delay_s : float
        Wall-clock seconds after start before the ArduPilot flavour has a
        position estimate (arming in GUIDED is refused until then). As on
        ArduCopter SITL, its GPS has a fix after a quarter of it (GPS_RAW_INT
        fix_type 0 and GLOBAL_POSITION_INT lat/lon 0 before), and its EKF
        origin and HOME_POSITION after half of it.
    disarm_delay_s : float
        Wall-clock seconds an armed ArduPilot vehicle waits on the ground
        before it disarms itself (ArduCopter's DISARM_DELAY).
    """

    cruise_speed_ms: float = 40.0 / 3.6
    climb_rate_ms: float = 3.0
    descent_rate_ms: float = 2.0
    takeoff_alt_m: float = 2.5
    rtl_alt_m: float = 30.0
    payload_capacity: int = 5
    battery: BatteryPack | None = None
    turnaround_s: float = 60.0
    max_items: int = 500
    position_delay_s: float = 3.0
    disarm_delay_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("cruise_speed_ms", "climb_rate_ms", "descent_rate_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"vehicle config: {name} must be positive, got {value}")
        for name in ("takeoff_alt_m", "rtl_alt_m", "turnaround_s", "position_delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"vehicle config: {name} must be >= 0, got {value}")
        if not self.disarm_delay_s > 0:
            raise ValueError(
                f"vehicle config: disarm_delay_s must be > 0, got {self.disarm_delay_s}"
            )
        if self.payload_capacity < 0:
            raise ValueError(
                f"vehicle config: payload_capacity must be >= 0, got {self.payload_capacity}"
            )
        if self.max_items < 1:
            raise ValueError(f"vehicle config: max_items must be >= 1, got {self.max_items}")
