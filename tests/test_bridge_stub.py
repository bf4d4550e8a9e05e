"""The bridge against the software vehicles of sim_stub: both flavours, loss, latency,
every error ACK the vehicle can send, and a delivery flown to the end."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import DEFAULT_HOME, BatteryPack, Swarm, VehicleConfig
from uav_bridge.connection import Connection
from uav_bridge.mission_items import MissionItem, build_mission, same_mission
from uav_bridge.mission_protocol import (
    MissionDeniedError,
    MissionInvalidParamError,
    MissionNoSpaceError,
    MissionUnsupportedError,
    MissionUnsupportedFrameError,
)
from uav_bridge.vehicle import ArmError

FLAVOURS = ["px4", "ardupilot"]


def _targets(n: int):
    lat, lon = DEFAULT_HOME
    return [(lat + 0.0004 * k, lon + 0.0003 * (k % 3)) for k in range(1, n + 1)]


def _connect(swarm: Swarm) -> Connection:
    return Connection([url for _, url in swarm.endpoints])


@pytest.mark.parametrize("autopilot", FLAVOURS)
def test_upload_download_both_flavours(autopilot):
    with Swarm(n=1, autopilot=autopilot, speedup=50) as swarm, _connect(swarm) as conn:
        vehicle = conn.wait_vehicle(1, timeout=10)
        assert vehicle.autopilot == autopilot
        mission = build_mission(_targets(3), autopilot=autopilot, depot=DEFAULT_HOME)
        report = vehicle.upload_mission(mission)
        assert report.verified and report.count == len(mission.items)
        stored = swarm.state(1).mission
        assert len(stored) == len(mission.items)
        got = vehicle.download_mission()
        assert same_mission(mission.items, got, autopilot=autopilot) is None
        if autopilot == "ardupilot":
            # Home at seq 0 from the vehicle, plain frames on download.
            assert got[0].frame == mavlink.MAV_FRAME_GLOBAL
            assert got[1].frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        else:
            assert [i.frame for i in got] == [i.frame for i in mission.items]
        vehicle.clear_mission()
        assert len(vehicle.download_mission()) == (1 if autopilot == "ardupilot" else 0)


@pytest.mark.parametrize("autopilot", FLAVOURS)
def test_thirty_percent_loss_each_way(autopilot):
    with (
        Swarm(n=1, autopilot=autopilot, speedup=50, loss=0.3, seed=11) as swarm,
        _connect(swarm) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        mission = build_mission(_targets(5), autopilot=autopilot, depot=DEFAULT_HOME)
        # Shorter handshake timeout than the spec's 1.5 s keeps the test quick.
        report = vehicle.upload_mission(mission, retries=20, timeout=0.5, item_timeout=0.1)
        assert report.verified and report.resends > 0
        assert len(swarm.state(1).mission) == len(mission.items)


def test_added_latency():
    with Swarm(n=1, autopilot="px4", speedup=50, latency_ms=80) as swarm, _connect(swarm) as conn:
        vehicle = conn.wait_vehicle(1, timeout=10)
        mission = build_mission(_targets(2), autopilot="px4", depot=DEFAULT_HOME)
        report = vehicle.upload_mission(mission)
        assert report.verified and report.seconds > 2 * 0.08 * len(mission.items)


def _bad(item: MissionItem, **change) -> list[MissionItem]:
    return [replace(item, **change)]


WP = MissionItem(0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, x=473977420, y=85455940, z=20)


@pytest.mark.parametrize(
    ("items", "error", "result"),
    [
        (_bad(WP, frame=mavlink.MAV_FRAME_BODY_FRD), MissionUnsupportedFrameError, 2),
        (_bad(WP, command=mavlink.MAV_CMD_NAV_VTOL_TAKEOFF), MissionUnsupportedError, 3),
        (_bad(WP, param1=-1.0), MissionInvalidParamError, 6),
        (
            [MissionItem(0, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_GRIPPER, 0, 1, 1, 7)],
            MissionInvalidParamError,
            7,
        ),
        (_bad(WP, x=950_000_000), MissionInvalidParamError, 10),
        (_bad(WP, y=1_850_000_000), MissionInvalidParamError, 11),
        (_bad(WP, z=math.nan), MissionInvalidParamError, 12),
        ([replace(WP, seq=k) for k in range(4)], MissionNoSpaceError, 4),
    ],
)
@pytest.mark.parametrize("autopilot", FLAVOURS)
def test_each_error_ack_of_the_stub(autopilot, items, error, result):
    config = VehicleConfig(max_items=3)
    if autopilot == "ardupilot":
        home = MissionItem(0, 0, 16, x=473977420, y=85455940)
        items = [home, *(replace(i, seq=i.seq + 1) for i in items)]
        if error is MissionNoSpaceError:
            items = items[:4]
    with (
        Swarm(n=1, autopilot=autopilot, speedup=50, config=config) as swarm,
        _connect(swarm) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=10)
        # The stub's own refusals: past the bridge's check, which refuses some of them first.
        vehicle.mission_limits = None
        with pytest.raises(error) as info:
            vehicle.upload_mission(items)
        assert info.value.result == result
        assert swarm.state(1).uploads_completed == 0


def test_denied_and_unsupported_mission_type():
    with Swarm(n=1, autopilot="px4", speedup=50) as swarm, _connect(swarm) as conn:
        vehicle = conn.wait_vehicle(1, timeout=10)
        swarm.vehicle(1).refuse_uploads()
        with pytest.raises(MissionDeniedError, match="MAV_MISSION_DENIED"):
            vehicle.upload_mission([WP])
        swarm.vehicle(1).refuse_uploads(False)
        fence = [replace(WP, mission_type=mavlink.MAV_MISSION_TYPE_FENCE)]
        with pytest.raises(MissionUnsupportedError):
            vehicle.upload_mission(fence, mission_type=mavlink.MAV_MISSION_TYPE_FENCE)
        vehicle.upload_mission([WP])


@pytest.mark.parametrize("autopilot", FLAVOURS)
def test_delivery_flown_and_reported_by_item_reached(autopilot):
    # The paper's pack for both flavours: with ArduCopter SITL's (a 455 s battery)
    # the charge would move too fast at speedup 200 for telemetry to keep up.
    config = VehicleConfig(position_delay_s=1.0, battery=BatteryPack())
    with (
        Swarm(n=1, autopilot=autopilot, speedup=200, config=config) as swarm,
        _connect(swarm) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=10)
        mission = build_mission(
            _targets(2), autopilot=autopilot, depot=DEFAULT_HOME, task_ids=["a", "b"]
        )
        vehicle.upload_mission(mission)
        vehicle.start_mission(arm_timeout=20)
        for seq in mission.release_seq:
            # ArduCopter SITL sends MISSION_ITEM_REACHED for NAV items only, so there
            # the delivery waypoint before the DO_GRIPPER is the last item reported.
            vehicle.wait_reached(seq if autopilot == "px4" else seq - 1, timeout=60)
        state = swarm.state(1)
        assert [r.seq for r in state.releases] == sorted(mission.release_seq)
        assert state.payload == VehicleConfig().payload_capacity - 2
        # A position counts from the first GPS_RAW_INT with a fix (1 Hz), which
        # may come after this short flight.
        assert swarm.wait_until(lambda s: vehicle.telemetry.position_ready, timeout=5)
        t = vehicle.telemetry
        assert t.lat is not None and t.remaining_range_km is not None
        assert t.battery_fraction == pytest.approx(state.battery_remaining, abs=0.02)


def test_arm_refused_until_position_estimate_reports_the_reason():
    config = VehicleConfig(position_delay_s=60.0)
    with (
        Swarm(n=1, autopilot="ardupilot", speedup=50, config=config) as swarm,
        _connect(swarm) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=10)
        vehicle.upload_mission(
            build_mission(_targets(1), autopilot="ardupilot", depot=DEFAULT_HOME)
        )
        with pytest.raises(ArmError, match=r"did not .* within 1 s: MAV_RESULT_\w+ \(.+\)"):
            vehicle.start_mission(arm_timeout=1.0)
        assert not swarm.state(1).armed


def test_lost_vehicle_and_streams_requested_from_ardupilot():
    with (
        Swarm(n=3, autopilot="ardupilot", speedup=50) as swarm,
        Connection([url for _, url in swarm.endpoints], lost_timeout=2.0) as conn,
    ):
        vehicles = conn.wait_vehicles(3, timeout=10)
        # ArduPilot streams nothing until asked: positions arrive because we asked.
        assert swarm.wait_until(
            lambda s: all(v.telemetry.lat is not None for v in vehicles), timeout=10
        )
        swarm.vehicle(2).go_silent()
        assert swarm.wait_until(lambda s: vehicles[1].lost, timeout=10)
        assert not vehicles[0].lost and not vehicles[2].lost


def test_cli_status_and_started_upload_on_a_swarm(capsys, tmp_path):
    from uav_bridge.cli import main
    from uav_bridge.planfiles import write_mission_file

    plan = tmp_path / "m.plan"
    items = build_mission(_targets(1), autopilot="px4", depot=DEFAULT_HOME).items
    write_mission_file(plan, items, home=(*DEFAULT_HOME, 488.0))
    config = VehicleConfig(position_delay_s=0.5)
    with Swarm(n=3, autopilot="ardupilot", speedup=50, config=config) as swarm:
        (_, url2) = swarm.endpoints[1]
        code = main(["upload", "--connect", url2, "--plan", str(plan), "--start", "--json"])
        out = capsys.readouterr().out
        assert code == 0 and json.loads(out)["started"]
        assert swarm.wait_until(lambda s: s.state(2).armed, timeout=10)
        assert len(swarm.state(2).mission) == len(items) + 1  # home first
        argv = ["status", "--json", "--listen", "1"]
        for _, url in swarm.endpoints:
            argv += ["--connect", url]
        assert main(argv) == 0
        rows = json.loads(capsys.readouterr().out)["vehicles"]
        assert [r["sysid"] for r in rows] == [1, 2, 3]
        assert all(r["autopilot"] == "ardupilot" and r["lat"] is not None for r in rows)
        assert all(r["remaining_range_km"] is not None for r in rows)
