"""Bridge between the allocator and MAVLink vehicles: missions out, telemetry in.

The public API, in the order a live loop uses it::

    from uav_bridge import Connection, build_mission

    with Connection(["udpin:127.0.0.1:14540", "udpin:127.0.0.1:14541"]) as conn:
        for vehicle in conn.wait_vehicles(2, timeout=10):
            t = vehicle.telemetry                  # position, battery, l^r, mode, ...
            mission = build_mission([(47.40, 8.55)], autopilot=vehicle.autopilot,
                                    depot=(47.3977, 8.5456), task_ids=[17])
            vehicle.upload_mission(mission)        # verified by download
            vehicle.start_mission()                # arms if needed, MISSION_START
            # vehicle.reached (queue) / vehicle.on_item_reached(cb): MISSION_ITEM_REACHED;
            # seq in mission.release_seq -> that task is delivered.

Modules: :mod:`~uav_bridge.connection` (URLs, links, discovery),
:mod:`~uav_bridge.vehicle` (the per-vehicle handle), :mod:`~uav_bridge.telemetry`,
:mod:`~uav_bridge.battery` (battery -> range ``l^r``),
:mod:`~uav_bridge.mission_items` (assignment -> items, PX4 vs ArduPilot),
:mod:`~uav_bridge.mission_protocol` (client side, typed MISSION_ACK errors),
:mod:`~uav_bridge.planfiles` (.plan and WPL), :mod:`~uav_bridge.commands`
(``mrta upload``, ``download``, ``status``), :mod:`~uav_bridge.report_filter`
(which reports are believed), :mod:`~uav_bridge.signing` (MAVLink 2 signing).
"""

from uav_bridge.battery import RangeModel
from uav_bridge.connection import Connection, Endpoint, parse_url
from uav_bridge.mission_items import (
    FlightProfile,
    Mission,
    MissionItem,
    ReleaseAction,
    build_mission,
    mission_for_decision,
    same_mission,
)
from uav_bridge.mission_protocol import (
    MissionAckError,
    MissionError,
    MissionTimeoutError,
    MissionVerifyError,
)
from uav_bridge.planfiles import read_mission_file, write_mission_file
from uav_bridge.report_filter import DropCounts
from uav_bridge.signing import load_key
from uav_bridge.telemetry import Telemetry
from uav_bridge.vehicle import ArmError, CommandError, UploadReport, Vehicle

__all__ = [
    "ArmError",
    "CommandError",
    "Connection",
    "DropCounts",
    "Endpoint",
    "FlightProfile",
    "Mission",
    "MissionAckError",
    "MissionError",
    "MissionItem",
    "MissionTimeoutError",
    "MissionVerifyError",
    "RangeModel",
    "ReleaseAction",
    "Telemetry",
    "UploadReport",
    "Vehicle",
    "build_mission",
    "load_key",
    "mission_for_decision",
    "parse_url",
    "read_mission_file",
    "same_mission",
    "write_mission_file",
]
