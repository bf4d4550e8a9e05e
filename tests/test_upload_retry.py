"""A vehicle on the ground whose take-over fails on the link is tried again, not
retired (uav_bridge.agent_flight, uav_bridge.takeover.transient).

Seen in CI on PX4 SITL under load: the first upload to one of three vehicles
stalled, PX4 gave up with only "Operation timeout", and the agent retired the
vehicle, which never flew. Here the link itself loses the upload: a relay drops
every mission item after the first for 4 s of the first upload.
"""

from __future__ import annotations

import pytest

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from tests.udp_relays import MutableUdpRelay, StallFirstUpload
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live
from uav_bridge.mission_check import MissionCheckError
from uav_bridge.mission_errors import (
    MissionCancelledError,
    MissionDeniedError,
    MissionGenericError,
    MissionNoSpaceError,
    MissionTimeoutError,
    MissionVerifyError,
)
from uav_bridge.takeover import DivertUnanswered, transient
from uav_bridge.vehicle import ArmError, CommandError

DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)


def test_a_vehicle_whose_first_upload_is_lost_on_the_link_retries_and_delivers(tmp_path):
    frame = LocalFrame(*DEPOT)
    rows = ["id,lat,lon,deadline_min"]
    for tid, (x, y) in enumerate([(1.0, 0.5), (-0.8, 1.2)], start=1):
        lat, lon = frame.to_wgs84(x, y)
        rows.append(f"{tid},{float(lat):.7f},{float(lon):.7f},90")
    path = tmp_path / "victims.csv"
    path.write_text("\n".join(rows) + "\n")
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    stall = StallFirstUpload(window_s=4.0)
    with Swarm(1, autopilot="px4", speedup=100, home=DEPOT, config=FAST) as swarm:
        relay = MutableUdpRelay(swarm.vehicle(1).address, drop=stall)
        try:
            with Connection([relay.url]) as conn:
                vehicles = conn.wait_vehicles(1, timeout=10)
                r = run_live(vehicles, sc, LiveOptions(speedup=100, timeout_s=60))
        finally:
            relay.close()
    [row] = r.live["vehicles"]
    events = " | ".join(row["events"])
    assert stall.dropped > 0
    assert "upload failed" in events and "will retry (1 of 2)" in events, events
    assert row["state"] != "retired" and r.live["rejected"] == [], events
    assert r.result.tasks_done == 2 and r.live["ended"] == "complete", events


@pytest.mark.parametrize(
    ("exc", "again"),
    [
        (MissionTimeoutError("x"), True),
        (MissionGenericError("x"), True),  # PX4's answer to an item after its timeout
        (MissionCancelledError("x"), True),  # ArduPilot's give-up
        (MissionVerifyError("x"), True),
        (TimeoutError("x"), True),  # a command unanswered
        (DivertUnanswered("x"), True),
        (CommandError("x", 1), True),  # MAV_RESULT_TEMPORARILY_REJECTED
        (CommandError("x", 2), False),  # DENIED
        (ArmError("x", 4), False),
        (MissionDeniedError("x"), False),
        (MissionNoSpaceError("x"), False),
        (MissionCheckError("x", item=0, field="z", problem="p"), False),
    ],
)
def test_transient_is_what_the_link_does_not_what_the_vehicle_refuses(exc, again):
    assert transient(exc) is again
