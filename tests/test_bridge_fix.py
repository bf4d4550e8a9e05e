"""No position before a GPS fix and an EKF origin: telemetry, the stub's start, status, run.

On ArduCopter SITL GLOBAL_POSITION_INT says lat/lon 0 until the GPS is
detected, then gives the GPS position before the EKF has an origin; the bridge
must report neither, and ``mrta run`` must wait and never take one as its depot.
The SITL tests at the end skip when ``../shared/sitl`` is absent.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geodesy import LocalFrame
from sim_stub import BatteryPack, Swarm, VehicleConfig
from tests.test_stub_client import Client
from uav_bridge.cli import main
from uav_bridge.connection import Connection
from uav_bridge.telemetry import (
    NO_FIX,
    NO_ORIGIN,
    NO_POSITION,
    TelemetryTracker,
    wait_position_ready,
)

HOME = (-35.363261, 149.165230)  # southern and eastern: a sign error shows


def _gpi(lat: float, lon: float):
    return mavlink.MAVLink_global_position_int_message(
        0, round(lat * 1e7), round(lon * 1e7), 584_000, 0, 0, 0, 0, 0
    )


def _gps(fix: int, lat: float = 0.0, lon: float = 0.0):
    return mavlink.MAVLink_gps_raw_int_message(
        0, fix, round(lat * 1e7), round(lon * 1e7), 584_000, 80, 120, 0, 0, 10
    )


def _home(lat: float, lon: float):
    return mavlink.MAVLink_home_position_message(
        round(lat * 1e7), round(lon * 1e7), 584_000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
    )


def _origin(lat: float, lon: float):
    return mavlink.MAVLink_gps_global_origin_message(round(lat * 1e7), round(lon * 1e7), 584_000)


def _tracker() -> TelemetryTracker:
    return TelemetryTracker(1, 1, "ardupilot", mavlink.MAV_TYPE_QUADROTOR)


def _far_km(lat: float, lon: float) -> float:
    x, y = LocalFrame(*HOME).to_local(lat, lon)
    return math.hypot(float(x), float(y))


# ----------------------------------------------------------------------------- telemetry


def test_position_hidden_through_arducopters_start_sequence():
    t = _tracker()
    frame = LocalFrame(*HOME)
    # As SITL before its GPS is detected: fix_type 0 and lat/lon 0.
    t.update(_gps(0))
    t.update(_gpi(0.0, 0.0))
    s = t.snapshot()
    assert (s.lat, s.lon, s.alt_m, s.relative_alt_m) == (None, None, None, None)
    assert not s.position_ready and s.position_note == NO_FIX and s.gps_fix == 0
    assert s.position_km(frame) is None
    # GPS fix (SITL reports 6, RTK fixed), but no EKF origin yet: still not real.
    t.update(_gps(6, *HOME))
    t.update(_gpi(*HOME))
    s = t.snapshot()
    assert s.lat is None and s.position_note == NO_ORIGIN and s.gps_fix == 6
    # Home arrives: the position must be one sent after it, not the old one.
    t.update(_home(*HOME))
    s = t.snapshot()
    assert s.lat is None and s.position_note == NO_POSITION
    t.update(_gpi(HOME[0] + 0.001, HOME[1]))
    s = t.snapshot()
    assert s.position_ready and s.position_note is None
    assert s.lat == pytest.approx(HOME[0] + 0.001) and s.lon == pytest.approx(HOME[1])
    assert s.position_km(frame) == pytest.approx((0.0, 0.111), abs=0.002)
    # The fix goes: so does the position, until a new one with a fix.
    t.update(_gps(1))
    assert t.snapshot().lat is None and t.snapshot().position_note == NO_FIX
    t.update(_gps(3, *HOME))
    assert t.snapshot().position_note == NO_POSITION
    t.update(_gpi(*HOME))
    assert t.snapshot().position_ready


def test_gps_global_origin_counts_as_the_origin_and_json_says_why():
    t = _tracker()
    t.update(_gps(3, *HOME))
    t.update(_gpi(*HOME))
    d = t.snapshot().as_dict()
    assert d["lat"] is None and d["lon"] is None and d["position_note"] == NO_ORIGIN
    assert d["position_ready"] is False
    json.dumps(d)
    t.update(_origin(*HOME))
    t.update(_gpi(*HOME))
    d = t.snapshot().as_dict()
    assert d["position_ready"] and d["origin"] == pytest.approx([*HOME, 584.0])
    assert d["lat"] == pytest.approx(HOME[0])


class _Fake:
    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.tracker = TelemetryTracker(sysid, 1, "ardupilot", 2, lost_timeout=60.0)
        self.tracker.update(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))

    @property
    def telemetry(self):
        return self.tracker.snapshot()


def test_wait_position_ready_reports_and_names_who_is_missing():
    a, b = _Fake(1), _Fake(2)
    a.tracker.update(_gps(1))
    lines: list[str] = []
    with pytest.raises(TimeoutError) as err:
        wait_position_ready([a, b], 0.3, report=lines.append, poll_s=0.02)
    assert str(err.value) == (
        "no GPS fix and EKF origin within 0.3 s: vehicle 1 (no GPS fix yet: GPS_RAW_INT "
        "fix type 1), vehicle 2 (no GPS fix yet: no GPS_RAW_INT)"
    )
    assert lines and lines[0].startswith("waiting for GPS fix: vehicle 1, 2 (no GPS fix yet)")
    assert len(lines) == 1  # said again only when it changes (or every 10 s)
    for v in (a, b):
        for msg in (_gps(3, *HOME), _home(*HOME), _gpi(*HOME)):
            v.tracker.update(msg)
    wait_position_ready([a, b], 0.3)

    def clash() -> None:
        raise ValueError("vehicle 1 is heard on two links")

    with pytest.raises(ValueError, match="two links"):
        wait_position_ready([a, b], 5.0, check=clash)


# ----------------------------------------------------------------------------- stub


def test_stub_ardupilot_start_matches_sitl():
    """Fix at 1/4 of position_delay_s, home at 1/2, armable at the end; zeros before."""
    start = time.monotonic()
    config = VehicleConfig(position_delay_s=8.0)
    with Swarm(1, autopilot="ardupilot", speedup=10, home=HOME, config=config) as swarm:
        c = Client(swarm.endpoints[0][1])
        try:
            c.wait_heartbeat()
            for msg_id in (24, 33, 242):  # GPS_RAW_INT, GLOBAL_POSITION_INT, HOME_POSITION
                c.request_stream(msg_id, 5)

            def window(until: float) -> list:
                return c.collect(max(0.0, start + until - time.monotonic()))

            before = window(1.5)
            time.sleep(max(0.0, start + 2.5 - time.monotonic()))
            c.flush()
            fixed = window(3.5)
            time.sleep(max(0.0, start + 4.5 - time.monotonic()))
            c.flush()
            origin = window(5.5)
        finally:
            c.close()
        texts = swarm.vehicle(1).statustexts()

    def of(msgs, kind):
        return [m for m in msgs if m.get_type() == kind]

    assert of(before, "GPS_RAW_INT") and of(before, "GLOBAL_POSITION_INT")
    assert all(m.fix_type == 0 and m.lat == 0 == m.lon for m in of(before, "GPS_RAW_INT"))
    assert all(m.lat == 0 == m.lon for m in of(before, "GLOBAL_POSITION_INT"))
    assert not of(before, "HOME_POSITION")  # ArduPilot has no home before its origin
    assert all(m.fix_type >= 3 for m in of(fixed, "GPS_RAW_INT")) and of(fixed, "GPS_RAW_INT")
    gpi = of(fixed, "GLOBAL_POSITION_INT")
    assert gpi and all(_far_km(m.lat / 1e7, m.lon / 1e7) < 0.01 for m in gpi)
    assert not of(fixed, "HOME_POSITION")
    homes = of(origin, "HOME_POSITION")
    assert homes and _far_km(homes[0].latitude / 1e7, homes[0].longitude / 1e7) < 0.01
    assert "GPS 1: detected u-blox" in texts and "EKF3 IMU0 origin set" in texts


def test_stub_px4_has_its_fix_at_once():
    with Swarm(1, autopilot="px4", speedup=10, home=HOME) as swarm:
        with Connection(swarm.endpoints[0][1]) as conn:
            v = conn.wait_vehicle(1, timeout=10)
            wait_position_ready([v], 5.0)
            t = v.telemetry
            assert t.gps_fix >= 3 and _far_km(t.lat, t.lon) < 0.01


# ----------------------------------------------------------------------------- CLI


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_status_before_the_fix_says_so(capsys):
    config = VehicleConfig(position_delay_s=60.0)
    with Swarm(1, autopilot="ardupilot", speedup=10, home=HOME, config=config) as swarm:
        url = swarm.endpoints[0][1]
        code, out, _ = _run(capsys, "status", "--connect", url, "--listen", "1.5")
        assert code == 0
        row = out.splitlines()[1]
        assert NO_FIX in row and "0.0000000" not in row
        code, out, _ = _run(capsys, "status", "--connect", url, "--listen", "1.5", "--json")
    assert code == 0
    (v,) = json.loads(out)["vehicles"]
    assert v["lat"] is None and v["lon"] is None and v["relative_alt_m"] is None
    assert v["position_ready"] is False and v["position_note"] == NO_FIX
    assert v["gps_fix"] == 0


def _tasks_csv(path, rows) -> None:
    frame = LocalFrame(*HOME)
    lines = ["id,lat,lon,deadline_min"]
    for tid, x, y in rows:
        lat, lon = frame.to_wgs84(x, y)
        lines.append(f"{tid},{float(lat):.7f},{float(lon):.7f},120")
    path.write_text("\n".join(lines) + "\n")


def test_run_gives_up_on_no_fix_with_one_line(capsys, tmp_path):
    tasks = tmp_path / "t.csv"
    _tasks_csv(tasks, [(1, 1.0, 1.0)])
    config = VehicleConfig(position_delay_s=60.0)
    with Swarm(1, autopilot="ardupilot", speedup=10, home=HOME, config=config) as swarm:
        code, out, err = _run(
            capsys, "run", "--connect", swarm.endpoints[0][1], "--tasks", tasks,
            "--fix-timeout", "1.5", "--quiet",
        )  # fmt: skip
        assert swarm.state(1).uploads_completed == 0  # nothing planned on a made-up depot
    assert code == 2 and out == ""
    assert "waiting for GPS fix: vehicle 1 (no GPS fix yet)" in err
    last = err.strip().splitlines()[-1]
    assert last == (
        "mrta run: error: no GPS fix and EKF origin within 1.5 s: vehicle 1 (no GPS fix "
        "yet: GPS_RAW_INT fix type 0); wait longer with --fix-timeout S"
    )
    assert "Traceback" not in err


def test_run_waits_for_the_fix_and_takes_home_as_the_depot(capsys, tmp_path):
    """No --depot, no depot in the file: the depot is the vehicle's home, not 0,0."""
    tasks = tmp_path / "t.csv"
    _tasks_csv(tasks, [(1, 1.5, 1.0), (2, -1.0, 1.5)])
    # origin at 4 s; the paper's 140 km pack (the fleet default), not the SITL-like one
    config = VehicleConfig(position_delay_s=8.0, turnaround_s=0.0, battery=BatteryPack())
    with Swarm(1, autopilot="ardupilot", speedup=300, home=HOME, config=config) as swarm:
        code, out, err = _run(
            capsys, "run", "--connect", swarm.endpoints[0][1], "--tasks", tasks,
            "--speedup", "300", "--json", "--quiet", "--timeout", "90",
        )  # fmt: skip
        releases = swarm.state(1).releases
    assert code == 0, err
    assert "waiting for GPS fix: vehicle 1" in err
    d = json.loads(out)
    assert d["tasks_done"] == 2 and d["live"]["ended"] == "complete"
    # The kits were dropped at the tasks: the depot the plan used was home.
    frame = LocalFrame(*HOME)
    dropped = sorted(
        tuple(round(float(v), 1) for v in frame.to_local(r.lat, r.lon)) for r in releases
    )
    assert dropped == [(-1.0, 1.5), (1.5, 1.0)]


