"""The silent-vehicle policy (uav_bridge.silent) on stub vehicles over loopback.

A stub whose link goes silent keeps flying its mission and releases its kit, as
PX4 and ArduPilot do without a ground link. Its task must not be flown by a
peer while it is expected there (plus the margin); once it is back its kit is
booked once; a task re-served after the hold ran out is reported as a
duplicate, with the vehicle that released the second kit and where.
"""

from __future__ import annotations

import io
import math
import re
import threading

import pytest

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from sim_stub.battery import BatteryPack
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live
from uav_bridge.live_view import ProgressTable
from uav_bridge.peers import LOST, PeerState
from uav_bridge.silent import holds_for

DEPOT = (47.397742, 8.545594)
SPEEDUP = 120
VICTIM = (4.5, 0.0)  # km from the depot: 6.75 mission min at 40 km/h


def _scenario(tmp_path, victim=VICTIM):
    frame = LocalFrame(*DEPOT)
    lat, lon = frame.to_wgs84(*victim)
    path = tmp_path / "one.csv"
    path.write_text(f"id,lat,lon,deadline_min\n1,{float(lat):.7f},{float(lon):.7f},200\n")
    return frame, load_scenario(tasks_file=path, depot_latlon=DEPOT)


def _fly(tmp_path, margin_min: float, resume_when, autopilot: str = "px4", victim=VICTIM):
    """Two stubs, one task; the vehicle that takes off goes silent 0.5 km out
    and comes back when `resume_when(swarm, silent_index)` is true."""
    frame, sc = _scenario(tmp_path, victim)
    config = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)
    with Swarm(2, autopilot=autopilot, speedup=SPEEDUP, home=DEPOT, config=config) as swarm:
        out: dict = {}

        def script():
            def away(s):
                for k, st in enumerate(s.states()):
                    if st.landed:  # also before the GPS fix (lat, lon 0)
                        continue
                    x, y = frame.to_local(st.lat, st.lon)
                    if math.hypot(float(x), float(y)) > 0.5:
                        out["silent"] = k
                        return True
                return False

            if not swarm.wait_until(away, timeout=60):
                return
            k = out["silent"]
            swarm.vehicle(k + 1).go_silent()
            if swarm.wait_until(lambda s: resume_when(s, k), timeout=90):
                swarm.vehicle(k + 1).resume()
                out["resumed"] = True

        th = threading.Thread(target=script, daemon=True)
        th.start()
        log = io.StringIO()
        with Connection([url for _, url in swarm.endpoints], lost_timeout=1.5) as conn:
            vehicles = conn.wait_vehicles(2, timeout=10)
            r = run_live(
                vehicles,
                sc,
                LiveOptions(
                    speedup=SPEEDUP,
                    timeout_s=120,
                    silent_margin_min=margin_min,
                    progress=ProgressTable(log),
                    progress_s=0.2,
                ),
            )
        th.join(timeout=1)
        states = swarm.states()
    assert out.get("resumed"), "the script never resumed the silent vehicle"
    r.log = log.getvalue()
    return r, states, out["silent"]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_silent_vehicle_keeps_its_task_and_its_kit_counts_once_when_back(tmp_path, autopilot):
    # A long margin: the hold lasts past the vehicle's landing at the depot. Back
    # once disarmed there: ArduCopter's index has started over at item 1 by then
    # (uav_bridge.mission_end), PX4's is still at its landing item.
    def landed(s, k):
        st = s.states()[k]
        return st.landed and not st.armed and len(st.releases) == 1

    # (the ArduPilot stub has the battery of ArduCopter SITL: about 5 km)
    victim = VICTIM if autopilot == "px4" else (1.5, 0.0)
    r, states, k = _fly(tmp_path, 30.0, landed, autopilot, victim)
    lv, res = r.live, r.result
    sid = k + 1
    # One kit in all, from the silent vehicle; its peer never flew there.
    assert [len(st.releases) for st in states] == [1 if i == k else 0 for i in range(2)]
    assert lv["ended"] == "complete" and res.tasks_done == 1
    assert res.done_by.tolist() == [k]
    assert lv["lost"] == [sid] and lv["returned"] == [sid], lv["vehicles"]
    assert lv["duplicates"] == [] and res.conflicts == 0
    assert lv["confirmed"]["after_silence"] == 1
    events = " | ".join(lv["vehicles"][k]["events"])
    assert "holds task 1 until" in events and "task 1 released while silent" in events
    assert "handed back" not in events
    ended = "landed at the end of its mission while silent (MISSION_CURRENT 1)"
    assert (ended in events) == (autopilot == "ardupilot"), events
    # Booked at its expected arrival, not when the link came back (clamped to the
    # silence: a loss noticed late on a loaded machine puts the expected arrival
    # after the return, and the booking at the return).
    sil = lv["silences"][0]
    eta = float(re.search(r"expected there at ([\d.]+)", events).group(1))
    booked = min(max(eta, sil["lost_min"]), sil["back_min"])
    assert sil["vehicle"] == sid and res.done_time[0] == pytest.approx(booked, abs=0.06)
    assert "vehicles returned: " + str(sid) in r.summary()
    # The live log says so when it happens, between the progress lines.
    lines = r.log.splitlines()
    lost = next(i for i, s in enumerate(lines) if f"vehicle {sid}: lost (no heartbeat)" in s)
    back = next(i for i, s in enumerate(lines) if f"vehicle {sid}: link back" in s)
    assert 0 < lost < back < len(lines) - 1
    assert lines[lost + 1].startswith("mission ") and lines[-1].startswith("mission ")


