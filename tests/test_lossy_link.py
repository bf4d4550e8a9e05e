"""Mission transfers over a lossy link: the spec's retry budget spent in time.

At 30 % loss each way (seeded, so the run is repeatable) every upload with the
default retries and timeouts must succeed and read back as sent, on both wire
flavours of the stub, and a clear must too. Real UDP sockets on loopback; two
vehicles at once, each from its own thread, as the live loop uploads.
"""

from __future__ import annotations

import threading

import pytest

from sim_stub import DEFAULT_HOME, Swarm
from uav_bridge.connection import Connection
from uav_bridge.mission_items import build_mission, same_mission

VEHICLES = 2
UPLOADS = 5  # per vehicle: 10 per flavour, 20 in all


def _targets(n: int, k: int):
    lat, lon = DEFAULT_HOME
    return [(lat + 0.0004 * (j + k), lon + 0.0003 * ((j + k) % 3)) for j in range(1, n + 1)]


def _uploads(vehicle, swarm, autopilot: str, out: dict) -> None:
    try:
        resends = 0
        for k in range(UPLOADS):
            targets = _targets(1 + k % 3, k + vehicle.sysid)
            mission = build_mission(targets, autopilot=autopilot, depot=DEFAULT_HOME)
            report = vehicle.upload_mission(mission)  # the defaults, verified by a read-back
            assert report.verified
            assert len(swarm.state(vehicle.sysid).mission) == len(mission.items)
            resends += report.resends
        got = vehicle.download_mission()
        assert same_mission(mission.items, got, autopilot=autopilot) is None
        vehicle.clear_mission()
        out[vehicle.sysid] = resends
    except BaseException as exc:  # re-raised on the test's thread
        out[vehicle.sysid] = exc


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_every_upload_succeeds_and_verifies_at_30_percent_loss_each_way(autopilot):
    with (
        Swarm(n=VEHICLES, autopilot=autopilot, speedup=20, loss=0.3, seed=13) as swarm,
        Connection([url for _, url in swarm.endpoints], stream_rates={}) as conn,
    ):
        vehicles = conn.wait_vehicles(VEHICLES, timeout=20)
        out: dict = {}
        threads = [
            threading.Thread(target=_uploads, args=(v, swarm, autopilot, out)) for v in vehicles
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for sysid, result in out.items():
            if isinstance(result, BaseException):
                raise result
            stats = swarm.vehicle(sysid).link_stats()
            # The loss was real, in both directions, and re-sends made up for it.
            assert stats["lost_in"] > 0 and stats["lost_out"] > 0 and result > UPLOADS
            home = 1 if autopilot == "ardupilot" else 0
            assert len(swarm.state(sysid).mission) == home  # cleared
        assert len(out) == VEHICLES
