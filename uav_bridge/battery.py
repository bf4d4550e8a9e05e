"""Battery state -> remaining flight range ``l^r`` of the allocator.

The Dec-MRTA incentive (Ghassemi et al., Eq. (1)) needs each robot's remaining
range ``l^r`` in km: a task is feasible only while ``Δ = l^r − (d_ri + d_i0)``
stays above the margin ε. On a UAV the range follows the battery, so the
bridge models it as a linear share of the vehicle's full range, less a reserve
that is never planned with::

    l^r = max(0, f · L_full − L_reserve)

where the remaining fraction ``f`` comes, in order of preference, from

1. BATTERY_STATUS.battery_remaining (percent),
2. SYS_STATUS.battery_remaining (percent),
3. BATTERY_STATUS.energy_consumed (hJ) against the pack's energy ``capacity_wh``,
4. BATTERY_STATUS.current_consumed (mAh) against the pack's ``capacity_mah``.

MAVLink marks unknown values with -1; those are skipped, and when no source is
known the range is unknown (``None``), never guessed. The telemetry tracker
stops offering SYS_STATUS once BATTERY_STATUS has reported a percentage, since
PX4 rounds the two differently (50 vs 51) and the range would flip between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RangeModel", "remaining_fraction"]

# MAVLink's "unknown" for battery_remaining, energy_consumed, current_consumed.
UNKNOWN = -1


def _known(value: float | None) -> bool:
    return value is not None and value != UNKNOWN and math.isfinite(value) and value >= 0


def remaining_fraction(
    *,
    percent: float | None = None,
    sys_percent: float | None = None,
    energy_consumed_hj: float | None = None,
    charge_consumed_mah: float | None = None,
    capacity_wh: float | None = None,
    capacity_mah: float | None = None,
) -> float | None:
    """Remaining battery fraction in [0, 1] from the first known source, or ``None``.

    Parameters
    ----------
    percent : float or None
        BATTERY_STATUS.battery_remaining, 0..100, -1 unknown.
    sys_percent : float or None
        SYS_STATUS.battery_remaining, 0..100, -1 unknown.
    energy_consumed_hj : float or None
        BATTERY_STATUS.energy_consumed in hectojoules, -1 unknown.
    charge_consumed_mah : float or None
        BATTERY_STATUS.current_consumed in mAh, -1 unknown.
    capacity_wh, capacity_mah : float or None
        The full pack's energy and charge; needed for the consumed fallbacks.
    """
    for p in (percent, sys_percent):
        if _known(p):
            return min(1.0, p / 100.0)
    if _known(energy_consumed_hj) and capacity_wh:
        # 1 Wh = 3600 J = 36 hJ.
        return max(0.0, 1.0 - energy_consumed_hj / (36.0 * capacity_wh))
    if _known(charge_consumed_mah) and capacity_mah:
        return max(0.0, 1.0 - charge_consumed_mah / capacity_mah)
    return None


@dataclass(frozen=True)
class RangeModel:
    """A vehicle's range as a linear function of its battery (see the module docs).

    Parameters
    ----------
    full_range_km : float, default 140
        Range on a full battery (the paper's UAV: 140 km).
    reserve_km : float, default 14
        Range kept back for landing and wind; never offered to the allocator.
    capacity_wh, capacity_mah : float or None
        The pack's energy and charge, used when the percentage is unknown.
    """

    full_range_km: float = 140.0
    reserve_km: float = 14.0
    capacity_wh: float | None = None
    capacity_mah: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.full_range_km) and self.full_range_km > 0):
            raise ValueError(f"full_range_km must be positive, got {self.full_range_km}")
        if not (math.isfinite(self.reserve_km) and 0 <= self.reserve_km < self.full_range_km):
            raise ValueError(
                f"reserve_km must be in [0, full_range_km={self.full_range_km}), "
                f"got {self.reserve_km}"
            )
        for name in ("capacity_wh", "capacity_mah"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive or None, got {value}")

    def range_from_fraction(self, fraction: float | None) -> float | None:
        """``max(0, f·L_full − L_reserve)`` in km, or ``None`` if `fraction` is."""
        if fraction is None:
            return None
        return max(0.0, min(1.0, fraction) * self.full_range_km - self.reserve_km)

    def remaining_range(
        self,
        *,
        percent: float | None = None,
        sys_percent: float | None = None,
        energy_consumed_hj: float | None = None,
        charge_consumed_mah: float | None = None,
    ) -> float | None:
        """Remaining range ``l^r`` in km from raw MAVLink battery fields (-1 = unknown)."""
        return self.range_from_fraction(
            remaining_fraction(
                percent=percent,
                sys_percent=sys_percent,
                energy_consumed_hj=energy_consumed_hj,
                charge_consumed_mah=charge_consumed_mah,
                capacity_wh=self.capacity_wh,
                capacity_mah=self.capacity_mah,
            )
        )
