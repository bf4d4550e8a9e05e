"""`mrta run` killed with SIGKILL mid-flight, then `mrta run --resume`: every victim served once.

The stub vehicles live in this test's process and fly on while no ground
station listens; their own records of kits released (where, when) are the
judge, not the bridge's books.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from mission.geodesy import LocalFrame
from sim_stub import Swarm, VehicleConfig
from tests.sitl_observer import metres
from uav_bridge.journal import Journal, JournalError, read_journal

DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)
SPEEDUP = 100
VICTIMS = [(1, 2.0, 1.0), (2, -1.5, 2.0), (3, 1.0, -2.0), (4, 3.0, 3.0), (5, -2.5, -1.0),
           (6, 0.5, 3.5), (7, -3.0, 2.5), (8, 2.5, -2.5)]  # fmt: skip


def _victims_csv(path, scale: float = 1.0) -> dict[int, tuple[float, float]]:
    frame = LocalFrame(*DEPOT)
    lines, where = ["id,lat,lon,deadline_min"], {}
    for tid, x, y in VICTIMS:
        lat, lon = (float(v) for v in frame.to_wgs84(scale * x, scale * y))
        where[tid] = (lat, lon)
        lines.append(f"{tid},{lat:.7f},{lon:.7f},200")
    path.write_text("\n".join(lines) + "\n")
    return where


def _mrta(*argv: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    return subprocess.Popen(
        [sys.executable, "-m", "uav_bridge.cli", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _kill_when(proc, path, ready, timeout=60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            if path.exists() and ready(read_journal(path)):
                break
        except JournalError:
            pass  # the run is creating it this instant
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)


def _fly_killed_and_resumed(
    tmp_path, ready, latency_ms=0.0, scale=1.0, damage=None, silence=None, **faults
):
    """`silence` (vehicle, wall s): that vehicle's link goes silent once the run has
    flown a mission with it, and comes back that long after the resumed run starts."""
    tasks = tmp_path / "victims.csv"
    where = _victims_csv(tasks, scale)
    journal = tmp_path / "run.journal"
    with Swarm(
        3, speedup=SPEEDUP, home=DEPOT, config=FAST, latency_ms=latency_ms, **faults
    ) as swarm:
        links = [a for _, url in swarm.endpoints for a in ("--connect", url)]
        common = [*links, "--quiet", "--timeout", "90", "--payload", "2"]
        first = _mrta("run", *common, "--tasks", str(tasks), "--speedup", str(SPEEDUP),
                      "--depot", f"{DEPOT[0]},{DEPOT[1]}", "--journal", str(journal))  # fmt: skip
        if silence is not None:
            lost, back_s = silence
            flying = ready

            def ready(c) -> bool:  # silent once the run is up and flying it, not before
                ups = c.of_kind("mission_uploaded")
                up = any(e.vehicle == lost and e.data.get("ok") for e in ups)
                if up and not swarm.states()[lost - 1].silent:
                    swarm.vehicle(lost).go_silent()
                return flying(c)

        _kill_when(first, journal, ready)
        if damage is not None:
            damage(journal)
        before = read_journal(journal)
        second = _mrta("run", *common, "--resume", str(journal), "--json")
        if silence is not None:
            back = threading.Timer(back_s, swarm.vehicle(lost).resume)
            back.daemon = True
            back.start()
        out, err = second.communicate(timeout=150)
        assert second.returncode == 0, err[-3000:]
        releases = [(s.sysid, r) for s in swarm.states() for r in s.releases]
    return json.loads(out), err, before, read_journal(journal), releases, where


def _served_once(releases, where) -> dict[int, int]:
    """Victim -> the stub vehicle that released its kit; each victim exactly once."""
    served: dict[int, list[int]] = {}
    for sysid, r in releases:
        near = [t for t, ll in where.items() if metres(*ll, r.lat, r.lon) <= 30.0]
        assert len(near) == 1, (sysid, r)  # a kit released anywhere else is a fault
        served.setdefault(near[0], []).append(sysid)
    assert {t: len(v) for t, v in served.items()} == {t: 1 for t in where}, served
    return {t: v[0] for t, v in served.items()}


@pytest.mark.slow
def test_killed_after_a_delivery_then_resumed_serves_every_victim_once(tmp_path):
    out, err, before, after, releases, where = _fly_killed_and_resumed(
        tmp_path, lambda c: any(c.of_kind("delivered"))
    )
    by = _served_once(releases, where)
    assert out["live"]["ended"] == "complete"
    assert out["tasks_done"] == len(where) == out["tasks_total"]
    # The summary's deliveries are those the stubs made, by the same vehicles.
    done = {s["task"]: row["vehicle"] for route, row in zip(out["routes"], out["live"]["vehicles"],
            strict=True) for s in route if s["delivered"]}  # fmt: skip
    booked = {e.task: e.vehicle for e in after.of_kind("delivered")}
    assert booked == by
    assert set(done) <= set(booked)
    # Nothing from before the crash was lost from the journal, and it goes on after it.
    assert [e.seq for e in after.events[: len(before.events)]] == [e.seq for e in before.events]
    assert any(after.of_kind("run_resumed")) and any(after.of_kind("run_ended"))
    notes = out["live"]["notes"]
    assert any(n.startswith("resumed from run.journal") for n in notes), err
    # What the vehicles did meanwhile was reconciled with what the journal promised.
    assert any("flight adopted" in n or "while no ground station listened" in n for n in notes)


@pytest.mark.slow
def test_killed_during_an_upload_keeps_the_task_with_its_vehicle(tmp_path):
    def uploading(c) -> bool:
        # In flight (a delivery made), a mission journalled as going up and not answered yet.
        kinds = [e.kind for e in c.events if e.kind.startswith("mission_") or e.kind == "delivered"]
        return "delivered" in kinds and kinds[-1] == "mission_uploading"

    # 150 ms each way: an upload takes seconds, long enough to be caught in the middle.
    out, _, _, after, releases, where = _fly_killed_and_resumed(tmp_path, uploading, 150.0)
    by = _served_once(releases, where)
    assert out["live"]["ended"] == "complete" and out["tasks_done"] == len(where)
    assert {e.task: e.vehicle for e in after.of_kind("delivered")} == by


def test_resume_refuses_a_finished_or_foreign_journal_with_one_line(tmp_path):
    done = tmp_path / "done.journal"
    with Journal(done) as j:
        j.record("run_started", speedup=1.0, depot=[1.0, 2.0], horizon_min=60.0)
        j.record("run_ended", ended="complete", summary={})
    for path, says in ((done, "the run ended (complete)"), (tmp_path / "x.journal", "no such")):
        p = _mrta("run", "--connect", "udpin:127.0.0.1:1", "--resume", str(path))
        _, err = p.communicate(timeout=30)
        assert p.returncode == 2 and says in err and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1


def _journal_one_flight(path, mission, ll, km, *, with_items: bool = False) -> None:
    """The journal of a run that died once vehicle 1's mission to task 5 was up and
    started (`with_items`: the items too, as journals have since they were kept)."""
    (lat, lon), (x, y) = ll, km
    items = {"mission": [list(dataclasses.astuple(it)) for it in mission.items]}
    with Journal(path) as j:
        j.record("run_started", mission_min=0.0, speedup=50.0, depot=list(DEPOT),
                 depot_km=[0.0, 0.0], horizon_min=200.0, method="dec", lead_min=0.0,
                 fleet={"speed_km_min": 0.67, "range_km": 30.0, "capacity": 2},
                 vehicles=[1], params={"epsilon": 0.0, "alpha": 200.0})  # fmt: skip
        j.record("task_accepted", mission_min=0.0, task=5, lat=lat, lon=lon, x_km=x,
                 y_km=y, deadline_min=200.0, release_min=0.0)  # fmt: skip
        j.record("claim", mission_min=0.0, vehicle=1, task=5, stamp=1, slot="claim")
        j.record("mission_uploading", mission_min=0.0, vehicle=1, task=5, next_task=None,
                 items=len(mission.items),
                 releases={str(s): t for s, t in mission.release_seq.items()},
                 **(items if with_items else {}))  # fmt: skip
        j.record("mission_uploaded", mission_min=0.0, vehicle=1, task=5, ok=True)


@pytest.mark.parametrize(
    "autopilot, km, landed, says",
    [
        # 6 km out: still on its way when the resumed run is up: the flight is kept.
        ("px4", (4.8, 3.6), False, "vehicle 1: flies on to task 5 (flight adopted)"),
        # 0.5 km out: released (between its release and a confirmation nobody heard).
        ("px4", (0.3, 0.4), False, "vehicle 1: past the release of task 5 (item 2) while no "
         "ground station listened: delivered"),
        # Landed and disarmed: ArduCopter's index is back at item 1 (seen on SITL). Read
        # as progress, the release looked ahead: adopted, flown again, a second kit.
        ("ardupilot", (0.3, 0.4), True, "vehicle 1: landed at the end of its mission "
         "(MISSION_CURRENT 1 after the disarm): every release of it made"),
    ],
)  # fmt: skip
def test_a_flight_the_journal_promised_is_adopted_or_counted_never_flown_again(
    tmp_path, autopilot, km, landed, says
):
    from uav_bridge.connection import Connection
    from uav_bridge.mission_items import build_mission

    frame = LocalFrame(*DEPOT)
    x, y = km
    lat, lon = (float(v) for v in frame.to_wgs84(x, y))
    path = tmp_path / "run.journal"
    with Swarm(1, autopilot=autopilot, speedup=50, home=DEPOT, config=FAST) as swarm:
        url = swarm.endpoints[0][1]
        mission = build_mission([(lat, lon)], autopilot=autopilot, depot=DEPOT, task_ids=[5])
        with Connection([url]) as conn:  # the run that died: its mission went up and started
            v = conn.wait_vehicles(1, timeout=10)[0]
            v.upload_mission(list(mission.items))
            v.start_mission()
            if landed:  # flown to its landing while nobody listened, and disarmed
                assert swarm.wait_until(lambda s: s.states()[0].releases, 60)
                assert swarm.wait_until(lambda s: not s.states()[0].armed, 60)
                deadline = time.monotonic() + 10
                while v.telemetry.armed or v.telemetry.mission_current != 1:
                    assert time.monotonic() < deadline, v.telemetry
                    time.sleep(0.05)
                assert v.telemetry.mode == "AUTO"
        _journal_one_flight(path, mission, (lat, lon), (x, y), with_items=autopilot != "px4")
        proc = _mrta("run", "--connect", url, "--resume", str(path), "--json", "--quiet",
                     "--timeout", "90")  # fmt: skip
        out, err = proc.communicate(timeout=120)
        releases = [r for s in swarm.states() for r in s.releases]
    assert proc.returncode == 0, err[-3000:]
    d = json.loads(out)
    assert says in d["live"]["notes"], d["live"]["notes"]
    assert d["tasks_done"] == 1 and d["live"]["ended"] == "complete"
    (r,) = releases  # one kit, at the victim
    assert metres(lat, lon, r.lat, r.lon) <= 30.0
    c = read_journal(path)
    resumed = next(c.of_kind("run_resumed")).seq
    again = [e for e in c.of_kind("mission_uploading") if e.seq > resumed and e.task == 5]
    assert again == []  # the flight on board was kept, not replaced by a new upload


def test_a_damaged_journal_is_resumed_from_its_last_good_event_and_serves_no_victim_twice(
    tmp_path,
):
    import sqlite3

    kept: dict = {}

    def damage(path) -> None:
        # The tail lost (as a torn write would) and the new last event unreadable.
        db = sqlite3.connect(path)
        last = db.execute("SELECT max(seq) FROM events").fetchone()[0]
        db.execute("DELETE FROM events WHERE seq > ?", (last - 3,))
        db.execute("UPDATE events SET data = '{torn' WHERE seq = ?", (last - 3,))
        db.commit()
        db.close()
        c = read_journal(path)
        assert c.damage and f"last good event {last - 4}" in c.damage
        kept["delivered"] = {e.task: e.vehicle for e in c.of_kind("delivered")}

    out, err, _, after, releases, where = _fly_killed_and_resumed(
        tmp_path, lambda c: len(list(c.of_kind("delivered"))) >= 2, damage=damage
    )
    assert any(after.of_kind("run_ended"))  # what the resumed run wrote reads back
    assert "last good event" in err  # said, and the run went on
    assert out["live"]["ended"] == "complete"
    served: dict[int, list[int]] = {}
    for sysid, r in releases:
        for t, ll in where.items():
            if metres(*ll, r.lat, r.lon) <= 30.0:
                served.setdefault(t, []).append(sysid)
    assert kept["delivered"]
    for task, vehicle in kept["delivered"].items():  # a delivery the journal kept: one kit
        assert served[task] == [vehicle], (task, served)
    assert set(served) == set(where)  # and every victim got one


@pytest.mark.slow
def test_killed_while_a_vehicle_is_lost_then_resumed_when_it_is_back(tmp_path):
    # Vehicle 2 goes silent once it flies a mission and is heard again 3 s after the
    # resumed run starts; the run dies while it is lost, the resumed one waits for it.
    # (Silent at 400 simulated s after the stubs started, it was silent before a
    # loaded machine's run was up, and the run flew without it.)
    out, _, before, after, releases, where = _fly_killed_and_resumed(
        tmp_path, lambda c: any(c.of_kind("vehicle_lost")), silence=(2, 3.0)
    )
    assert [e.vehicle for e in before.of_kind("vehicle_lost")] == [2]
    by = _served_once(releases, where)
    assert out["live"]["ended"] == "complete" and out["tasks_done"] == len(where)
    assert {e.task: e.vehicle for e in after.of_kind("delivered")} == by