def test_a_task_re_served_after_the_hold_is_reported_as_a_duplicate(tmp_path):
    # A short margin: the peer takes the task over; the silent vehicle comes back
    # once the peer's kit is out too.
    r, states, k = _fly(tmp_path, 0.5, lambda s, k: len(s.states()[1 - k].releases) == 1)
    lv, res = r.live, r.result
    sid, peer = k + 1, 2 - k
    assert [len(st.releases) for st in states] == [1, 1]  # two kits, truly
    assert res.tasks_done == 1 and res.done_by.tolist() == [k]  # the first one counts
    assert lv["lost"] == [sid] and lv["returned"] == [sid], lv["vehicles"]
    events = " | ".join(lv["vehicles"][k]["events"])
    assert "task 1 handed back: no word by" in events
    [dup] = lv["duplicates"]
    assert dup["task"] == 1 and dup["vehicle"] == peer and dup["first_vehicle"] == sid
    # Where the second kit went: the peer's position when its release was reported,
    # from the last GLOBAL_POSITION_INT (5 Hz of wall time: 24 simulated s apart at
    # this speedup, 0.27 km at cruise; it slows down near the victim, but a sample
    # before the slow-down was 0.21 km behind, once in ten runs).
    rel = states[1 - k].releases[0]
    x, y = LocalFrame(*DEPOT).to_local(rel.lat, rel.lon)
    assert math.dist((dup["x_km"], dup["y_km"]), (float(x), float(y))) < 0.3
    lx, ly = LocalFrame(*DEPOT).to_local(dup["lat"], dup["lon"])
    assert math.dist((float(lx), float(ly)), (dup["x_km"], dup["y_km"])) < 1e-3
    assert f"duplicate kit: task 1 by vehicle {peer}" in r.summary()
    # The books: one delivered stop, the duplicate's a conflict.
    delivered = [s.task for route in res.routes for s in route if s.delivered]
    assert delivered == [1]


def test_holds_follow_the_route_and_lost_peers_hold_only_until_then():
    holds = holds_for(
        (0.0, 0.0),
        10.0,
        [(1, 3.0, 4.0), (2, 3.0, 0.0)],
        speed_km_min=0.5,
        service_min=1.0,
        margin_min=2.0,
    )
    assert [(h.task, h.eta_min, h.until_min) for h in holds] == [(1, 20.0, 22.0), (2, 29.0, 31.0)]
    with pytest.raises(ValueError, match="margin_min"):
        holds_for((0, 0), 0.0, [], speed_km_min=1.0, service_min=0.0, margin_min=-1)
    p = PeerState(3, 1, LOST, 0, 0, 0, 10, 1, claim=1, next_claim=2, hold_until_min=31.0)
    assert p.holds_at(30.0) and not p.holds_at(31.5)
    assert not PeerState(3, 1, LOST, 0, 0, 0, 10, 1, claim=1).holds_at(0.0)


