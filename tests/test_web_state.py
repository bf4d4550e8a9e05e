"""The live map's state (uav_bridge.web_state): pure, from hand-made agents and peer views."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geodesy import LocalFrame
from uav_bridge.mission_items import build_mission
from uav_bridge.peers import LOST, RETIRED, PeerState, PeerView, TaskNotice, encode
from uav_bridge.web_state import (
    EXPIRING_MIN,
    LiveSource,
    VehicleView,
    build_state,
    state_from_view,
    victim_status,
)

FRAME = LocalFrame(19.7241, -155.0868, (10.0, 14.0))


@pytest.mark.parametrize(
    ("deadline", "served", "now", "want"),
    [
        (50.0, True, 80.0, "served"),  # served late is still served
        (50.0, False, 50.5, "lost"),
        (50.0, False, 50.0 - EXPIRING_MIN - 0.1, "open"),
        (50.0, False, 50.0 - EXPIRING_MIN + 0.1, "expiring"),
        (500.0, False, 295.0, "expiring"),  # the horizon (300) comes first
        (500.0, False, 300.0, "lost"),
    ],
)
def test_victim_status(deadline, served, now, want):
    assert victim_status(deadline, served, now, 300.0) == want


def _tasks():
    return [
        TaskNotice(1, 12.0, 15.0, 40.0, 0.0),
        TaskNotice(2, 8.0, 10.0, 25.0, 0.0),
        TaskNotice(3, 20.0, 20.0, 100.0, 5.0),
        TaskNotice(4, 9.0, 9.0, 200.0, 60.0),  # not released yet at minute 20
    ]


def test_build_state_victims_counts_and_deliveries():
    vehicles = [
        VehicleView(2, "to_task", 11.0, 14.5, 45.0, 0.8, 60.0, 2, task=3, delivered=1),
        VehicleView(1, LOST, 9.0, 12.0, delivered=1),
        VehicleView(3, "starting"),  # no position yet
    ]
    s = build_state(
        frame=FRAME,
        mission_min=20.0,
        horizon_min=300.0,
        tasks=_tasks(),
        delivered={2: (1, 18.5), 1: (2, 12.25)},
        vehicles=vehicles,
    )
    json.dumps(s, allow_nan=False)  # what the server sends
    by_id = {v["id"]: v for v in s["victims"]}
    assert sorted(by_id) == [1, 2, 3]  # task 4 is not released yet
    assert by_id[1]["status"] == "served" and by_id[1]["served_by"] == 2
    assert by_id[2]["status"] == "served" and by_id[2]["served_min"] == 18.5
    assert by_id[3]["status"] == "open"
    assert s["deliveries"] == [
        {"victim": 1, "vehicle": 2, "min": 12.25},
        {"victim": 2, "vehicle": 1, "min": 18.5},
    ]
    assert s["counts"] == {"served": 2, "open": 1, "expiring": 0, "lost": 0, "vehicles_lost": 1}
    assert [v["id"] for v in s["vehicles"]] == [1, 2, 3]
    lost, flying, waiting = s["vehicles"]
    assert lost["lost"] and lost["status"] == "lost" and not flying["lost"]
    assert waiting["lat"] is None and waiting["x_km"] is None
    # Positions in WGS84 agree with the frame; the depot is the frame's origin.
    lat, lon = FRAME.to_wgs84(11.0, 14.5)
    assert flying["lat"] == pytest.approx(float(lat), abs=1e-6)
    assert flying["lon"] == pytest.approx(float(lon), abs=1e-6)
    lat, lon = FRAME.to_wgs84(20.0, 20.0)
    assert by_id[3]["lat"] == pytest.approx(float(lat), abs=1e-6)
    assert s["depot"] == {"lat": 19.7241, "lon": -155.0868, "x_km": 10.0, "y_km": 14.0}


def test_build_state_later_minute_expires_and_loses():
    s = build_state(
        frame=FRAME,
        mission_min=33.0,
        horizon_min=300.0,
        tasks=_tasks(),
        delivered={},
        vehicles=[],
        ended="complete",
    )
    status = {v["id"]: v["status"] for v in s["victims"]}
    assert status == {1: "expiring", 2: "lost", 3: "open"}
    assert s["ended"] == "complete" and s["source"] == "run"


def test_build_state_has_no_nan():
    # A battery model may say nan before the first report; the JSON must stay valid.
    s = build_state(
        frame=FRAME, mission_min=1.0, horizon_min=300.0, tasks=[], delivered={},
        vehicles=[VehicleView(1, "idle", 10.0, 14.0, range_km=math.nan, battery=math.inf)],
    )  # fmt: skip
    json.dumps(s, allow_nan=False)
    assert s["vehicles"][0]["range_km"] is None and s["vehicles"][0]["battery"] is None


def _state(agent, seq, claim=None, next_claim=None, status="active", delivered=()):
    return encode(
        PeerState(agent, seq, status, 12.0 + agent, 14.0, 5.0, 80.0, 3, claim=claim,
                  claim_stamp=seq, next_claim=next_claim, next_claim_stamp=seq,
                  delivered=delivered)
    )  # fmt: skip


def test_state_from_a_peer_view_alone():
    view = PeerView(0, peer_timeout_s=30.0)
    view.receive(encode(_tasks()[:3]))
    view.receive(_state(1, 1, claim=3, next_claim=1))
    view.receive(_state(2, 1, delivered=((2, 9.0),)))
    view.receive(_state(4, 1, status=RETIRED))
    view.heard_at[2] -= 60.0  # vehicle 2 not heard of for a minute
    s = state_from_view(view, FRAME, 20.0, 300.0)
    assert s["source"] == "peers"
    v = {r["id"]: r for r in s["vehicles"]}
    assert sorted(v) == [1, 2, 4]
    assert v[1]["status"] == "active" and v[1]["task"] == 3 and v[1]["next_task"] == 1
    assert v[1]["route_km"] == [[20.0, 20.0], [12.0, 15.0]]  # its two claims, in order
    assert v[1]["x_km"] == 13.0  # where it will next be free
    assert v[2]["lost"] and v[2]["status"] == "lost"
    assert v[4]["status"] == "retired" and not v[4]["lost"]
    assert {d["victim"] for d in s["deliveries"]} == {2}
    assert {r["id"]: r["status"] for r in s["victims"]}[2] == "served"


# ----------------------------------------------------------------------- LiveSource


def _agent(vid, state, pos_km, track, mission=None, current=None, delivered=()):
    lat, lon = FRAME.to_wgs84(*pos_km)
    telemetry = SimpleNamespace(
        lat=float(lat),
        lon=float(lon),
        battery_fraction=0.5,
        remaining_range_km=40.0,
        mission_current=current,
        position_km=lambda frame: frame.to_local(float(lat), float(lon)),
    )
    return SimpleNamespace(
        id=vid, state=state, telemetry=telemetry, track=list(track), payload=2,
        task=7 if state == "to_task" else None, next_task=None, delivered=list(delivered),
        flight=None if mission is None else SimpleNamespace(mission=mission),
    )  # fmt: skip


def _mission(targets_km):
    ll = [tuple(float(a) for a in FRAME.to_wgs84(x, y)) for x, y in targets_km]
    depot = (FRAME.lat, FRAME.lon)
    return build_mission(ll, autopilot="px4", depot=depot, task_ids=list(range(len(ll))))


def test_live_source_route_heading_and_books():
    m = _mission([(15.0, 14.0), (15.0, 20.0)])
    kinds = [it.command for it in m.items]
    assert kinds[0] == mavlink.MAV_CMD_NAV_TAKEOFF
    wp = [it.seq for it in m.items if it.command == mavlink.MAV_CMD_NAV_WAYPOINT]
    # Flying to its second victim: the first is behind it.
    flying = _agent(1, "to_task", (15.0, 17.0), [(1.0, 15.0, 16.0), (1.1, 15.0, 17.0)], m,
                    current=wp[1], delivered=[(5, 3.0)])  # fmt: skip
    east = _agent(2, "returning", (12.0, 14.0), [(1.0, 11.0, 14.0), (1.1, 12.0, 14.0)])
    lost = _agent(3, "lost", (9.0, 9.0), [], m, current=wp[0])
    ground = PeerView(0, peer_timeout_s=math.inf)
    ground.receive(_state(2, 1, delivered=((5, 4.0), (6, 2.0))))
    notices = [TaskNotice(5, 1.0, 1.0, 100.0), TaskNotice(6, 2.0, 2.0, 100.0)]
    src = LiveSource([flying, east, lost], notices, ground, FRAME, 300.0, lambda: 10.0)
    s = src()
    v = {r["id"]: r for r in s["vehicles"]}
    assert v[1]["heading_deg"] == pytest.approx(0.0)  # north
    assert v[2]["heading_deg"] == pytest.approx(90.0)  # east
    assert v[3]["heading_deg"] is None and v[3]["lost"]
    route = np.array(v[1]["route_km"])
    # From where it is, to the second victim, then home (no take-off point, no repeats).
    assert route[0] == pytest.approx([15.0, 17.0], abs=1e-3)
    assert route[1] == pytest.approx([15.0, 20.0], abs=1e-3)
    assert route[-1] == pytest.approx([10.0, 14.0], abs=1e-3)
    assert all(np.hypot(*(route[k + 1] - route[k])) > 0 for k in range(len(route) - 1))
    assert v[3]["route_km"] == []  # a lost vehicle's plan is not known to go on
    # The earliest delivery of each task, from the ground's books and the agents' own.
    assert {d["victim"]: (d["vehicle"], d["min"]) for d in s["deliveries"]} == {
        5: (1, 3.0),
        6: (2, 2.0),
    }
    src.finish("complete", 42.0)
    end = src()
    assert end["ended"] == "complete" and end["mission_min"] == 42.0


def test_live_source_sees_tasks_added_while_running():
    notices = [TaskNotice(1, 11.0, 14.0, 100.0)]
    ground = PeerView(0, peer_timeout_s=math.inf)
    src = LiveSource([], notices, ground, FRAME, 300.0, lambda: 5.0)
    assert len(src()["victims"]) == 1
    notices += [TaskNotice(2, 12.0, 14.0, 100.0)]  # the run's feed grows in place
    assert [t["id"] for t in src()["victims"]] == [1, 2]
