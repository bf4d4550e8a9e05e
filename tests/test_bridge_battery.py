"""Battery -> remaining range model, and the telemetry it feeds."""

from __future__ import annotations

import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.geodesy import LocalFrame
from tests.bridge_peer import ScriptedVehicle
from uav_bridge.battery import RangeModel, remaining_fraction
from uav_bridge.connection import Connection


def test_percent_first_then_sys_status_then_energy_then_charge():
    assert remaining_fraction(percent=40, sys_percent=90) == pytest.approx(0.4)
    assert remaining_fraction(percent=-1, sys_percent=90) == pytest.approx(0.9)
    # 100 Wh pack, 1800 hJ = 50 Wh consumed.
    assert remaining_fraction(
        percent=-1, sys_percent=-1, energy_consumed_hj=1800, capacity_wh=100
    ) == pytest.approx(0.5)
    assert remaining_fraction(
        percent=-1, energy_consumed_hj=-1, charge_consumed_mah=1000, capacity_mah=4000
    ) == pytest.approx(0.75)


def test_unknown_everywhere_is_none_not_a_guess():
    assert remaining_fraction() is None
    assert remaining_fraction(percent=-1, sys_percent=-1, energy_consumed_hj=-1) is None
    # Consumed energy without a capacity tells nothing about what is left.
    assert remaining_fraction(percent=-1, energy_consumed_hj=500) is None
    assert RangeModel().remaining_range(percent=-1) is None


def test_range_is_share_of_full_range_minus_reserve():
    model = RangeModel(full_range_km=100, reserve_km=10)
    assert model.remaining_range(percent=100) == pytest.approx(90)
    assert model.remaining_range(percent=50) == pytest.approx(40)
    assert model.remaining_range(percent=5) == 0.0  # below the reserve: nothing to plan with
    consumed = RangeModel(full_range_km=100, reserve_km=0, capacity_mah=5000)
    assert consumed.remaining_range(charge_consumed_mah=4000) == pytest.approx(20)
    assert consumed.remaining_range(charge_consumed_mah=9000) == 0.0


@pytest.mark.parametrize(
    ("kw", "fragment"),
    [
        ({"full_range_km": 0}, "full_range_km must be positive"),
        ({"full_range_km": 10, "reserve_km": 10}, "reserve_km must be in"),
        ({"reserve_km": -1}, "reserve_km must be in"),
        ({"capacity_wh": 0}, "capacity_wh must be positive"),
    ],
)
def test_model_validation(kw, fragment):
    with pytest.raises(ValueError, match=fragment):
        RangeModel(**kw)


@given(
    a=st.integers(0, 100),
    b=st.integers(0, 100),
    full=st.floats(1, 500),
    share=st.floats(0, 0.99),
)
def test_range_monotone_and_bounded(a, b, full, share):
    model = RangeModel(full_range_km=full, reserve_km=share * full)
    ra, rb = model.remaining_range(percent=a), model.remaining_range(percent=b)
    assert 0 <= ra <= full - model.reserve_km + 1e-9
    if a <= b:
        assert ra <= rb + 1e-12


def test_telemetry_from_a_vehicle():
    model = RangeModel(full_range_km=140, reserve_km=14)
    with Connection("udpin:127.0.0.1:0", stream_rates={}, range_model=model) as conn:
        port = conn.links[0].local_address[1]
        telemetry = {"lat": 47.3977, "lon": 8.5456, "battery": 50, "landed": 1}
        with ScriptedVehicle(port, telemetry=telemetry) as peer:
            vehicle = conn.wait_vehicle(timeout=10)
            deadline = time.monotonic() + 10
            # each field comes in its own message: wait for the last of them
            while any(
                getattr(vehicle.telemetry, k) is None
                for k in ("remaining_range_km", "landed_state", "voltage_v", "relative_alt_m")
            ):
                assert time.monotonic() < deadline
                time.sleep(0.02)
            t = vehicle.telemetry
            assert t.lat == pytest.approx(47.3977) and t.lon == pytest.approx(8.5456)
            assert t.relative_alt_m == pytest.approx(30.0) and t.alt_m == pytest.approx(500.0)
            assert t.battery_fraction == pytest.approx(0.5)
            assert t.remaining_range_km == pytest.approx(56.0)
            assert t.landed_state == "on_ground" and t.voltage_v == pytest.approx(16.0)
            assert t.autopilot == "px4" and not t.armed
            # Robot state for the allocator: km in the depot-centred frame.
            frame = LocalFrame(47.3977, 8.5456, origin_km=(10.0, 14.0))
            assert t.position_km(frame) == pytest.approx((10.0, 14.0), abs=1e-6)
            # A per-vehicle model, and the unknown percentage falling back to energy.
            vehicle.range_model = RangeModel(full_range_km=100, reserve_km=0, capacity_wh=50)
            peer.telemetry = {**telemetry, "battery": -1, "energy_hj": 900}
            while vehicle.telemetry.battery_fraction != pytest.approx(0.5):
                assert time.monotonic() < deadline
                time.sleep(0.02)
            assert vehicle.telemetry.remaining_range_km == pytest.approx(50.0)
            assert vehicle.telemetry.as_dict()["remaining_range_km"] == pytest.approx(50.0)
