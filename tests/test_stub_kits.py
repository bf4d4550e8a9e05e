"""The stubs' kits reconciled with the books (uav_bridge.demo.stub_kits)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mission.geodesy import LocalFrame
from uav_bridge.demo import stub_kits

FRAME = LocalFrame(47.0, 8.0)


def _kit(x_km: float, y_km: float, t: float = 0.0):
    lat, lon = (float(v) for v in FRAME.to_wgs84(x_km, y_km))
    return SimpleNamespace(seq=3, lat=lat, lon=lon, alt_m=20.0, sim_time_s=t)


def _result(status, late=()):
    xy = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    return SimpleNamespace(
        task_xy=xy, task_ids=[10, 11, 12, 13], task_status=status,
        live={"late_releases": list(late)},
    )


def test_every_kit_is_sorted_booked_late_wasted_off_target_or_unbooked():
    states = [
        SimpleNamespace(sysid=1, releases=[_kit(1.0, 0.0), _kit(2.001, 0.0), _kit(9.0, 9.0)]),
        SimpleNamespace(sysid=2, releases=[_kit(1.01, 0.0), _kit(3.0, 0.0, t=42.0)]),
    ]
    r = _result(["done", "expired", "open", "open"], late=[11])
    kits = stub_kits(states, FRAME, r)
    assert kits["released"] == 5
    assert kits["booked"] == 1  # task 10
    assert kits["late"] == 1  # task 11, reported after its deadline
    assert kits["wasted"] == 1  # vehicle 2's second kit over task 10
    assert kits["off_target"] == 1  # 9 km from every victim
    # Task 12: a kit fell on it and nobody booked or reported it late.
    assert kits["unbooked"] == [{"task": 12, "vehicle": 2, "sim_s": 42.0}]


def test_no_tasks_every_kit_is_off_target():
    r = SimpleNamespace(task_xy=np.empty((0, 2)), task_ids=[], task_status=[], live={})
    kits = stub_kits([SimpleNamespace(sysid=1, releases=[_kit(0, 0)])], FRAME, r)
    assert kits["released"] == 1 and kits["off_target"] == 1 and kits["unbooked"] == []
