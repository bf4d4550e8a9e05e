"""Conformance with MAVSDK, an independent MAVLink implementation (C++ core)."""

from __future__ import annotations

import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

from sim_stub import Swarm  # noqa: E402
from tests.test_stub_client import HOME, offset  # noqa: E402

FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
          "param4", "x", "y", "z", "mission_type")  # fmt: skip


def _items(first: int, victims) -> list[MissionItem]:
    lat, lon = (round(v * 1e7) for v in HOME)
    items = [MissionItem(first, 6, 22, 1, 1, 0, 0, 0, math.nan, lat, lon, 20.0, 0)]
    for v in victims:
        items.append(
            MissionItem(len(items) + first, 6, 16, 0, 1, 2.0, 0, 0, math.nan,
                        round(v[0] * 1e7), round(v[1] * 1e7), 20.0, 0)
        )  # fmt: skip
        items.append(MissionItem(len(items) + first, 2, 211, 0, 1, 1, 0, 0, 0, 0, 0, 0.0, 0))
    items.append(MissionItem(len(items) + first, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0))
    return items


def _fields(item, frame_map=None):
    out = []
    for name in FIELDS:
        value = getattr(item, name)
        if name == "frame" and frame_map:
            value = frame_map.get(value, value)
        out.append("nan" if isinstance(value, float) and math.isnan(value) else value)
    return tuple(out)


@pytest.fixture
def gcs():
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    yield m
    m.destroy()


def _connect(m, url, sysid=1, timeout=15.0):
    m.add_any_connection(url)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for system in m.get_systems():
            # The autopilot type is known once MAVSDK has seen a HEARTBEAT.
            if system.get_system_id() == sysid and system.has_autopilot():
                if system.autopilot_type().name in ("PX4", "ARDUPILOT"):
                    return system
        time.sleep(0.05)
    raise AssertionError(f"MAVSDK did not discover vehicle {sysid}")


def _wait(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _fly_and_watch(system, items, timeout=30.0):
    """Upload, download, arm, start; returns (downloaded items, progress seen)."""
    mission = MissionRaw(system)
    mission.upload_mission(items)
    downloaded = mission.download_mission()
    progress = []
    mission.subscribe_mission_progress(lambda p, _: progress.append((p.current, p.total)))
    action = Action(system)
    deadline = time.monotonic() + 10
    while True:  # ArduPilot refuses to arm until it has a position estimate
        try:
            action.arm()
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    mission.start_mission()
    _wait(lambda: progress and progress[-1][0] == progress[-1][1], timeout)
    return downloaded, progress


def test_mavsdk_reads_battery_and_position_and_flies_a_px4_mission(gcs):
    with Swarm(1, autopilot="px4", speedup=50, home=HOME) as swarm:
        system = _connect(gcs, swarm.mavsdk_endpoints[0][1])
        assert system.autopilot_type().name == "PX4"
        tel = Telemetry(system)
        assert _wait(lambda: tel.battery().remaining_percent == pytest.approx(100.0), 10)
        assert _wait(lambda: not math.isnan(tel.position().latitude_deg), 10)
        pos = tel.position()
        assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-6)
        assert pos.longitude_deg == pytest.approx(HOME[1], abs=1e-6)
        assert pos.absolute_altitude_m == pytest.approx(488.0, abs=0.01)
        items = _items(0, [offset(*HOME, 600.0), offset(*HOME, 600.0, 600.0)])
        downloaded, progress = _fly_and_watch(system, items)
        assert [_fields(d) for d in downloaded] == [_fields(i) for i in items]
        assert progress[-1] == (len(items), len(items))
        currents = [c for c, _ in progress]
        assert currents == sorted(currents)  # monotone progress to the end
        state = swarm.state(1)
        assert state.reached == tuple(range(len(items)))
        assert state.payload == 3
        assert _wait(lambda: swarm.state(1).landed, 10)
        assert _wait(lambda: tel.battery().remaining_percent < 100, 10)


def test_mavsdk_flies_an_ardupilot_mission_with_home_at_seq0(gcs):
    with Swarm(1, autopilot="ardupilot", speedup=50, home=HOME) as swarm:
        system = _connect(gcs, swarm.mavsdk_endpoints[0][1])
        assert system.autopilot_type().name == "ARDUPILOT"
        tel = Telemetry(system)
        tel.set_rate_position(5.0)  # ArduPilot streams only when asked
        assert _wait(lambda: not math.isnan(tel.position().latitude_deg), 10)
        home = MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)
        items = [home, *_items(1, [offset(*HOME, 500.0)])]
        items[1].current = 0
        items[0].current = 1
        downloaded, progress = _fly_and_watch(system, items)
        assert len(downloaded) == len(items)
        assert (downloaded[0].x, downloaded[0].y) == tuple(round(v * 1e7) for v in HOME)
        # As ArduCopter SITL hands them back: plain frames, MAV_FRAME_MISSION as 0,
        # and 0 for the NaN yaw of take-off and waypoints (Copter stores no yaw).
        ardu = {6: 3, 5: 0, 2: 0}
        want = [tuple(0.0 if v == "nan" else v for v in _fields(i, ardu)) for i in items[1:]]
        assert [_fields(d) for d in downloaded[1:]] == want
        assert progress[-1] == (len(items), len(items))
        # ArduCopter SITL reports NAV items only (no MISSION_ITEM_REACHED for DO_GRIPPER).
        assert swarm.state(1).reached == (1, 2, 4)


def test_mavsdk_flies_several_vehicles_at_once(gcs):
    with Swarm(3, autopilot="px4", speedup=50, home=HOME) as swarm:
        systems = [_connect(gcs, url, sysid) for sysid, url in swarm.mavsdk_endpoints]
        missions = []
        for k, system in enumerate(systems):
            items = _items(0, [offset(*HOME, 300.0 * (k + 1))])
            mission = MissionRaw(system)
            mission.upload_mission(items)
            missions.append((mission, items))
        for system in systems:
            Action(system).arm()
        for mission, _ in missions:
            mission.start_mission()
        assert _wait(lambda: all(len(s.reached) == 4 and s.landed for s in swarm.states()), 30)
        for (mission, items), state in zip(missions, swarm.states(), strict=True):
            assert [_fields(d) for d in mission.download_mission()] == [_fields(i) for i in items]
            assert len(state.releases) == 1  # (the payload may be refilled already)
