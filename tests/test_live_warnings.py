"""`mrta run` says so when the depot is far from the vehicles or `--speedup` does
not match the vehicles' clock (uav_bridge.preflight), against stub vehicles.

The stub's clock (``time_boot_ms``) runs at its speedup, as SITL's does; the
same check against ArduCopter SITL is in tests/test_sitl_clock.py.
"""

from __future__ import annotations

import json
import time

import pytest

from mission.geodesy import LocalFrame
from sim_stub import Swarm, VehicleConfig
from uav_bridge.cli import main
from uav_bridge.connection import Connection
from uav_bridge.preflight import ClockWatch, clock_warning

DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)


def _run(swarm, tmp_path, *extra):
    frame = LocalFrame(*DEPOT)
    lat, lon = frame.to_wgs84(1.0, 0.0)
    tasks = tmp_path / "t.csv"
    tasks.write_text(f"id,lat,lon,deadline_min\n1,{float(lat):.7f},{float(lon):.7f},90\n")
    argv = ["run", "--tasks", str(tasks), "--json", "--quiet", "--no-routes", *extra]
    for _, url in swarm.endpoints:
        argv += ["--connect", url]
    return main(argv)


def test_run_warns_when_speedup_does_not_match_the_vehicles_clock(tmp_path, capsys):
    # End to end at 1 (warned); told right, nothing: ClockWatch below, same stub clock.
    told, warned = 1, True
    with Swarm(1, speedup=20, home=DEPOT, config=FAST) as swarm:
        _run(
            swarm,
            tmp_path,
            "--depot",
            f"{DEPOT[0]},{DEPOT[1]}",
            "--speedup",
            str(told),
            "--timeout",
            "4",
        )
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    rate = d["live"]["clock_rates"]["1"]
    assert rate == pytest.approx(20, rel=0.1)
    lines = [w for w in cap.err.splitlines() if "clock runs" in w]
    if warned:
        assert len(lines) == 1 and "--speedup is 1:" in lines[0], cap.err
        assert f"clock runs {rate:.1f}x the wall clock" in lines[0]
        assert d["live"]["warnings"] == lines
    else:
        assert lines == [] and d["live"]["warnings"] == []


def test_run_warns_when_the_depot_is_far_from_the_vehicles(tmp_path, capsys):
    far = LocalFrame(*DEPOT).to_wgs84(60.0, 0.0)  # the depot typed 60 km east
    with Swarm(1, speedup=20, home=DEPOT, config=FAST) as swarm:
        _run(
            swarm,
            tmp_path,
            "--depot",
            f"{float(far[0])},{float(far[1])}",
            "--speedup",
            "20",
            "--timeout",
            "2",
        )
    cap = capsys.readouterr()
    [line] = [w for w in cap.err.splitlines() if "from the depot" in w]
    assert line.startswith("warning: vehicle 1 is 60.0 km from the depot")
    assert "140 km range" in line and "--depot" in line
    assert json.loads(cap.out)["live"]["warnings"] == [line]


def test_clock_watch_reports_each_vehicle_once_and_checks_its_input():
    with Swarm(2, speedup=10, home=DEPOT, config=FAST) as swarm:
        with Connection([u for _, u in swarm.endpoints], lost_timeout=5) as conn:
            vehicles = conn.wait_vehicles(2, timeout=10)
            watch = ClockWatch(vehicles, speedup=1.0, window_s=1.0)
            right = ClockWatch(vehicles, speedup=10.0, window_s=1.0)
            lines, none = [], []
            while not (watch.done and right.done):
                lines += watch.poll()
                none += right.poll()
                time.sleep(0.02)
            assert watch.poll() == [] and none == []
    assert sorted(watch.rates) == [1, 2] and len(lines) == 2
    assert right.rates == pytest.approx(watch.rates, rel=0.05)
    assert all(r == pytest.approx(10, rel=0.15) for r in watch.rates.values())
    assert clock_warning(1, 4.7, 5.0) is None  # PX4 SIH at PX4_SIM_SPEED_FACTOR=5
    with pytest.raises(ValueError, match="speedup"):
        clock_warning(1, 1.0, 0.0)
    with pytest.raises(ValueError, match="window_s"):
        ClockWatch([], 1.0, window_s=0)