# ----------------------------------------------------------------------------- SITL


def _trace_until_ready(vehicle, timeout: float) -> list:
    snaps = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        t = vehicle.telemetry
        snaps.append(t)
        if t.position_ready:
            return snaps
        time.sleep(0.1)
    raise AssertionError(f"no position within {timeout} s: {snaps[-1]}")


def test_sitl_arducopter_position_only_after_fix_and_origin():
    from tests.sitl import HOME as SITL_HOME
    from tests.sitl import sitl

    with sitl("ardupilot", 1, speedup=5) as (ap,):
        with Connection(ap.url) as conn:
            v = conn.wait_vehicle(ap.sysid, timeout=30)
            snaps = _trace_until_ready(v, 90.0)
            notes = [t.position_note for t in snaps]
            assert notes[0] == NO_FIX  # the start was seen, not skipped
            assert all(t.lat is None for t in snaps[:-1])
            t = snaps[-1]
            assert t.gps_fix >= 3 and t.home is not None
            frame = LocalFrame(*SITL_HOME[:2])
            x, y = frame.to_local(t.lat, t.lon)
            assert math.hypot(float(x), float(y)) < 0.05
            hx, hy = frame.to_local(*t.home[:2])
            assert math.hypot(float(hx), float(hy)) < 0.05


