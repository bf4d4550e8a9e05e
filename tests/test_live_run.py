"""`mrta run` against stub vehicles: a watched task folder, stop -> home, bad input."""

from __future__ import annotations

import json
import threading
import time

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from uav_bridge.cli import main
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, TaskFeed, run_live

DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)


def _csv(path, rows) -> None:
    frame = LocalFrame(*DEPOT)
    lines = ["id,lat,lon,deadline_min"]
    for tid, x, y, deadline in rows:
        lat, lon = frame.to_wgs84(x, y)
        lines.append(f"{tid},{float(lat):.7f},{float(lon):.7f},{deadline}")
    path.write_text("\n".join(lines) + "\n")


def test_run_flies_tasks_added_to_a_watched_folder(tmp_path, capsys):
    folder = tmp_path / "tasks"
    folder.mkdir()
    _csv(folder / "a.csv", [(1, 2.0, 1.0, 90), (2, -1.5, 2.0, 90)])
    with Swarm(2, speedup=300, home=DEPOT, config=FAST) as swarm:
        argv = ["run", "--tasks", str(folder), "--depot", f"{DEPOT[0]},{DEPOT[1]}"]
        for _, url in swarm.endpoints:
            argv += ["--connect", url]
        argv += ["--speedup", "300", "--horizon", "90", "--json", "--quiet", "--timeout", "60"]
        out: dict = {}
        runner = threading.Thread(target=lambda: out.setdefault("code", main(argv)))
        runner.start()
        time.sleep(3.0)  # ~15 mission minutes in: a new file of victims appears
        _csv(folder / "b.csv", [(7, 1.0, -2.0, 89), (8, 3.0, 3.0, 89)])
        runner.join(90)
        assert not runner.is_alive()
    d = json.loads(capsys.readouterr().out)
    assert out["code"] == 0
    assert d["live"]["ended"] == "horizon" and d["tasks_total"] == 4
    done = {s["task"] for route in d["routes"] for s in route if s["delivered"]}
    assert done == {1, 2, 7, 8}
    assert any("new task(s) from b.csv" in n for n in d["live"]["notes"])


def test_task_feed_notes_the_new_tasks_of_each_file(tmp_path):
    folder = tmp_path / "tasks"
    folder.mkdir()
    _csv(folder / "a.csv", [(1, 2.0, 1.0, 90)])
    feed = TaskFeed(load_scenario(tasks_file=folder / "a.csv", depot_latlon=DEPOT), folder)
    assert [n.id for n in feed.notices] == [1] and feed.notes == []
    _csv(folder / "b.csv", [(7, 1.0, -2.0, 89), (8, 3.0, 3.0, 89)])
    _csv(folder / "c.csv", [(9, -1.0, 2.0, 89), (1, 2.0, 1.0, 90)])  # 1 is known already
    new = feed.poll(12.0)
    assert sorted(n.id for n in new) == [7, 8, 9]
    assert all(n.release_min == 12.0 for n in new)
    assert feed.notes == [
        "2 new task(s) from b.csv at 12.0 min",
        "1 new task(s) from c.csv at 12.0 min",
    ]
    assert feed.poll(13.0) == []  # unchanged files are not read again


def test_stop_sends_airborne_vehicles_home(tmp_path):
    path = tmp_path / "far.csv"
    _csv(path, [(1, 8.0, 8.0, 300), (2, -8.0, 8.0, 300)])
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    stop = threading.Event()
    with Swarm(2, speedup=100, home=DEPOT, config=FAST) as swarm:
        with Connection([url for _, url in swarm.endpoints]) as conn:
            vehicles = conn.wait_vehicles(2, timeout=10)
            threading.Timer(3.0, stop.set).start()
            r = run_live(vehicles, sc, LiveOptions(speedup=100, timeout_s=60), stop_event=stop)
            assert r.live["ended"] == "stopped"
            assert any(not st.landed for st in swarm.states())  # stopped in flight
            assert swarm.wait_until(lambda s: all(st.landed for st in s.states()), timeout=30)
            states = swarm.states()
    assert all(abs(st.lat - DEPOT[0]) < 1e-3 and abs(st.lon - DEPOT[1]) < 1e-3 for st in states)
    assert r.result.tasks_done == 0 and r.result.tasks_open == 2  # cut short: still open
    # ... when stopped, not "at the horizon" (which is 300 minutes away)
    stopped = r.result.stopped_min
    assert stopped == r.live["mission_min"] and r.to_dict()["stopped_min"] == stopped
    line = next(x for x in r.summary().splitlines() if "tasks open" in x)
    assert f"(open when stopped at {stopped:.1f} min)" in line and "horizon" not in line


def test_run_refuses_a_bad_task_file_before_touching_vehicles(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("id,lat,lon,deadline_min\n1,95.0,8.5,10\n")
    code = main(
        ["run", "--connect", "udpin:127.0.0.1:0", "--tasks", str(bad), "--depot", "47.4,8.5"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "bad.csv: line 2, field lat" in err[0] and err[0].startswith("mrta run: error:")
