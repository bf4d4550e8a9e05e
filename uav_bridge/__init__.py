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

import importlib

# Where each public name lives. Imported on first use (PEP 562), so that the
# `mrta` command, which imports this package before its main() runs, starts
# with almost nothing imported: Ctrl-C during start-up then reaches main(),
# which says "interrupted" instead of printing an import traceback.
_HOME = {
    "RangeModel": "battery",
    "Connection": "connection",
    "Endpoint": "connection",
    "parse_url": "connection",
    "FlightProfile": "mission_items",
    "Mission": "mission_items",
    "MissionItem": "mission_items",
    "ReleaseAction": "mission_items",
    "build_mission": "mission_items",
    "mission_for_decision": "mission_items",
    "same_mission": "mission_items",
    "MissionAckError": "mission_protocol",
    "MissionError": "mission_protocol",
    "MissionTimeoutError": "mission_protocol",
    "MissionVerifyError": "mission_protocol",
    "read_mission_file": "planfiles",
    "DropCounts": "report_filter",
    "load_key": "signing",
    "write_mission_file": "planfiles",
    "Telemetry": "telemetry",
    "ArmError": "vehicle",
    "CommandError": "vehicle",
    "UploadReport": "vehicle",
    "Vehicle": "vehicle",
}


def __getattr__(name: str):
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module 'uav_bridge' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"uav_bridge.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))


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
