"""The start item of a lead-point mission, when the old mission's release report is lost.

End to end over MAVLink on a stub vehicle (UDP loopback). What the vehicle did
is read from the stub itself (every kit it released, and where).
"""

from __future__ import annotations

import math
import threading

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live

DEPOT = (47.3977, 8.5456)
LATENCY_MS = 600.0


@pytest.mark.parametrize("current_lost", [False, True], ids=["current-streamed", "current-lost"])
def test_a_lost_release_report_does_not_start_the_next_mission_back_at_a(tmp_path, current_lost):
    # Once the vehicle is on its way to A, the link turns slow (600 ms each way)
    # and loses every MISSION_ITEM_REACHED and STATUSTEXT, as a lossy link may
    # lose the one report of A's release. The agent sees the vehicle 600 ms late,
    # so its lead point (0.4 s before A at this speedup, wide enough for a loaded
    # machine to see; with 0.05 min it was missed on loaded CI runs) comes when
    # the vehicle is already over A, and the divert arrives 600 ms later still:
    # the old mission has released A and flies on. Chosen from the reports it
    # has, the start item would be A's waypoint, and the vehicle would fly back
    # and drop a second kit there. A fresh MISSION_CURRENT read after the divert
    # shows the old mission past A's release: the new one starts at B. (The
    # latency ends once the divert is there, to keep the test short.) With
    # `current_lost` every MISSION_CURRENT is lost too until the divert, so
    # the agent never saw the old mission at or before A's release: the fresh
    # report alone must count (it once did not, and a second kit dropped at A).
    frame = LocalFrame(*DEPOT)
    a, b = (1.5, 0.0), (1.5, 1.5)
    lines = ["id,lat,lon,deadline_min"]
    for tid, (x, y) in ((1, a), (2, b)):
        lat, lon = frame.to_wgs84(x, y)
        lines.append(f"{tid},{float(lat):.7f},{float(lon):.7f},200")
    path = tmp_path / "two.csv"
    path.write_text("\n".join(lines) + "\n")
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    config = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)
    lost = frozenset(
        {mavlink.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, mavlink.MAVLINK_MSG_ID_STATUSTEXT}
    )
    current = {mavlink.MAVLINK_MSG_ID_MISSION_CURRENT} if current_lost else set()
    with Swarm(1, speedup=30, home=DEPOT, config=config, seed=3) as swarm:
        swarm.set_link(drop_out=frozenset(current))

        def lossy_once_airborne():
            if swarm.wait_until(lambda s: s.states()[0].alt_m > 5.0, timeout=60):
                mode = swarm.states()[0].mode  # the mission's
                swarm.set_link(latency_ms=LATENCY_MS, drop_out=lost | current)
                # Fast again once the divert is there, so the rest takes seconds.
                if swarm.wait_until(lambda s: s.states()[0].mode != mode, timeout=60):
                    swarm.set_link(latency_ms=0.0, drop_out=lost)

        lossy = threading.Thread(target=lossy_once_airborne, daemon=True)
        lossy.start()
        with Connection([url for _, url in swarm.endpoints], lost_timeout=5.0) as conn:
            vehicles = conn.wait_vehicles(1, timeout=10)
            r = run_live(vehicles, sc, LiveOptions(speedup=30, timeout_s=120, lead_min=0.2))
        lossy.join(timeout=1)
        st = swarm.states()[0]
    lv = r.live
    events = " | ".join(lv["vehicles"][0]["events"])
    assert lv["lead_decisions"] == 1, events
    spots = [(rel.seq, *map(float, frame.to_local(rel.lat, rel.lon))) for rel in st.releases]
    over_a = [s for s in spots if math.dist(s[1:], a) < 0.02]
    over_b = [s for s in spots if math.dist(s[1:], b) < 0.02]
    assert len(over_a) == 1 and len(over_b) == 1 and len(spots) == 2, (spots, events)
    # The old mission released A (seq 2 of [takeoff, A, release, depot, land]),
    # the new one B (seq 3 of [A, release, B, release, depot, land]).
    assert over_a[0][0] == 2 and over_b[0][0] == 3
    assert lv["lead_races"] == 1 and lv["double_releases"] == 0
    assert "released during the upload of the next mission; started at the next task" in events
    assert r.result.tasks_done == 2 and lv["ended"] == "complete", events


