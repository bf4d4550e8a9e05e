"""A mission uploaded in flight takes over at once, and runs no release on the way.

The same test body flies real SITL (ArduCopter, PX4 SIH) and the stub of the same
flavour: a vehicle on its way to victim A is given a mission to victim B. It must
turn to B without landing, RTL or hovering until a timeout, run no release item
of either mission during the replacement, fly B's mission from its first item
(MISSION_CURRENT), and release once, over B.
"""

from __future__ import annotations

import contextlib
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm
from tests.sitl import HOME, sitl
from tests.sitl_observer import metres
from uav_bridge import Connection, build_mission
from uav_bridge.takeover import take_over

pytestmark = pytest.mark.slow

SPEEDUP = {"ardupilot": 10.0, "px4": 5.0}


def _offset(north_m: float, east_m: float) -> tuple[float, float]:
    return (
        HOME[0] + north_m / 111_320.0,
        HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0]))),
    )


A = _offset(300.0, 0.0)
B = _offset(0.0, 250.0)


@contextlib.contextmanager
def _vehicle(where: str, autopilot: str):
    if where == "sitl":
        with sitl(autopilot, 1, speedup=SPEEDUP[autopilot]) as vs:
            yield vs[0].url
    else:
        with Swarm(1, autopilot=autopilot, speedup=SPEEDUP[autopilot], home=HOME[:2]) as swarm:
            yield swarm.endpoints[0][1]


def _bearing(lat1, lon1, lat2, lon2) -> float:
    dn = (lat2 - lat1) * 111_320.0
    de = (lon2 - lon1) * 111_320.0 * math.cos(math.radians(lat1))
    return math.degrees(math.atan2(de, dn))


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.mark.parametrize("where", ["stub", "sitl"])
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_mission_uploaded_in_flight_takes_over_at_its_first_item(where, autopilot):
    with _vehicle(where, autopilot) as url, Connection([url]) as conn:
        v = conn.wait_vehicles(1, timeout=30)[0]
        _wait(lambda: v.telemetry.home is not None and v.telemetry.lat, 60, "a position")
        first = 1 if autopilot == "ardupilot" else 0
        to_a = build_mission([A], autopilot=autopilot, depot=HOME[:2], task_ids=[1])
        take_over(v, to_a, start_seq=first, arm_timeout=60)
        a_wp = to_a.release_of(1) - 1
        # Well on the way to A, at cruise height.
        _wait(
            lambda: (
                v.telemetry.mission_current == a_wp
                and metres(*A, v.telemetry.lat, v.telemetry.lon) < 200
                and (v.telemetry.relative_alt_m or 0) > 5
            ),
            120,
            "the flight to A",
        )
        to_b = build_mission(
            [B], autopilot=autopilot, depot=HOME[:2], task_ids=[2], on_ground=False
        )
        release = to_b.release_of(2)
        releases: list[tuple[float, float]] = []  # where the vehicle was at each release

        def here() -> tuple[float, float]:
            t = v.telemetry
            return t.lat, t.lon

        # A release is the vehicle's own report: ArduPilot's "Gripper Released", once
        # per release item run (it reports no DO item reached; "Gripper load
        # released" follows when the servo has moved), PX4's release item reached.
        if autopilot == "ardupilot":
            v.on_statustext(lambda x: x.strip() == "Gripper Released" and releases.append(here()))
        else:
            v.on_item_reached(lambda seq: seq == release and releases.append(here()))
        t0 = time.perf_counter()
        report = take_over(v, to_b, start_seq=first)
        assert report.seq == first
        # take_over saw MISSION_CURRENT show it; the vehicle flies it from there.
        assert v.telemetry.mission_current in (first, first + 1)
        # Turning to B: the track points at B within 45 degrees.
        t = v.telemetry
        track = [(t.lat, t.lon)]
        turned = None
        min_alt = math.inf
        modes = set()
        deadline = time.monotonic() + 60
        while not releases and time.monotonic() < deadline:
            time.sleep(0.05)
            t = v.telemetry
            min_alt = min(min_alt, t.relative_alt_m or 0.0)
            modes.add(t.mode)
            track.append((t.lat, t.lon))
            old = next((p for p in reversed(track) if metres(*p, t.lat, t.lon) > 8), None)
            if turned is None and old is not None:
                heading = _bearing(*old, t.lat, t.lon)
                to_target = _bearing(t.lat, t.lon, *B)
                if abs((heading - to_target + 180) % 360 - 180) < 45:
                    turned = time.perf_counter() - t0
        assert releases, v.statustexts[-20:]
        assert turned is not None and turned < 10.0, (
            turned,
            len(track),
            time.perf_counter() - t0,
            releases,
        )
        assert min_alt > 5.0  # no landing on the way
        assert not modes & {"RTL", "LAND", "AUTO.RTL", "AUTO.LAND", "RETURN"}, modes
        time.sleep(2.0)  # a second release would show by now
        # No release item of either mission ran on the way: one release, over B.
        assert len(releases) == 1, releases
        assert metres(*B, *releases[0]) < 25.0, releases
        with contextlib.suppress(Exception):
            v.command(mavlink.MAV_CMD_NAV_LAND, check=False)