def test_demo_drop_and_return_every_second_kit_is_reported(monkeypatch):
    # `mrta demo --drop 1:5:80`: vehicle 1 silent from minute 5, back at 80, long
    # after its hold ran out and its task was re-served. By the stubs' own
    # records, every task that got two kits is in the duplicates, with the right
    # vehicle; and every kit is booked exactly once, as a delivery or a duplicate.
    import collections

    import sim_stub
    from mission.generator import generate
    from tests.test_live_lead import _RecordingSwarm, _released_tasks
    from uav_bridge.demo import DemoOptions, run_demo

    monkeypatch.setattr(sim_stub, "Swarm", _RecordingSwarm)
    options = dict(vehicles=3, tasks=20, seed=0, speedup=500, timeout_s=120, lost_timeout_s=2.0)
    options["stubs"] = "thread"  # the recording swarm is read after the run
    r = run_demo(DemoOptions(**options, drop={1: 5.0}, returns={1: 80.0}))
    lv, res = r.live, r.result
    assert lv["lost"] == [1] and lv["returned"] == [1] and lv["errors"] == []
    states = _RecordingSwarm.last.states()
    kits = collections.Counter(_released_tasks(states, generate(20, 0).frame, r.task_xy))
    ids = [int(i) for i in generate(20, 0).tasks.ids]
    twice = sorted(ids[k] for k, n in kits.items() if n > 1)
    assert sorted(d["task"] for d in lv["duplicates"]) == twice and twice
    assert all(d["first_vehicle"] == 1 and d["vehicle"] != 1 for d in lv["duplicates"])
    booked = sum(s.delivered for route in res.routes for s in route)
    assert booked == res.tasks_done == len(kits)  # every task with a kit counted once
    assert sum(kits.values()) == booked + len(lv["duplicates"]) + lv["double_releases"]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_vehicle_lost_as_its_lead_divert_is_sent_keeps_the_task_it_flies_on_to(
    tmp_path, monkeypatch, autopilot
):
    # A link lost just as the lead decision's take-over begins: its divert (which
    # would stop the old mission, uav_bridge.takeover) never reaches the vehicle,
    # so it flies on to the task it was flying to and releases there. That task was
    # handed back at once, as after a divert that stopped the old mission: a peer
    # could fly it too. Only the queued task, never on board, goes back at once.
    from pymavlink import mavutil

    import sim_stub.link

    frame = LocalFrame(*DEPOT)
    rows = ["id,lat,lon,deadline_min"]
    for tid, (x, y) in {1: (4.5, 0.0), 2: (4.8, 0.4), 3: (-4.5, 0.0)}.items():
        lat, lon = frame.to_wgs84(x, y)
        rows.append(f"{tid},{float(lat):.7f},{float(lon):.7f},200")
    path = tmp_path / "three.csv"
    path.write_text("\n".join(rows) + "\n")
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)

    cut: list = []
    parsers: dict = {}
    inner = sim_stub.link.Link._incoming

    def incoming(link, data, addr, now):
        if id(link) not in parsers:
            parsers[id(link)] = mavutil.mavlink.MAVLink(None)
            parsers[id(link)].robust_parsing = True
        for m in parsers[id(link)].parse_buffer(data) or []:
            divert = m.get_type() in ("COMMAND_INT", "COMMAND_LONG") and (
                m.command == mavutil.mavlink.MAV_CMD_DO_REPOSITION
            )
            if divert and not cut:
                cut.append(link)
                link.faults.silent = True  # this datagram, and all after it, lost
        inner(link, data, addr, now)

    monkeypatch.setattr(sim_stub.link.Link, "_incoming", incoming)
    # the paper's pack on both (the ArduPilot stub's own lasts about 5 km, a kit a sortie)
    config = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5, battery=BatteryPack())
    with Swarm(2, autopilot=autopilot, speedup=SPEEDUP, home=DEPOT, config=config) as swarm:

        def back_when_landed():
            def landed(s):
                return any(
                    st.silent and st.landed and not st.armed and len(st.releases) == 1
                    for st in s.states()
                )

            if swarm.wait_until(landed, timeout=90):
                for st, h in zip(swarm.states(), swarm, strict=True):
                    if st.silent:
                        h.resume()

        th = threading.Thread(target=back_when_landed, daemon=True)
        th.start()
        with Connection([url for _, url in swarm.endpoints], lost_timeout=1.5) as conn:
            vehicles = conn.wait_vehicles(2, timeout=10)
            r = run_live(
                vehicles,
                sc,
                LiveOptions(speedup=SPEEDUP, timeout_s=150, silent_margin_min=30.0, lead_min=1.0),
            )
        th.join(timeout=1)
        states = swarm.states()
    assert cut, ("no lead divert was sent", [v["events"] for v in r.live["vehicles"]])
    lv, res = r.live, r.result
    [k] = [i for i, v in enumerate(lv["vehicles"]) if any("lost" in e for e in v["events"])]
    events = " | ".join(lv["vehicles"][k]["events"])
    lost = re.search(r"lost \(no heartbeat\)[^|]*", events).group(0)
    # it holds the task it flies on to; the queued one, never on board, goes back
    held = re.search(r"holds task (\d) until .*; task (\d) handed back", lost)
    assert held and held.group(1) != held.group(2), lost
    assert "released while silent" in events, events
    # one kit per victim, every victim served
    assert [len(st.releases) for st in states] in ([1, 2], [2, 1]), states
    assert lv["duplicates"] == [] and res.tasks_done == 3 and lv["ended"] == "complete"