def test_sitl_arducopter_status_and_run_before_the_fix(capsys, tmp_path):
    from tests.sitl import sitl

    tasks = tmp_path / "t.csv"
    _tasks_csv(tasks, [(1, 0.3, 0.2)])
    # Speedup 1: the GPS is detected about 10 s after connect, the origin at 20 s.
    with sitl("ardupilot", 1, speedup=1) as (ap,):
        code, out, _ = _run(capsys, "status", "--connect", ap.url, "--json", "--timeout", "20")
        assert code == 0
        (row,) = json.loads(out)["vehicles"]
        assert row["lat"] is None and row["position_note"] == NO_FIX
        code, out, err = _run(
            capsys, "run", "--connect", ap.url, "--tasks", tasks, "--fix-timeout", "2",
            "--quiet",
        )  # fmt: skip
    assert code == 2
    assert "waiting for GPS fix: vehicle 1 (no GPS fix yet)" in err
    assert (
        err.strip()
        .splitlines()[-1]
        .startswith(
            "mrta run: error: no GPS fix and EKF origin within 2 s: vehicle 1 (no GPS fix yet"
        )
    )


def test_sitl_px4_position_ready_near_home():
    from tests.sitl import HOME as SITL_HOME
    from tests.sitl import sitl

    with sitl("px4", 1) as (px4,):
        with Connection(px4.url) as conn:
            v = conn.wait_vehicle(px4.sysid, timeout=30)
            snaps = _trace_until_ready(v, 60.0)
            assert all(t.lat is None for t in snaps[:-1])
            t = snaps[-1]
            frame = LocalFrame(*SITL_HOME[:2])
            x, y = frame.to_local(t.lat, t.lon)
            assert t.gps_fix >= 3 and math.hypot(float(x), float(y)) < 0.05
