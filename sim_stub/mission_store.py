"""Mission items as a vehicle stores them, and which ones it accepts.

Items are kept in the MISSION_ITEM_INT form (latitude/longitude as int32 degrees
x 1e7 in the global frames), whichever message delivered them; a legacy
MISSION_ITEM's float coordinates are scaled on arrival and scaled back when a
client downloads with the legacy MISSION_REQUEST.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import Flavour
from sim_stub.readback import float32

__all__ = [
    "GLOBAL_FRAMES",
    "RELATIVE_FRAMES",
    "SUPPORTED_COMMANDS",
    "SUPPORTED_FRAMES",
    "MissionItem",
    "check_item",
    "home_item",
    "stored_form",
]

# Frames with latitude/longitude in x/y.
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
# Frames whose z is relative to home (terrain is flat at home altitude in the stub).
RELATIVE_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
SUPPORTED_FRAMES = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}

# Commands the stub can fly.
NAV_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_TAKEOFF,
    }
)
SUPPORTED_COMMANDS = NAV_COMMANDS | {
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_DO_GRIPPER,
}
# (Which of them a flavour accepts, and the ArduPilot flavour's DO_SET_SERVO,
# stored but not flown, is in its mission storage: sim_stub.readback.)
# Nav commands whose x/y must be a position (RTL has none; LAND may use 0,0 = here).
_POSITIONAL = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
    }
)


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item, field for field as in MISSION_ITEM_INT."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, msg) -> MissionItem:
        """From a MISSION_ITEM_INT or a legacy MISSION_ITEM message."""
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif msg.frame in GLOBAL_FRAMES:
            x, y = _scaled(msg.x), _scaled(msg.y)
        else:
            x, y = _rounded(msg.x), _rounded(msg.y)
        return cls(
            seq=int(msg.seq),
            frame=int(msg.frame),
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    def legacy_xy(self) -> tuple[float, float]:
        """x, y as a legacy MISSION_ITEM carries them (degrees in global frames)."""
        if self.frame in GLOBAL_FRAMES:
            return self.lat, self.lon
        return float(self.x), float(self.y)


def _scaled(value: float) -> int:
    # A NaN or out-of-range float becomes an impossible latitude, refused by check_item.
    if not math.isfinite(value) or abs(value) > 214.0:
        return 2_147_483_647
    return round(value * 1e7)


def _rounded(value: float) -> int:
    if not math.isfinite(value) or abs(value) > 2e9:
        return 0
    return round(value)


def check_item(item: MissionItem, flavour: Flavour) -> int:
    """MAV_MISSION_RESULT for an uploaded item: MAV_MISSION_ACCEPTED or the error.

    The flavour's mission storage decides which commands, frames and NaN params
    the autopilot takes (:mod:`sim_stub.readback`); the checks after it are the
    stub's own (positions it can fly to, hold times, gripper actions).
    """
    storage = flavour.mission_storage
    if item.frame not in SUPPORTED_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    rule = storage.commands.get(item.command)
    if rule is None:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if storage.checks_nan:
        for k, value in enumerate(_params(item), start=1):
            if math.isinf(value) or (math.isnan(value) and k not in rule.nan_params):
                return mavlink.MAV_MISSION_INVALID_PARAM1 + k - 1
    allowed = storage.unpositioned_frames
    unpositioned_ok = allowed is None or item.frame in allowed
    if rule.positioned and item.frame not in storage.positioned_frames:
        # PX4 parses an item by its frame first: a NAV command in MAV_FRAME_MISSION
        # is an unknown mission-frame command, a terrain frame an unknown frame.
        if unpositioned_ok:
            return mavlink.MAV_MISSION_UNSUPPORTED
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if not rule.positioned and not unpositioned_ok:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_COMMANDS and item.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        frame = storage.positioned_frames.get(item.frame, item.frame)
        needs_position = item.command in _POSITIONAL or item.x != 0 or item.y != 0
        if frame not in GLOBAL_FRAMES:
            if needs_position:
                return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        elif needs_position:
            if not -900_000_000 <= item.x <= 900_000_000:
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not -1_800_000_000 <= item.y <= 1_800_000_000:
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z):
            return mavlink.MAV_MISSION_INVALID_PARAM7
    if item.command in (mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_WAYPOINT):
        if not (math.isfinite(item.param1) and item.param1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == mavlink.MAV_CMD_DO_GRIPPER and item.param2 not in (0.0, 1.0):
        return mavlink.MAV_MISSION_INVALID_PARAM2
    return mavlink.MAV_MISSION_ACCEPTED


def _params(item: MissionItem) -> tuple[float, float, float, float]:
    return (item.param1, item.param2, item.param3, item.param4)


def stored_form(item: MissionItem, flavour: Flavour) -> MissionItem:
    """The item as the autopilot keeps it, hence as a download hands it back.

    `item` must have passed :func:`check_item` for `flavour`.
    """
    storage = flavour.mission_storage
    rule = storage.commands[item.command]
    p1, p2, p3, p4 = (f(v) for f, v in zip(rule.params, _params(item), strict=True))
    if rule.positioned:
        frame = storage.positioned_frames[item.frame]
        x, y, z = item.x, item.y, _altitude(item.z, storage.altitude_cm)
    else:
        frame = item.frame if storage.unpositioned_frame is None else storage.unpositioned_frame
        if storage.unpositioned_xyz:
            x, y, z = round(float32(item.x)), round(float32(item.y)), float32(item.z)
        else:
            x, y, z = 0, 0, 0.0
    # `current` stays as uploaded: a download reports the vehicle's own current
    # item (PX4 SITL: 1 at its current seq), a matter of the mission state.
    return replace(
        item,
        frame=frame,
        autocontinue=item.autocontinue if storage.autocontinue_kept else 1,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=x,
        y=y,
        z=z,
    )


def _altitude(z: float, in_cm: bool) -> float:
    if not in_cm:
        return float32(z)
    # An int32 of centimetres, from float32 arithmetic, handed back as float32 metres.
    return float32(int(float32(float32(z) * 100.0)) / 100.0)


def home_item(lat: float, lon: float, alt_amsl: float) -> MissionItem:
    """ArduPilot's mission item 0: home, as a waypoint in the global frame."""
    return MissionItem(
        seq=0,
        frame=mavlink.MAV_FRAME_GLOBAL,
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        current=0,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=float(alt_amsl),
    )
