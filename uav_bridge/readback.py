"""What PX4 and ArduCopter hand back when a mission is downloaded, and comparing with it.

An autopilot does not store MISSION_ITEM_INT messages: it converts each item
into its own mission record and builds a new message from that record when a
ground station downloads the mission. What it hands back is therefore not what
was sent: unused params come back as 0, some are stored as small integers or as
a sign only, frames are re-spelled and ArduPilot keeps altitudes in
centimetres. A verify-by-download that compared bytes would fail on every real
vehicle, and one that compared nothing would miss a wrong waypoint.

This module holds one table per autopilot (:data:`READBACK`): for each command,
how the readback treats each of the four params, whether the position is kept,
and how frames and altitudes are normalized. :func:`expected_readback` applies
it to an uploaded item, and :func:`item_difference` compares a downloaded item
with that expectation on what the autopilot keeps: the command, the position
(x/y to 1e-7 degrees, z to 1 cm), the frame by meaning, and the params the
command uses. Params an autopilot drops are not compared.

Sources: ArduPilot ``libraries/AP_Mission/AP_Mission.cpp``
(``mavlink_int_to_mission_cmd``, ``mission_cmd_to_mavlink_int``,
``stored_in_location``, ``sanity_check_params``), PX4
``src/modules/mavlink/mavlink_mission.cpp`` (``parse_mavlink_mission_item``,
``format_mavlink_mission_item``), and downloads from the SITL builds in
``../shared/sitl`` (ArduCopter master of July 2025, PX4 main of March 2026);
``tests/test_sitl_mission.py`` checks every row against them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from uav_bridge.mission_items import MissionItem

__all__ = [
    "READBACK",
    "CommandReadback",
    "Keep",
    "ParamRule",
    "Readback",
    "expected_readback",
    "item_difference",
    "mission_difference",
]


class Keep(Enum):
    """How a readback treats one param."""

    EXACT = "kept (float32)"
    INTEGER = "stored as an integer (truncated, wrapped to its width)"
    SIGNED_MAGNITUDE = "magnitude stored as an integer, sign kept"
    SIGN = "sign only: -1 if negative, else +1 (NaN: +1)"
    FLAG = "flag only: 1 if positive, else 0"
    ANGLE = "angle in degrees wrapped to [0, 360) (NaN stays NaN)"
    DROPPED = "dropped: comes back 0"
    UNKNOWN = "command not in the table: not compared"


def _f32(value: float) -> float:
    with np.errstate(over="ignore"):
        return float(np.float32(value))


def _c_integer(value: float, bits: int, signed: bool) -> int:
    """A C float -> integer conversion as x86-64 does it (truncate, keep the low bits)."""
    if not math.isfinite(value):
        return 0  # cvttss2si gives INT_MIN, whose low bits are 0
    low = math.trunc(_f32(value)) % (1 << bits)
    return low - (1 << bits) if signed and low >= 1 << (bits - 1) else low


@dataclass(frozen=True)
class ParamRule:
    """One param of one command: what it means and how it comes back.

    Attributes
    ----------
    name : str
        What the param means, for messages ("hold s", "gripper action").
    keep : Keep
    bits, signed : int, bool
        Width of the integer the autopilot stores (``Keep.INTEGER`` and
        ``Keep.SIGNED_MAGNITUDE``).
    """

    name: str
    keep: Keep
    bits: int = 0
    signed: bool = False

    @property
    def compared(self) -> bool:
        """Whether a verify compares this param (the autopilot keeps something of it)."""
        return self.keep not in (Keep.DROPPED, Keep.UNKNOWN)

    def back(self, value: float) -> float:
        """What the autopilot hands back for `value`."""
        keep = self.keep
        if keep is Keep.EXACT or keep is Keep.UNKNOWN:
            return _f32(value)
        if keep is Keep.DROPPED:
            return 0.0
        if keep is Keep.INTEGER:
            return float(_c_integer(value, self.bits, self.signed))
        if keep is Keep.SIGNED_MAGNITUDE:
            magnitude = float(_c_integer(abs(value), self.bits, False))
            return -magnitude if value < 0 else magnitude
        if keep is Keep.SIGN:
            return -1.0 if value < 0 else 1.0
        if keep is Keep.FLAG:
            return 1.0 if value > 0 else 0.0
        # Keep.ANGLE: degrees -> radians wrapped to [0, 2 pi) -> degrees; inf becomes NaN.
        if not math.isfinite(value):
            return math.nan
        return _f32(math.degrees(math.radians(_f32(value)) % (2 * math.pi)))


# Short names for the table rows below.
def _x(name: str) -> ParamRule:
    return ParamRule(name, Keep.EXACT)


def _u8(name: str) -> ParamRule:
    return ParamRule(name, Keep.INTEGER, 8)


def _u16(name: str) -> ParamRule:
    return ParamRule(name, Keep.INTEGER, 16)


def _i16(name: str) -> ParamRule:
    return ParamRule(name, Keep.INTEGER, 16, signed=True)


def _0(name: str) -> ParamRule:
    return ParamRule(name, Keep.DROPPED)


def _sign(name: str) -> ParamRule:
    return ParamRule(name, Keep.SIGN)


def _flag(name: str) -> ParamRule:
    return ParamRule(name, Keep.FLAG)


def _yaw(name: str = "yaw deg") -> ParamRule:
    return ParamRule(name, Keep.ANGLE)


_P = ("param1", "param2", "param3", "param4")
_UNKNOWN = tuple(ParamRule(name, Keep.UNKNOWN) for name in _P)
_ALL_EXACT = tuple(_x(name) for name in _P)


@dataclass(frozen=True)
class CommandReadback:
    """How one command comes back.

    Attributes
    ----------
    params : tuple of 4 ParamRule
    position : bool
        x, y, z and the frame are a position the autopilot keeps. ArduPilot:
        the command is stored with a location (``stored_in_location``), others
        come back with x = y = z = 0 and frame 0. PX4: the command is accepted
        only in a global frame; the others only in MAV_FRAME_MISSION, where
        x, y, z are kept as float32 params 5 to 7.
    """

    params: tuple[ParamRule, ParamRule, ParamRule, ParamRule]
    position: bool


def _row(position: bool, *params: ParamRule) -> CommandReadback:
    if len(params) != 4:
        raise ValueError(f"a row needs 4 param rules, got {len(params)}")
    return CommandReadback((params[0], params[1], params[2], params[3]), position)


POSITIONED, UNPOSITIONED = True, False


@dataclass(frozen=True)
class Readback:
    """One autopilot's mission readback.

    Attributes
    ----------
    autopilot : str
    commands : dict
        MAV_CMD -> CommandReadback.
    frames : dict
        Frame of a positioned item as uploaded -> frame handed back.
    unpositioned_frame : int or None
        Frame handed back for items without a position (None: as uploaded).
    unpositioned_xyz_kept : bool
        Items without a position keep x, y, z (as float32); else they come back 0.
    altitude_cm : bool
        z is stored in whole centimetres (truncated) and handed back as float32 metres.
    home_at_seq0 : bool
        Seq 0 is the vehicle's home, rewritten by the vehicle: never compared.
    autocontinue_kept : bool
        Else autocontinue always comes back 1.
    located : frozenset of int
        Commands not in `commands` that still have a position (ArduPilot's
        ``stored_in_location``), for the unknown-command rule.
    refusals : tuple of str
        What this build refuses at upload (documentation: a verify never sees
        those items).
    """

    autopilot: str
    commands: dict[int, CommandReadback]
    frames: dict[int, int]
    unpositioned_frame: int | None
    unpositioned_xyz_kept: bool
    altitude_cm: bool
    home_at_seq0: bool
    autocontinue_kept: bool
    located: frozenset[int] = frozenset()
    refusals: tuple[str, ...] = ()

    def command(self, command: int, frame: int) -> CommandReadback:
        """The row of `command` as uploaded in `frame` (a default row if it has none).

        Unknown commands: ArduPilot compares the command, the position (for
        commands it stores with a location) and the frame only, never the
        params. PX4 copies all seven params of an item in MAV_FRAME_MISSION, so
        there they are compared as kept; in a global frame only the position.
        """
        row = self.commands.get(command)
        if row is not None:
            return row
        if self.unpositioned_xyz_kept:  # PX4
            if frame == mavlink.MAV_FRAME_MISSION:
                return CommandReadback(_ALL_EXACT, position=False)
            return CommandReadback(_UNKNOWN, position=True)
        return CommandReadback(_UNKNOWN, position=command in self.located)

    def altitude(self, z: float) -> float:
        """z as handed back for a positioned item."""
        if not self.altitude_cm:
            return _f32(z)
        # Location.alt = packet.z * 100.0f, an int32 (C truncation), read back / 100.0f.
        cm = math.trunc(_f32(_f32(z) * np.float32(100.0))) if math.isfinite(z) else 0
        return _f32(np.float32(cm) / np.float32(100.0))


# ----------------------------------------------------------------------------- ArduCopter
# AP_Mission.cpp: mavlink_int_to_mission_cmd stores p1 (uint16) and a 12-byte
# content union per command; mission_cmd_to_mavlink_int starts the answer from
# param1..4 = 0, frame = 0, autocontinue = 1 and fills in what was stored.
# "SITL:" = uploaded as MISSION_ITEM_INT -> downloaded with MISSION_REQUEST_INT
# (tests/test_sitl_mission.py::test_readback_table_matches_sitl).
ARDUPILOT = Readback(
    autopilot="ardupilot",
    commands={
        # NAV_WAYPOINT, Copter branch: cmd.p1 = packet.param1; acceptance radius,
        # pass radius and yaw have no storage. SITL: (2.7, 5, 0, NaN) -> (2, 0, 0, 0),
        # hold -1 -> 65535, 70000 -> 4464.
        16: _row(
            POSITIONED,
            _u16("hold s"),
            _0("acceptance radius m"),
            _0("pass radius m"),
            _0("yaw deg"),
        ),
        # NAV_LOITER_UNLIM: p1 = fabsf(param3), loiter_ccw = param3 < 0. SITL: -33.7 -> -33.
        17: _row(
            POSITIONED,
            _0("param1"),
            _0("param2"),
            ParamRule("radius m", Keep.SIGNED_MAGNITUDE, 16),
            _0("yaw deg"),
        ),
        # NAV_LOITER_TIME: p1 = param1, loiter_ccw = param3 < 0 (read back -1/+1),
        # loiter_xtrack = param4 > 0. SITL: (5.9, 7, -2, 1) -> (5, 0, -1, 1).
        19: _row(
            POSITIONED,
            _u16("time s"),
            _0("heading required"),
            _sign("radius direction"),
            _flag("xtrack"),
        ),
        # NAV_RETURN_TO_LAUNCH: no content, not stored_in_location.
        # SITL: (1, 2, 3, 4), x/y/z -> all 0.
        20: _row(UNPOSITIONED, *(_0(name) for name in _P)),
        # NAV_LAND: p1 = param1 (abort alt); loiter_ccw = is_negative(param4) unless
        # NaN, read back as ccw ? -1 : 1. SITL: p4 NaN -> 1, -30 -> -1, 7 -> 1; p2, p3 -> 0.
        21: _row(
            POSITIONED,
            _u16("abort alt m"),
            _0("precision land"),
            _0("param3"),
            _sign("yaw direction"),
        ),
        # NAV_TAKEOFF: p1 = param1 (minimum pitch). SITL: (15, 2, 3, 90) -> (15, 0, 0, 0).
        22: _row(POSITIONED, _u16("pitch deg"), _0("param2"), _0("param3"), _0("yaw deg")),
        # CONDITION_DELAY: float content.delay.seconds. SITL: (3.25, 1, 2, 3) -> (3.25, 0, 0, 0).
        112: _row(UNPOSITIONED, _x("delay s"), _0("param2"), _0("param3"), _0("param4")),
        # DO_JUMP: uint16 target, int16 num_times. SITL: (3, 2.6) -> (3, 2).
        177: _row(
            UNPOSITIONED, _u16("target seq"), _i16("repeat count"), _0("param3"), _0("param4")
        ),
        # DO_CHANGE_SPEED: uint8 speed_type, float target_ms, float throttle_pct.
        # SITL: (1, 7.5, 50, 9) -> (1, 7.5, 50, 0).
        178: _row(UNPOSITIONED, _u8("speed type"), _x("speed m/s"), _x("throttle %"), _0("param4")),
        # DO_SET_SERVO: uint8 channel, uint16 pwm. SITL: (9, 1900.6, 3, 4) -> (9, 1900, 0, 0).
        183: _row(UNPOSITIONED, _u8("servo"), _u16("PWM"), _0("param3"), _0("param4")),
        # DO_GRIPPER: uint8 num, uint8 action. SITL: (1, 1, 5, 6) -> (1, 1, 0, 0);
        # x/y/z (123, 456, 7) -> 0.
        211: _row(UNPOSITIONED, _u8("gripper"), _u8("gripper action"), _0("param3"), _0("param4")),
    },
    # Location.relative_alt / terrain_alt flags; the answer is GLOBAL (0),
    # GLOBAL_RELATIVE_ALT (3) or GLOBAL_TERRAIN_ALT (10).
    # SITL: 6 -> 3, 3 -> 3, 2 -> 0, 5 -> 0, 0 -> 0, 10 -> 10, 11 -> 10.
    frames={0: 0, 2: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10},
    # packet.frame = 0 default. SITL: DO_GRIPPER sent in frame 2 or 6 comes back 0.
    unpositioned_frame=0,
    # Only location commands store x/y/z. SITL: DO_GRIPPER x/y/z -> 0.
    unpositioned_xyz_kept=False,
    # Location.alt is int32 cm (24 bits). SITL: 12.345 -> 12.34.
    altitude_cm=True,
    # read_cmd_from_storage(0) returns AHRS home. SITL: the uploaded seq 0 is replaced.
    home_at_seq0=True,
    # mission_cmd_to_mavlink_int: autocontinue = 1. SITL: 0 -> 1.
    autocontinue_kept=False,
    # stored_in_location() beyond the rows above.
    located=frozenset({18, 30, 31, 82, 84, 85, 92, 94, 179, 189, 191, 201}),
    refusals=(
        "a NaN param other than param4 of NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF, or any inf "
        "param: MAV_MISSION_INVALID_PARAMn (sanity_check_params; SITL)",
        "z NaN or |z| >= 83 km: MAV_MISSION_INVALID_PARAM7 (SITL: 1e6 m)",
        "frames other than 0, 2, 3, 5, 6, 10, 11 for a positioned command: "
        "MAV_MISSION_UNSUPPORTED_FRAME (SITL: LOCAL_NED)",
    ),
)

# ----------------------------------------------------------------------------- PX4
# mavlink_mission.cpp: an item in a global frame becomes a mission_item_s with
# named fields (lat/lon as double, altitude as float); one in MAV_FRAME_MISSION
# keeps its 7 params in float params[7]. format_mavlink_mission_item answers
# positioned items with param1..4 = 0 plus the named fields. "SITL:" as above.
PX4 = Readback(
    autopilot="px4",
    commands={
        # NAV_WAYPOINT: time_inside, acceptance_radius, yaw = wrap_2pi(radians(param4)).
        # SITL: (2.7, 5, 0, NaN) -> (2.7, 5, 0, NaN); (1, 2, 3, 4) -> (1, 2, 0, 3.9999998);
        # yaw -90 -> 270.
        16: _row(POSITIONED, _x("hold s"), _x("acceptance radius m"), _0("pass radius m"), _yaw()),
        # NAV_LOITER_UNLIM: loiter_radius, yaw. SITL: (1, 2, -33.7, 45) -> (0, 0, -33.7, 45).
        17: _row(POSITIONED, _0("param1"), _0("param2"), _x("radius m"), _yaw()),
        # NAV_LOITER_TIME: time_inside, force_heading = param2 > 0, loiter_radius,
        # loiter_exit_xtrack = param4 > 0. SITL: (5.9, 7, -2, 1) -> (5.9, 1, -2, 1).
        19: _row(
            POSITIONED, _x("time s"), _flag("heading required"), _x("radius m"), _flag("xtrack")
        ),
        # NAV_RETURN_TO_LAUNCH: MAV_FRAME_MISSION only (UNSUPPORTED with a position).
        # SITL: (1, 2, 3, 4) kept.
        20: _row(UNPOSITIONED, *_ALL_EXACT),
        # NAV_LAND: "TODO: abort alt param1"; land_precision (uint16), yaw.
        # SITL: (3, 4, 5, -30) -> (0, 4, 0, 330); NaN yaw stays NaN.
        21: _row(POSITIONED, _0("abort alt m"), _u16("precision land"), _0("param3"), _yaw()),
        # NAV_TAKEOFF: the yaw only. SITL: (15, 2, 3, 90) -> (0, 0, 0, 90).
        22: _row(POSITIONED, _0("pitch deg"), _0("param2"), _0("param3"), _yaw()),
        # CONDITION_DELAY: params[] kept. SITL: (3.25, 1, 2, 3) kept.
        112: _row(UNPOSITIONED, _x("delay s"), *_ALL_EXACT[1:]),
        # DO_JUMP: do_jump_mission_index, do_jump_repeat_count (uint16). SITL: (3, 2.6) -> (3, 2).
        177: _row(UNPOSITIONED, _u16("target seq"), _u16("repeat count"), *_ALL_EXACT[2:]),
        # DO_CHANGE_SPEED: params[] kept. SITL: (1, 7.5, 50, 9) kept.
        178: _row(UNPOSITIONED, _x("speed type"), _x("speed m/s"), _x("throttle %"), _x("param4")),
        # DO_GRIPPER: params[] kept. SITL: (1, 1, 5, 6) and x/y/z (123, 456, 7) kept.
        211: _row(UNPOSITIONED, _x("gripper"), _x("gripper action"), *_ALL_EXACT[2:]),
    },
    # MISSION_ITEM_INT mode: altitude_is_relative -> GLOBAL_RELATIVE_ALT_INT,
    # else GLOBAL_INT. SITL: 3 -> 6, 6 -> 6, 0 -> 5, 5 -> 5 (10, 11 refused).
    frames={0: 5, 5: 5, 3: 6, 6: 6},
    # SITL: DO items in frame 2 come back in frame 2.
    unpositioned_frame=None,
    # params[4..6] are float32. SITL: RTL x -353632110 -> -353632096.
    unpositioned_xyz_kept=True,
    # SITL: 12.345 -> 12.345 (float32).
    altitude_cm=False,
    home_at_seq0=False,
    # SITL: 0 -> 0.
    autocontinue_kept=True,
    refusals=(
        "DO_SET_SERVO: MAV_MISSION_UNSUPPORTED (in neither command list; SITL)",
        "NAV commands in MAV_FRAME_MISSION, DO commands and RTL in a global frame: "
        "MAV_MISSION_UNSUPPORTED (SITL)",
        "terrain and local frames: MAV_MISSION_UNSUPPORTED_FRAME (SITL: 10, 11, 1)",
    ),
)

#: Autopilot name -> its readback table.
READBACK: dict[str, Readback] = {"ardupilot": ARDUPILOT, "px4": PX4}


def _table(autopilot: str) -> Readback:
    try:
        return READBACK[autopilot]
    except KeyError:
        known = sorted(READBACK)
        raise ValueError(f"autopilot must be one of {known}, got {autopilot!r}") from None


def expected_readback(item: MissionItem, autopilot: str) -> MissionItem:
    """The item `autopilot` hands back on download after `item` was uploaded.

    Parameters
    ----------
    item : MissionItem
        As uploaded (MISSION_ITEM_INT).
    autopilot : {"px4", "ardupilot"}

    Returns
    -------
    MissionItem
        As a MISSION_ITEM_INT download returns it (``current`` 0). Params of
        commands not in the table come back as sent. ArduPilot's seq 0 is
        the vehicle's home and is returned unchanged.
    """
    table = _table(autopilot)
    if table.home_at_seq0 and item.seq == 0:
        return item
    row = table.command(item.command, item.frame)
    p1, p2, p3, p4 = (rule.back(v) for rule, v in zip(row.params, item.params, strict=True))
    if row.position:
        frame = table.frames.get(item.frame, item.frame)
        x, y, z = item.x, item.y, table.altitude(item.z)
    else:
        frame = item.frame if table.unpositioned_frame is None else table.unpositioned_frame
        if table.unpositioned_xyz_kept:
            x, y, z = round(_f32(item.x)), round(_f32(item.y)), _f32(item.z)
        else:
            x, y, z = 0, 0, 0.0
    return replace(
        item,
        frame=frame,
        current=0,
        autocontinue=item.autocontinue if table.autocontinue_kept else 1,
        param1=p1,
        param2=p2,
        param3=p3,
        param4=p4,
        x=int(x),
        y=int(y),
        z=z,
    )


# The *_INT frames and their float spellings mean the same reference.
_FRAME_MEANING = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def _same_value(expected: float, got: float, tol: float, angle: bool = False) -> bool:
    if math.isnan(expected) or math.isnan(got):
        return math.isnan(expected) and math.isnan(got)
    if angle:
        return abs((expected - got + 180.0) % 360.0 - 180.0) <= tol + 1e-6 * 360.0
    return abs(expected - got) <= tol + 1e-6 * max(abs(expected), abs(got))


def _show(value: float) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def item_difference(
    sent: MissionItem, got: MissionItem, autopilot: str, *, tol: float = 1e-3
) -> str | None:
    """``None`` if `got` is what `autopilot` hands back for `sent`, else the first difference.

    Compares what the autopilot keeps: seq, mission type and command; the frame
    by meaning (GLOBAL_RELATIVE_ALT_INT equals GLOBAL_RELATIVE_ALT) after the
    autopilot's normalization; x/y within 1 (1e-7 degrees) and z within 1 cm
    where a position is kept; each param the command uses within `tol`
    (see :class:`Keep`); autocontinue where it is kept. ``current`` is the
    vehicle's business. A field may hold either the normalized value
    (:func:`expected_readback`) or exactly what was uploaded.

    Returns
    -------
    str or None
        The field, what was uploaded, what the autopilot should hand back and
        what it holds, e.g. ``"param2 (gripper action): uploaded 0, ardupilot
        hands back 0, vehicle holds 1"``.
    """
    table = _table(autopilot)
    want = expected_readback(sent, autopilot)
    row = table.command(sent.command, sent.frame)

    def differs(field: str, uploaded, expected, held) -> str:
        return (
            f"{field}: uploaded {_show(uploaded)}, {autopilot} hands back {_show(expected)}, "
            f"vehicle holds {_show(held)}"
        )

    for field in ("seq", "mission_type", "command"):
        if getattr(sent, field) != getattr(got, field):
            return differs(field, getattr(sent, field), getattr(want, field), getattr(got, field))
    # Each field may also hold exactly what was sent: a build that keeps more
    # than the table says still holds the uploaded mission.
    frame = _FRAME_MEANING.get(got.frame, got.frame)
    if frame not in {_FRAME_MEANING.get(f, f) for f in (want.frame, sent.frame)}:
        return differs("frame", sent.frame, want.frame, got.frame)
    if row.position or table.unpositioned_xyz_kept:
        for name, a, e, g in (
            ("x (latitude)", sent.x, want.x, got.x),
            ("y (longitude)", sent.y, want.y, got.y),
        ):
            if abs(e - g) > 1 and a != g:
                return differs(name, a, e, g)
        if not (_same_value(want.z, got.z, 0.01) or _same_value(sent.z, got.z, 0.01)):
            return differs("z (altitude m)", sent.z, want.z, got.z)
    for k, rule in enumerate(row.params, start=1):
        name = f"param{k}"
        a, e, g = getattr(sent, name), getattr(want, name), getattr(got, name)
        angle = rule.keep is Keep.ANGLE
        if rule.compared and not (
            _same_value(e, g, tol, angle) or _same_value(_f32(a), g, tol, angle)
        ):
            return differs(name if rule.name == name else f"{name} ({rule.name})", a, e, g)
    if table.autocontinue_kept and bool(want.autocontinue) != bool(got.autocontinue):
        return differs("autocontinue", sent.autocontinue, want.autocontinue, got.autocontinue)
    return None


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"command {command}"


def mission_difference(sent, got, autopilot: str) -> str | None:
    """``None`` if the downloaded mission `got` is `sent` as `autopilot` keeps it.

    Else a description of the first difference, naming the item, its command
    and the field. ArduPilot's seq 0 (home, rewritten by the vehicle) is not
    compared.
    """
    table = _table(autopilot)
    if len(sent) != len(got):
        return f"vehicle holds {len(got)} items, {len(sent)} were uploaded"
    skip = 1 if table.home_at_seq0 else 0
    for a, b in zip(sent[skip:], got[skip:], strict=True):
        problem = item_difference(a, b, autopilot)
        if problem:
            return f"item {a.seq} differs ({_command_name(a.command)}): {problem}"
    return None
