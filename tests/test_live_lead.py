"""Lead-time decisions end to end over MAVLink on stub vehicles (UDP loopback).

What the vehicles did is read from the stubs themselves (every kit released,
with the mission item that released it), independently of the agents' books.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

import sim_stub
from mission.generator import generate
from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from mission.simulator import simulate
from sim_stub import Swarm, VehicleConfig
from uav_bridge.connection import Connection
from uav_bridge.demo import DemoOptions, run_demo
from uav_bridge.live import LiveOptions, run_live

DEPOT = (47.3977, 8.5456)


class _RecordingSwarm(Swarm):
    last: Swarm | None = None

    def __enter__(self):
        _RecordingSwarm.last = self
        return super().__enter__()


def _released_tasks(states, frame, task_xy: np.ndarray) -> list[int]:
    """The task (row of task_xy) under each kit the stubs released."""
    out = []
    for st in states:
        for rel in st.releases:
            x, y = frame.to_local(rel.lat, rel.lon)
            d = np.hypot(task_xy[:, 0] - float(x), task_xy[:, 1] - float(y))
            k = int(np.argmin(d))
            assert d[k] < 0.05, f"vehicle {st.sysid} released {d[k]:.2f} km from any task"
            out.append(k)
    return out


def test_demo_with_lead_time_flies_on_over_victims_and_matches_simulate(monkeypatch):
    lead = 2.0  # > 1.67 mission minutes between position reports at speedup 500
    monkeypatch.setattr(sim_stub, "Swarm", _RecordingSwarm)
    r = run_demo(
        DemoOptions(
            vehicles=3, tasks=20, seed=0, speedup=500, timeout_s=120, lead_min=lead, stubs="thread"
        )
    )
    states = _RecordingSwarm.last.states()
    d = r.to_dict()
    lv = d["live"]
    assert lv["ended"] == "complete" and lv["errors"] == [] and d["tasks_open"] == 0
    sim = simulate(generate(20, 0), "dec", robots=3, lead_time=lead)
    assert abs(d["completion_rate"] - sim.completion_rate) <= 0.05
    assert d["conflicts"] == 0 and sim.conflicts == 0
    # No task delivered twice, by the agents' books and by the kits the stubs dropped.
    delivered = [s["task"] for route in d["routes"] for s in route if s["delivered"]]
    assert len(delivered) == len(set(delivered)) == d["tasks_done"]
    released = _released_tasks(states, generate(20, 0).frame, r.task_xy)
    assert len(released) == len(set(released)) == d["tasks_done"]
    assert lv["double_releases"] == 0
    # Decisions at the lead point, and the vehicle flew on: a kit released by the
    # second release item of a PX4 mission [A, release, B, release, depot, land]
    # (seq 3) means B was on board when A was released, with no upload between.
    assert lv["lead_decisions"] >= 1
    assert lv["release_to_next_start_s"]["on_board"] >= 1
    assert any(rel.seq == 3 for st in states for rel in st.releases)
    # Per vehicle, each lead decision is an upload its stub completed, after the
    # first mission from the ground (the stub's count, not the agent's).
    per_vehicle = {v["vehicle"]: v["lead_decisions"] for v in lv["vehicles"]}
    assert sorted(per_vehicle) == [st.sysid for st in states] == [1, 2, 3]
    for st in states:
        if per_vehicle[st.sysid]:
            assert st.uploads_completed >= per_vehicle[st.sysid] + 1


def test_release_during_the_upload_of_the_next_mission_is_delivered_once(tmp_path):
    # The link turns slow (60 ms each way) once the vehicle is on its way to A,
    # after a fast first upload: the agent's lead point, moved earlier only by
    # that fast upload, comes 0.5 mission min (0.5 s at speedup 60) before A, and
    # the [A, B] upload now takes about a second, so A is reached while the new
    # mission goes up. The vehicle was diverted towards A first (no item of
    # either mission runs during the upload): A is released once, by whichever
    # mission got there (the old one only if it did before the divert), B once.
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
    with Swarm(1, speedup=60, home=DEPOT, config=config) as swarm:

        def slow_link_once_airborne():
            if swarm.wait_until(lambda s: not s.states()[0].landed, timeout=60):
                swarm.set_link(latency_ms=60)

        slow = threading.Thread(target=slow_link_once_airborne, daemon=True)
        slow.start()
        with Connection([url for _, url in swarm.endpoints], lost_timeout=5.0) as conn:
            vehicles = conn.wait_vehicles(1, timeout=10)
            r = run_live(vehicles, sc, LiveOptions(speedup=60, timeout_s=90, lead_min=0.5))
        slow.join(timeout=1)
        st = swarm.states()[0]
    lv = r.live
    assert lv["ended"] == "complete" and r.result.tasks_done == 2
    assert lv["lead_decisions"] == 1 and lv["lead_races"] in (0, 1)
    assert lv["double_releases"] == 0
    events = " | ".join(lv["vehicles"][0]["events"])
    if lv["lead_races"]:
        assert "released during the upload of the next mission; started at the next task" in events
    # The stub: one kit over A (the old mission's release, seq 2 of [takeoff, A,
    # release, depot, land], or the new one's, seq 1 of [A, release, B, release,
    # depot, land]) and one over B (seq 3 of the new mission).
    spots = [(rel.seq, *map(float, frame.to_local(rel.lat, rel.lon))) for rel in st.releases]
    assert len(spots) == 2
    assert spots[0][0] == (2 if lv["lead_races"] else 1) and math.dist(spots[0][1:], a) < 0.02
    assert spots[1][0] == 3 and math.dist(spots[1][1:], b) < 0.02
    # A is booked when its release was reported (not at the lead point, nor when
    # the upload ended): the stub's time between the two kits is the books'.
    done = dict(zip(sc.tasks.ids.tolist(), r.result.done_time.tolist(), strict=True))
    stub_gap_min = (st.releases[1].sim_time_s - st.releases[0].sim_time_s) / 60.0
    assert done[2] - done[1] == pytest.approx(stub_gap_min, abs=0.3)
