"""What a live run warns about when it starts: a far depot and a clock that does not match.

Neither stops a run (the operator may mean it), but both silently spoil it:

- **A far depot.** Vehicles start at the depot; one farther from it than
  :data:`DEPOT_RANGE_SHARE` of its full range (14 km of 140) spends much of its
  battery before its first task, or cannot get there at all: a depot typed
  wrong, or the vehicles' home elsewhere. The warning names the distance and
  the range.
- **A clock that does not match ``--speedup``.** Mission minutes are the wall
  clock times the speedup; SITL and the stub run faster than real time by their
  own setting (ArduCopter SITL ``--speedup``, PX4 SIH ``PX4_SIM_SPEED_FACTOR``,
  which runs somewhat slower than asked: ~4.7 at 5). :class:`ClockWatch`
  measures each vehicle's clock from ``time_boot_ms`` (GLOBAL_POSITION_INT,
  ATTITUDE, SYSTEM_TIME) against the wall clock over the first
  :data:`CLOCK_WINDOW_S` seconds and warns, with both numbers, when they differ
  by more than :data:`CLOCK_TOLERANCE`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "CLOCK_TOLERANCE",
    "CLOCK_WINDOW_S",
    "DEPOT_RANGE_SHARE",
    "ClockWatch",
    "clock_warning",
    "depot_warnings",
]

#: Wall seconds over which a vehicle's clock rate is measured.
CLOCK_WINDOW_S = 3.0
#: Relative difference between the measured rate and ``--speedup`` that is warned about.
CLOCK_TOLERANCE = 0.2
#: A vehicle farther from the depot than this share of its full range is warned about.
DEPOT_RANGE_SHARE = 0.1


def depot_warnings(vehicles: Sequence, frame, full_range_km: float) -> list[str]:
    """One line per vehicle (with a position) farther from the depot (`frame`'s
    origin) than ``DEPOT_RANGE_SHARE * full_range_km``."""
    if not full_range_km > 0:
        raise ValueError(f"full_range_km must be positive, got {full_range_km}")
    out = []
    ox, oy = (float(v) for v in frame.origin_km)
    for v in vehicles:
        pos = v.telemetry.position_km(frame)
        if pos is None:
            continue
        d = math.hypot(pos[0] - ox, pos[1] - oy)
        if d > DEPOT_RANGE_SHARE * full_range_km:
            out.append(
                f"warning: vehicle {v.sysid} is {d:.1f} km from the depot "
                f"({frame.lat:.6f},{frame.lon:.6f}), more than {DEPOT_RANGE_SHARE:.0%} of its "
                f"{full_range_km:g} km range (check --depot)"
            )
    return out


def clock_warning(sysid: int, rate: float, speedup: float) -> str | None:
    """The warning for a vehicle whose clock runs `rate` times the wall clock
    under ``--speedup`` `speedup`, or None when they agree within the tolerance."""
    if not (math.isfinite(speedup) and speedup > 0):
        raise ValueError(f"speedup must be positive, got {speedup}")
    if abs(rate / speedup - 1.0) <= CLOCK_TOLERANCE:
        return None
    return (
        f"warning: vehicle {sysid}'s clock runs {rate:.1f}x the wall clock but --speedup is "
        f"{speedup:g}: mission times, lead points and turnarounds are off by {rate / speedup:.2f}x "
        f"(give --speedup {rate:.1f})"
    )


@dataclass
class _Start:
    boot_ms: int
    wall: float


class ClockWatch:
    """Measures each vehicle's clock rate from its ``time_boot_ms`` over the first
    `window_s` wall seconds after it is made, and warns once per vehicle.

    Parameters
    ----------
    vehicles : sequence of Vehicle
    speedup : float
        What the run was told (``--speedup``).
    window_s : float
        Wall seconds of the measurement.
    """

    def __init__(self, vehicles: Sequence, speedup: float, window_s: float = CLOCK_WINDOW_S):
        if not window_s > 0:
            raise ValueError(f"window_s must be positive, got {window_s}")
        clock_warning(0, speedup, speedup)  # validates speedup
        self.vehicles, self.speedup, self.window_s = list(vehicles), float(speedup), window_s
        self.rates: dict[int, float] = {}
        self._starts: dict[int, _Start] = {}
        self._made = time.monotonic()
        self.poll()

    @property
    def done(self) -> bool:
        """Every vehicle measured, or the window long past (a vehicle that reports no clock)."""
        late = time.monotonic() - self._made > 3 * self.window_s
        return late or len(self.rates) == len(self.vehicles)

    def poll(self) -> list[str]:
        """Warnings for the vehicles whose measurement ended since the last poll."""
        out = []
        for v in self.vehicles:
            sysid = int(v.sysid)
            clock = v.telemetry.boot_clock
            if sysid in self.rates or clock is None:
                continue
            boot_ms, wall = clock
            start = self._starts.get(sysid)
            if start is None or boot_ms < start.boot_ms:  # first sample, or a reboot
                self._starts[sysid] = _Start(boot_ms, wall)
                continue
            if wall - start.wall < self.window_s:
                continue
            rate = (boot_ms - start.boot_ms) / 1000.0 / (wall - start.wall)
            self.rates[sysid] = rate
            text = clock_warning(sysid, rate, self.speedup)
            if text is not None:
                out.append(text)
        return out

    def wait(self, timeout: float | None = None) -> list[str]:
        """Poll until :attr:`done` (or `timeout` wall seconds); every warning."""
        end = time.monotonic() + (3 * self.window_s if timeout is None else timeout)
        out = []
        while True:
            out += self.poll()
            if self.done or time.monotonic() >= end:
                return out
            time.sleep(0.05)
