"""A kit that falls after its victim's deadline: not done, and said so."""

from __future__ import annotations

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live

DEPOT = (47.3977, 8.5456)
# Half the speed the agents plan with (40 km/h): a victim 4 km out with 8 min
# left looks reachable at 6 min, and the vehicle gets there after about 13.
SLOW = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5, cruise_speed_ms=20.0 / 3.6)


def test_a_release_after_the_deadline_is_not_done_and_is_listed(tmp_path):
    lat, lon = LocalFrame(*DEPOT).to_wgs84(4.0, 0.0)
    path = tmp_path / "late.csv"
    path.write_text(f"id,lat,lon,deadline_min\n5,{float(lat):.7f},{float(lon):.7f},8\n")
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    with Swarm(1, speedup=200, home=DEPOT, config=SLOW) as swarm:
        with Connection([url for _, url in swarm.endpoints]) as conn:
            vehicles = conn.wait_vehicles(1, timeout=10)
            r = run_live(vehicles, sc, LiveOptions(speedup=200, timeout_s=60))
        kits = len(swarm.vehicle(1).state().releases)
    d = r.to_dict()
    assert kits == 1  # the kit fell, over the victim
    assert d["tasks_done"] == 0 and d["tasks_expired"] == 1
    assert d["live"]["late_releases"] == [5]
    assert "kits released after the task's deadline (not counted as done): 1 (tasks 5)" in (
        r.summary()
    )
