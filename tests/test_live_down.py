"""A vehicle that comes down away from the depot (its battery failsafe lands it where
it is) leaves the mission: its task is handed back, the summary says so, and the run
ends instead of waiting for it for ever."""

from __future__ import annotations

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import BatteryPack, Swarm, VehicleConfig
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live

DEPOT = (47.3977, 8.5456)


def test_a_vehicle_down_in_the_field_leaves_the_mission_and_the_run_ends(tmp_path):
    # The planner believes the paper's 140 km; the stub's battery flies 1.5 km. The
    # victim is 3 km out: the vehicle comes down on the way, and the run ends with
    # the victim not served, the vehicle listed as out of the mission.
    frame = LocalFrame(*DEPOT)
    lat, lon = frame.to_wgs84(3.0, 0.0)
    path = tmp_path / "one.csv"
    path.write_text(f"id,lat,lon,deadline_min\n1,{float(lat):.7f},{float(lon):.7f},200\n")
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    speed_ms = sc.fleet.speed * 1000 / 60
    pack = BatteryPack(full_range_m=1500.0, hover_endurance_s=1500.0 / speed_ms)
    config = VehicleConfig(
        turnaround_s=0.0, position_delay_s=0.5, battery=pack, cruise_speed_ms=speed_ms
    )
    with Swarm(1, speedup=30, home=DEPOT, config=config, seed=1) as swarm:
        with Connection([url for _, url in swarm.endpoints], lost_timeout=5.0) as conn:
            vehicles = conn.wait_vehicles(1, timeout=10)
            r = run_live(vehicles, sc, LiveOptions(speedup=30, timeout_s=90))
        st = swarm.states()[0]
    lv = r.live
    events = " | ".join(lv["vehicles"][0]["events"])
    assert st.failsafe and st.landed and not st.releases  # the stub really came down
    assert lv["ended"] == "no vehicles", events  # not "timeout": nobody waited for it
    assert r.result.tasks_done == 0
    assert len(lv["down"]) == 1 and "landed away from the depot" in lv["down"][0], lv["down"]
    assert "task(s) [1] handed back; out of the mission" in events
    assert "out of the mission: vehicle 1: landed away from the depot" in r.summary()
