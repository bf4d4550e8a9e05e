"""Invariants of the flight model, without sockets (hypothesis property tests)."""

from __future__ import annotations

import itertools
import math

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import PX4, MissionItem, VehicleConfig
from sim_stub.flavour import Behaviour
from sim_stub.flight import Flight, LocalFrame

HOME = (47.397742, 8.545594, 488.0)


def _item(seq, cmd, lat=0.0, lon=0.0, alt=0.0, p1=0.0, p2=0.0, frame=6) -> MissionItem:
    return MissionItem(seq, frame, cmd, 0, 1, p1, p2, 0.0, 0.0,
                       round(lat * 1e7), round(lon * 1e7), alt)  # fmt: skip


def _mission(points, holds):
    frame = LocalFrame(HOME[0], HOME[1])
    items = [_item(0, mavlink.MAV_CMD_NAV_TAKEOFF, alt=20.0)]
    for (n, e, alt), hold in zip(points, holds, strict=True):
        lat, lon = frame.to_latlon(n, e)
        items.append(_item(len(items), mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, alt, p1=hold))
        items.append(_item(len(items), mavlink.MAV_CMD_DO_GRIPPER, p2=0, frame=2))
    items.append(_item(len(items), mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=2))
    return items


def _run(items, step: float) -> Flight:
    f = Flight(PX4, VehicleConfig(turnaround_s=1e9), HOME)
    f.load_mission(items)
    f.set_behaviour(Behaviour.MISSION)
    f.arm()
    for _ in range(200_000):
        f.advance(step)
        if f.landed and f.mission_done:
            break
    return f


points = st.lists(
    st.tuples(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(5, 120)),
    min_size=1,
    max_size=4,
)


@settings(max_examples=25, deadline=None)
@given(points=points, holds=st.lists(st.floats(0, 120), min_size=4, max_size=4),
       step=st.sampled_from([0.05, 1.0, 7.3, 60.0, 500.0]))  # fmt: skip
def test_timing_and_distance_do_not_depend_on_the_step_size(points, holds, step):
    items = _mission(points, holds[: len(points)])
    # The reference at 0.25 s, against steps from 0.05 s to 500 s: with the reference
    # at 0.05 s the test took 29 s of one CI run (flights of up to 40 km, 25 examples).
    fine, coarse = _run(items, 0.25), _run(items, step)
    assert fine.reached == coarse.reached == list(range(len(items)))
    for (s1, t1), (s2, t2) in zip(fine.reached_at, coarse.reached_at, strict=True):
        assert s1 == s2 and math.isclose(t1, t2, rel_tol=1e-9, abs_tol=1e-6)
    assert math.isclose(fine.battery.used, coarse.battery.used, rel_tol=1e-9, abs_tol=1e-12)
    # Distance flown is the polygon out and back (the legs of the route), up to the
    # 1e-7 degree quantisation of the waypoints (about a centimetre per leg end).
    route = [(0.0, 0.0)] + [(n, e) for n, e, _ in points] + [(0.0, 0.0)]
    legs = sum(math.dist(a, b) for a, b in itertools.pairwise(route))
    assert math.isclose(coarse.battery.distance_m, legs, abs_tol=0.02 * len(route))
    assert coarse.payload == 5 - len(points)
    assert (coarse.n, coarse.e, coarse.alt) == (0.0, 0.0, 0.0) and not coarse.armed


@settings(max_examples=25, deadline=None)
@given(lat=st.floats(-80, 80), lon=st.floats(-179, 179),
       n=st.floats(-30_000, 30_000), e=st.floats(-30_000, 30_000))  # fmt: skip
def test_local_frame_round_trips(lat, lon, n, e):
    frame = LocalFrame(lat, lon)
    back = frame.to_ne(*frame.to_latlon(n, e))
    assert math.isclose(back[0], n, abs_tol=1e-6) and math.isclose(back[1], e, abs_tol=1e-6)


def test_battery_is_range_calibrated():
    f = _run(_mission([(10_000.0, 0.0, 20.0)], [0.0]), 5.0)
    pack = f.battery.pack
    vertical_s = 20 / 3 + 10 / 3 + 30 / 2
    expected = 20_000 / pack.full_range_m + vertical_s / pack.hover_endurance_s
    # (1e-6: the waypoint is quantised to 1e-7 degrees on the wire, ~1 cm.)
    assert math.isclose(f.battery.used, expected, rel_tol=1e-6)
    assert math.isclose(f.battery.range_left_m, (1 - expected) * 140_000, rel_tol=1e-6)
