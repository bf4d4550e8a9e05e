"""Sanity check of an outgoing mission, before any of it goes on the wire.

Whatever builds a mission (a file, the allocator, a takeover), the last word
before the upload is :func:`check_mission`: every item must be something a
vehicle can be sent and should be flown. It catches what would otherwise fly
or crash the encoder half-way through a transfer:

* fields that MISSION_ITEM_INT cannot carry (a command above 65535, Infinity,
  1e300 in a float32, a coordinate outside int32) and that would raise in
  pymavlink's ``struct.pack`` on the reader thread, mid-transfer;
* command and frame ids that no MAVLink dialect knows (a vehicle answers
  MAV_MISSION_UNSUPPORTED at best);
* positions that are no place on Earth (latitude 214, NaN), altitudes beyond
  sane bounds, items implausibly far from home or the first item (a swapped
  lat/lon, a typo of one digit);
* more items than the protocol (MISSION_COUNT is uint16) or the vehicle holds.

A NaN in params 1-4 is allowed: MAVLink uses it for "unset" (e.g. yaw); so is
an infinite one, which PX4 reads as NaN and ArduPilot refuses by itself.
Latitude and longitude 0, 0 on a NAV item mean "here" to both autopilots (a
takeoff or land in place) and are not a place to check.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_items import FIRST_NON_NAV_COMMAND, MissionItem
from uav_bridge.mission_protocol import MissionError

__all__ = [
    "DEFAULT_LIMITS",
    "MissionCheckError",
    "MissionLimits",
    "check_item",
    "check_mission",
    "has_position",
]

#: Largest finite float32 (MISSION_ITEM_INT params and z are float32).
FLOAT32_MAX = 3.4028234663852886e38
_INT32 = (-(2**31), 2**31 - 1)
_GLOBAL = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_COMMANDS = mavlink.enums["MAV_CMD"]
_FRAMES = mavlink.enums["MAV_FRAME"]
_MISSION_TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)


class MissionCheckError(MissionError, ValueError):
    """An outgoing mission is not sane; nothing of it was sent.

    A :class:`~uav_bridge.mission_protocol.MissionError` like a refused upload,
    so whoever handles one handles this (the agent hands its task back).

    Attributes
    ----------
    item : int or None
        Index of the item at fault (None: the mission as a whole).
    field : str or None
        Its field (``"x"``, ``"command"``...), None for the whole item or mission.
    problem : str
        What is wrong with it, without the place.
    """

    def __init__(
        self,
        message: str,
        *,
        item: int | None = None,
        field: str | None = None,
        problem: str | None = None,
    ):
        super().__init__(message)
        self.item = item
        self.field = field
        self.problem = problem if problem is not None else message


@dataclass(frozen=True)
class MissionLimits:
    """What a sane mission stays within.

    Parameters
    ----------
    max_items : int
        Items a vehicle holds (65535: MISSION_COUNT is a uint16; ArduPilot and
        PX4 hold fewer, which they say with MAV_MISSION_NO_SPACE).
    min_altitude_m, max_altitude_m : float
        Altitude of items in global frames, in their reference (home, AMSL or
        terrain): from below the Dead Sea to above Everest.
    max_distance_km : float
        Largest distance of an item from the reference (the vehicle's home when
        known, else the mission's first positioned item).
    """

    max_items: int = 65535
    min_altitude_m: float = -1000.0
    max_altitude_m: float = 10000.0
    max_distance_km: float = 200.0

    def __post_init__(self) -> None:
        if not 1 <= self.max_items <= 65535:
            raise ValueError(f"max_items must be in 1..65535, got {self.max_items}")
        if not (math.isfinite(self.min_altitude_m) and math.isfinite(self.max_altitude_m)):
            raise ValueError("altitude limits must be finite")
        if self.min_altitude_m >= self.max_altitude_m:
            raise ValueError("min_altitude_m must be below max_altitude_m")
        if not (math.isfinite(self.max_distance_km) and self.max_distance_km > 0):
            raise ValueError(f"max_distance_km must be positive, got {self.max_distance_km}")


DEFAULT_LIMITS = MissionLimits()


def _distance_km(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    # Great circle on a 6371 km sphere: a sanity bound needs no ellipsoid.
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = (
        math.sin((p2 - p1) / 2) ** 2
        + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    )
    return 2 * 6371.0 * math.asin(min(1.0, math.sqrt(a)))


def _command_name(command: int) -> str:
    entry = _COMMANDS.get(command)
    return entry.name if entry is not None else f"command {command}"


def _fail(k: int, item: MissionItem | None, field: str | None, problem: str):
    name = (
        "" if item is None or item.command not in _COMMANDS else f" ({_command_name(item.command)})"
    )
    where = f"mission item {k}{name}" + (f", field {field}" if field else "")
    raise MissionCheckError(f"{where}: {problem}", item=k, field=field, problem=problem)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _float32(value, *, nan_ok: bool, inf_ok: bool = False) -> str | None:
    """Why `value` does not fit a float32 field, or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{value!r} is not a number"
    if math.isnan(value):
        return None if nan_ok else "is NaN (missing)"
    if not math.isfinite(value):
        return None if inf_ok else f"{value!r} is not finite"
    if abs(value) > FLOAT32_MAX:
        return f"{value:g} does not fit a float32"
    return None


def has_position(item: MissionItem) -> bool:
    """Whether `item` names a place: a NAV command in a global frame, not at 0, 0."""
    return (
        item.command < FIRST_NON_NAV_COMMAND
        and item.frame in _GLOBAL
        and (item.x != 0 or item.y != 0)
    )


def check_item(k: int, item: MissionItem, limits: MissionLimits = DEFAULT_LIMITS) -> None:
    """Check one item's fields (not its distance: see :func:`check_mission`).

    Raises
    ------
    MissionCheckError
        Naming item `k` and the field.
    """
    if not isinstance(item, MissionItem):
        _fail(k, None, None, f"not a MissionItem: {item!r}")
    if not _is_int(item.command) or not 0 <= item.command <= 65535:
        _fail(k, None, "command", f"{item.command!r} is not a MAV_CMD (0..65535)")
    if item.command not in _COMMANDS:
        _fail(k, item, "command", f"{item.command} is no known MAV_CMD")
    if not _is_int(item.frame) or item.frame not in _FRAMES:
        _fail(k, item, "frame", f"{item.frame!r} is no known MAV_FRAME")
    for name in ("current", "autocontinue"):
        if getattr(item, name) not in (0, 1):
            _fail(k, item, name, f"{getattr(item, name)!r} must be 0 or 1")
    if item.mission_type not in _MISSION_TYPES:
        _fail(k, item, "mission_type", f"{item.mission_type!r} is no MAV_MISSION_TYPE")
    for n, value in enumerate(item.params, start=1):
        # An infinite param is sent as is: PX4 takes it for NaN (a yaw "unset"),
        # ArduPilot refuses it with MAV_MISSION_INVALID_PARAMn (both seen on SITL).
        if (why := _float32(value, nan_ok=True, inf_ok=True)) is not None:
            _fail(k, item, f"param{n}", why)
    for name in ("x", "y"):
        value = getattr(item, name)
        if not _is_int(value) or not _INT32[0] <= value <= _INT32[1]:
            _fail(k, item, name, f"{value!r} is not an int32")
    positioned = item.command < FIRST_NON_NAV_COMMAND and item.frame in _GLOBAL
    if (why := _float32(item.z, nan_ok=not positioned)) is not None:
        _fail(k, item, "z (altitude)" if positioned else "z", why)
    if not positioned:
        return
    if not -90e7 <= item.x <= 90e7:
        _fail(k, item, "x (latitude)", f"{item.x / 1e7:g} is outside [-90, 90]")
    if not -180e7 <= item.y <= 180e7:
        _fail(k, item, "y (longitude)", f"{item.y / 1e7:g} is outside [-180, 180]")
    if not limits.min_altitude_m <= item.z <= limits.max_altitude_m:
        _fail(
            k,
            item,
            "z (altitude)",
            f"{item.z:g} m is outside [{limits.min_altitude_m:g}, {limits.max_altitude_m:g}] m",
        )


def check_mission(
    items: Sequence[MissionItem],
    *,
    home: Sequence[float] | None = None,
    limits: MissionLimits = DEFAULT_LIMITS,
    home_name: str = "home",
) -> None:
    """Refuse a mission no vehicle should be sent.

    Parameters
    ----------
    items : sequence of MissionItem
        Numbered 0..n-1, in order.
    home : (lat, lon[, alt]) or None
        Where distances are measured from; None (or 0, 0): the first item with a
        position.
    limits : MissionLimits
    home_name : str
        What `home` is, for the message ("the plan's home").

    Raises
    ------
    MissionCheckError
        The first problem, naming the item and the field.
    """
    items = list(items)
    if len(items) > limits.max_items:
        raise MissionCheckError(
            f"mission of {len(items)} items: more than the {limits.max_items} a vehicle holds"
        )
    for k, item in enumerate(items):
        check_item(k, item, limits)
        if item.seq != k:
            _fail(k, item, "seq", f"{item.seq} out of order (expected {k})")
    ref = None
    if home is not None and all(math.isfinite(v) for v in home[:2]) and any(home[:2]):
        ref, what = (float(home[0]), float(home[1])), home_name
    for k, item in enumerate(items):
        if not has_position(item):
            continue
        if ref is None:
            ref, what = (item.lat, item.lon), f"item {k}"
            continue
        d = _distance_km(ref[0], ref[1], item.lat, item.lon)
        if d > limits.max_distance_km:
            _fail(
                k,
                item,
                "x, y (position)",
                f"{item.lat:.7f}, {item.lon:.7f} is {d:.0f} km from {what}, more than the "
                f"{limits.max_distance_km:g} km allowed",
            )