class _LandedVehicle:
    """Telemetry a moment old says airborne; the vehicle has landed and refuses
    the divert as PX4 does ("Reposition denied: disarmed")."""

    sysid = 1

    def __init__(self, armed: bool) -> None:
        from types import SimpleNamespace

        self.telemetry = SimpleNamespace(
            airborne=True,
            armed=armed,
            last_statustext="Reposition denied: disarmed" if not armed else None,
            lat=47.3977,
            lon=8.5456,
            relative_alt_m=20.0,
        )
        self.tracker = SimpleNamespace(current_reports=0)
        self.calls: list = []

    def check_mission(self, items) -> None:
        pass  # the mission is sane; what is tested is the refused divert

    def reposition(self, *a):
        from uav_bridge.vehicle import CommandError

        self.calls.append("reposition")
        raise CommandError("vehicle 1: MAV_CMD_DO_REPOSITION refused: MAV_RESULT_DENIED", 2)

    def upload_mission(self, mission, **kw):
        from uav_bridge.vehicle import UploadReport

        self.calls.append("upload")
        return UploadReport(len(mission), 0, 0.0, True)

    def start_mission(self, *, first=0, arm=True, **kw):
        self.calls.append(("start", first, arm))

    def wait_mission_current(self, seq, timeout, since=None):
        return True


def test_a_divert_refused_on_the_ground_takes_the_ground_path():
    from uav_bridge.mission_items import build_mission
    from uav_bridge.takeover import LandedMeanwhile, take_over
    from uav_bridge.vehicle import CommandError

    mission = build_mission([(47.40, 8.55)], autopilot="px4", depot=DEPOT, on_ground=True)
    landed = _LandedVehicle(armed=False)
    report = take_over(landed, mission, start_seq=0)
    assert landed.calls == ["reposition", "upload", ("start", 0, True)]  # armed, started
    assert report.old_stopped == report.acked  # nothing ran: it was on the ground
    # A mission built for the air (no take-off) is not flown from the ground:
    # PX4 would arm in AUTO.MISSION and fly it from its first item at once.
    airborne = build_mission([(47.40, 8.55)], autopilot="px4", depot=DEPOT, on_ground=False)
    landed = _LandedVehicle(armed=False)
    with pytest.raises(LandedMeanwhile, match="landed before the divert"):
        take_over(landed, airborne, start_seq=0)
    assert landed.calls == ["reposition"]  # nothing uploaded
    # Still armed (in the air): the refusal is the vehicle's answer, not stale telemetry.
    flying = _LandedVehicle(armed=True)
    flying.telemetry.last_statustext = None
    try:
        take_over(flying, mission, start_seq=0)
    except CommandError:
        pass
    else:
        raise AssertionError("a divert refused in flight must not be ignored")
    assert flying.calls == ["reposition"]


def test_a_caller_that_knows_the_vehicle_flies_gets_the_divert_whatever_the_telemetry():
    # At speedup 200 on a lossy link the 1 Hz heartbeat and landed state can lag a
    # whole sortie: the agent, which has just had a kit released, knows better.
    from uav_bridge.mission_items import build_mission
    from uav_bridge.takeover import take_over

    class Diverts(_LandedVehicle):
        def reposition(self, *a):
            self.calls.append("reposition")

    stale = Diverts(armed=False)  # the last heartbeat: disarmed, on the ground
    stale.telemetry.airborne = False
    mission = build_mission([(47.40, 8.55)], autopilot="px4", depot=DEPOT, on_ground=False)
    take_over(stale, mission, start_seq=0, in_flight=True)
    assert stale.calls[:2] == ["reposition", "upload"]
    assert stale.calls[-1] == ("start", 0, False)  # started in flight: no arming
    ground = Diverts(armed=False)
    ground.telemetry.airborne = False
    take_over(ground, mission, start_seq=0)
    assert ground.calls[0] == "upload"  # without the hint: the ground path


def test_a_divert_refused_with_stale_telemetry_waits_for_a_fresh_heartbeat():
    # The last heartbeat (a sortie old at speedup 200) says armed and in the air,
    # and the "Reposition denied: disarmed" text was lost: the next heartbeat says
    # disarmed, so the vehicle takes the ground path instead of being retired.
    from uav_bridge.mission_items import build_mission
    from uav_bridge.takeover import take_over

    stale = _LandedVehicle(armed=True)
    stale.telemetry.last_statustext = None
    stale.telemetry.last_heartbeat = 1.0

    def heartbeat_disarmed():
        stale.telemetry.armed = False
        stale.telemetry.last_heartbeat = 2.0

    timer = threading.Timer(0.3, heartbeat_disarmed)
    timer.start()
    mission = build_mission([(47.40, 8.55)], autopilot="px4", depot=DEPOT, on_ground=True)
    report = take_over(stale, mission, start_seq=0)
    timer.join()
    assert stale.calls == ["reposition", "upload", ("start", 0, True)]
    assert report.old_stopped == report.acked
