"""Battery model: charge used in proportion to distance flown, plus a hover term.

The allocator reasons about remaining *range* (km) of each UAV (the paper's l^r),
so the stub's battery is calibrated in range: a full battery flies
``full_range_m`` of horizontal distance at cruise speed. Time spent airborne
without horizontal motion (climbing, descending, loitering, hovering) drains at
``1 / hover_endurance_s`` of a full battery per second. Horizontal flight is
charged only through the distance term, so that ``remaining * full_range`` is
the range left, which is what a client's battery -> range model assumes.

The derived wire quantities (mAh, hJ, volts, seconds left) follow from the used
fraction through a nominal pack (capacity and voltage curve), so that clients can
fall back on current or energy consumed when the percentage is unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SITL_COPTER_PACK", "Battery", "BatteryPack"]


@dataclass(frozen=True)
class BatteryPack:
    """Nominal pack of one vehicle.

    Parameters
    ----------
    full_range_m : float
        Horizontal distance a full battery flies, in metres (paper: 140 km).
    hover_endurance_s : float
        Seconds a full battery hovers.
    capacity_mah : float
        Charge of a full battery, for current_consumed (mAh).
    cells : int
        Series cells, for the voltage curve (4.2 V full, 3.5 V empty per cell).
    min_remaining : float
        Flying never drains the charge below this fraction (0: it empties).
        PX4 SITL's simulated battery stops at SIM_BAT_MIN_PCT, 50 %:
        ``BatteryPack(hover_endurance_s=60, min_remaining=0.5)`` is close to
        it (SITL drains 100 % per SIM_BAT_DRAIN = 60 s while armed).
    """

    full_range_m: float = 140_000.0
    hover_endurance_s: float = 140_000.0 / (40.0 / 3.6)
    capacity_mah: float = 22_000.0
    cells: int = 6
    min_remaining: float = 0.0

    def __post_init__(self) -> None:
        for name in ("full_range_m", "hover_endurance_s", "capacity_mah"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"battery: {name} must be positive, got {value}")
        if self.cells < 1:
            raise ValueError(f"battery: cells must be at least 1, got {self.cells}")
        if not 0.0 <= self.min_remaining < 1.0:
            raise ValueError(f"battery: min_remaining must be in [0, 1), got {self.min_remaining}")

    @property
    def nominal_voltage(self) -> float:
        return 3.7 * self.cells

    @property
    def capacity_j(self) -> float:
        return self.capacity_mah / 1000.0 * 3600.0 * self.nominal_voltage


# ArduCopter SITL's simulated battery (copter.parm: BATT_MONITOR 4, 3300 mAh, 3S),
# measured on this project's SITL build: it drains 0.22 %/s airborne (about 28 A),
# alike in the climb, the hover, cruise at 10 m/s and the descent, and not at all
# on the ground; a full pack lasts about 455 s. As a range-calibrated pack at the
# stub's 40 km/h cruise, that is 455 s x 11.1 m/s = 5.06 km.
_SITL_ENDURANCE_S = 455.0
#: The ArduPilot flavour's default pack: ArduCopter SITL's drain (0.22 %/s airborne).
SITL_COPTER_PACK = BatteryPack(
    full_range_m=_SITL_ENDURANCE_S * 40.0 / 3.6,
    hover_endurance_s=_SITL_ENDURANCE_S,
    capacity_mah=3300.0,
    cells=3,
)


class Battery:
    """State of charge of one vehicle; `used` is the fraction of a full pack used."""

    def __init__(self, pack: BatteryPack) -> None:
        self.pack = pack
        self.used = 0.0
        self.distance_m = 0.0  # horizontal distance flown since the last swap
        self.total_distance_m = 0.0
        self._rate = 0.0  # fraction per second over the last step, for the current

    @property
    def remaining(self) -> float:
        """Fraction of a full pack left, in [0, 1]."""
        return min(1.0, max(0.0, 1.0 - self.used))

    @property
    def empty(self) -> bool:
        return self.used >= 1.0

    @property
    def range_left_m(self) -> float:
        return self.remaining * self.pack.full_range_m

    def _drain(self, fraction: float) -> None:
        floor = self.pack.min_remaining
        if not floor:
            self.used += fraction
        elif self.used < 1.0 - floor:  # a forced lower charge stays where it was set
            self.used = min(self.used + fraction, 1.0 - floor)

    def fly(self, metres: float) -> None:
        """Charge a horizontal flight of `metres`."""
        self._drain(metres / self.pack.full_range_m)
        self.distance_m += metres
        self.total_distance_m += metres

    def hover(self, seconds: float) -> None:
        """Charge `seconds` airborne without horizontal motion."""
        self._drain(seconds / self.pack.hover_endurance_s)

    def note_rate(self, used_before: float, seconds: float) -> None:
        """Remember the drain rate over the last step (for current_battery)."""
        if seconds > 0:
            self._rate = (self.used - used_before) / seconds

    def swap(self) -> None:
        """A full battery, as after a swap at the depot."""
        self.used = 0.0
        self.distance_m = 0.0
        self._rate = 0.0

    def set_remaining(self, fraction: float) -> None:
        """Force the state of charge (tests and fault injection)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"battery fraction must be in [0, 1], got {fraction}")
        self.used = 1.0 - fraction

    # Wire quantities -------------------------------------------------------------

    @property
    def percent(self) -> int:
        """battery_remaining (%), rounded down like autopilots do."""
        return int(self.remaining * 100.0)

    def percent_as(self, rounding: str) -> int:
        """battery_remaining (%) made an integer by ``"floor"``, ``"round"`` or ``"ceil"``."""
        value = round(self.remaining * 100.0, 9)  # 50.2, not 50.20000000000001
        if rounding == "round":
            return math.floor(value + 0.5)  # C's roundf, as PX4: halves away from zero
        if rounding == "ceil":
            return math.ceil(value)
        return int(value)

    @property
    def voltage_v(self) -> float:
        return self.pack.cells * (3.5 + 0.7 * self.remaining)

    @property
    def current_a(self) -> float:
        return max(0.0, self._rate) * self.pack.capacity_j / self.pack.nominal_voltage

    @property
    def consumed_mah(self) -> float:
        return min(self.used, 1.0) * self.pack.capacity_mah

    @property
    def consumed_hj(self) -> float:
        """Energy consumed in hectojoules (BATTERY_STATUS.energy_consumed)."""
        return min(self.used, 1.0) * self.pack.capacity_j / 100.0

    @property
    def time_remaining_s(self) -> float:
        """Seconds of cruise flight left: range left over cruise speed."""
        cruise = self.pack.full_range_m / self.pack.hover_endurance_s
        return self.range_left_m / cruise
