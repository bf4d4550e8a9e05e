"""The clock-rate check (uav_bridge.preflight.ClockWatch) against ArduCopter SITL.

SITL started at --speedup 10 runs its clock (time_boot_ms) ~10 times the wall
clock: a run told --speedup 1 must warn with both numbers, one told 10 must not.
One instance, both checks measured over the same seconds.
"""

from __future__ import annotations

import time

import pytest

from tests.sitl import sitl
from uav_bridge.connection import Connection
from uav_bridge.preflight import ClockWatch

SPEEDUP = 10


def test_arducopter_sitl_at_speedup_10_is_warned_about_when_told_1_and_not_when_told_10():
    with sitl("ardupilot", 1, speedup=SPEEDUP) as [v]:
        with Connection([v.url], lost_timeout=5.0) as conn:
            [vehicle] = conn.wait_vehicles(1, timeout=30)
            told_1 = ClockWatch([vehicle], speedup=1.0)
            told_10 = ClockWatch([vehicle], speedup=float(SPEEDUP))
            warned, warned_1 = [], []
            end = time.monotonic() + 15.0
            while not (told_1.done and told_10.done) and time.monotonic() < end:
                warned_1 += told_1.poll()
                warned += told_10.poll()
                time.sleep(0.05)
    rate = told_1.rates[v.sysid]
    assert rate == pytest.approx(SPEEDUP, rel=0.15)
    assert told_10.rates[v.sysid] == pytest.approx(rate, rel=0.05)
    assert warned == []
    [line] = warned_1
    assert f"vehicle {v.sysid}'s clock runs {rate:.1f}x the wall clock" in line
    assert "--speedup is 1:" in line
