"""How each autopilot stores mission items, as data: what a download hands back.

Neither autopilot keeps the MISSION_ITEM_INT it was sent. ArduCopter packs an
item into a 15-byte record (a 16-bit p1 and a 12-byte union) and PX4 into a
``mission_item_s``; a download rebuilds the message from that record. The
stub stores items the same way, so that a ground station verifying by download
meets what it meets on a real vehicle. The rules here were read off downloads
from ArduCopter and PX4 SITL (``../shared/sitl``; the tests compare the stub
with SITL item by item) and ArduPilot's ``AP_Mission.cpp``.

This is the stub's own statement of those rules; the ground station side
(``uav_bridge``) keeps its own and the tests hold both to SITL.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ARDUCOPTER_STORAGE", "PX4_STORAGE", "CommandStorage", "MissionStorage"]

Convert = Callable[[float], float]

_FLOAT32_MAX = 3.4028234663852886e38


def float32(value: float) -> float:
    """`value` rounded to the float32 a MAVLink field or a C float holds."""
    if math.isnan(value) or math.isinf(value):
        return value
    if abs(value) > _FLOAT32_MAX:
        return math.copysign(math.inf, value)
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _c_cast(bits: int, signed: bool) -> Convert:
    # (uintN_t)some_float on x86-64: truncate to a 32-bit int, keep the low bits.
    def cast(value: float) -> float:
        if not math.isfinite(value):
            return 0.0
        low = int(float32(value)) % (1 << bits)
        if signed and low >= 1 << (bits - 1):
            low -= 1 << bits
        return float(low)

    return cast


keep = float32
uint8 = _c_cast(8, False)
uint16 = _c_cast(16, False)
int16 = _c_cast(16, True)


def zero(_value: float) -> float:
    return 0.0


def sign(value: float) -> float:
    """ArduPilot's loiter_ccw bit read back: -1 for a negative value, else +1 (NaN too)."""
    return -1.0 if value < 0 else 1.0


def positive(value: float) -> float:
    """A bool stored as ``value > 0``."""
    return 1.0 if value > 0 else 0.0


def signed_uint16(value: float) -> float:
    """ArduPilot's loiter radius: |value| as uint16, its sign as the ccw bit."""
    magnitude = uint16(abs(value))
    return -magnitude if value < 0 else magnitude


def heading(value: float) -> float:
    """PX4's yaw: wrap_2pi(radians(value)) read back in degrees; inf becomes NaN."""
    if not math.isfinite(value):
        return math.nan
    return float32(math.degrees(math.radians(float32(value)) % math.tau))


@dataclass(frozen=True)
class CommandStorage:
    """How one command is stored.

    Attributes
    ----------
    params : tuple of 4 callables
        param1..4 as sent -> as handed back.
    positioned : bool
        ArduPilot: stored with a location (x, y, z kept, z in cm). PX4: accepted
        in a global frame only (else only in MAV_FRAME_MISSION).
    nan_params : frozenset of int
        ArduPilot: the params (1..4) that may be NaN; any other NaN is refused.
    """

    params: tuple[Convert, Convert, Convert, Convert]
    positioned: bool
    nan_params: frozenset[int] = frozenset()


@dataclass(frozen=True)
class MissionStorage:
    """One autopilot's mission storage.

    Attributes
    ----------
    commands : dict
        MAV_CMD -> CommandStorage; any other command is refused (UNSUPPORTED).
    positioned_frames : dict
        Frames a positioned item may use -> the frame it is stored in; any
        other frame is refused (UNSUPPORTED_FRAME).
    unpositioned_frames : frozenset of int or None
        Frames an item without a position may use (None: any; the autopilot
        ignores it). A positioned command in one of these, or an unpositioned
        one outside them, is refused (UNSUPPORTED).
    unpositioned_frame : int or None
        Frame an item without a position is stored in (None: as sent).
    unpositioned_xyz : bool
        Items without a position keep x, y, z as float32 (PX4's params[4..6]);
        else they are stored as 0.
    altitude_cm : bool
        z is stored as whole centimetres (truncated).
    checks_nan : bool
        NaN params outside CommandStorage.nan_params and inf params are refused
        with INVALID_PARAMn (ArduPilot's sanity_check_params).
    autocontinue_kept : bool
        Else it is stored as 1.
    """

    commands: dict[int, CommandStorage]
    positioned_frames: dict[int, int]
    unpositioned_frames: frozenset[int] | None
    unpositioned_frame: int | None
    unpositioned_xyz: bool
    altitude_cm: bool
    checks_nan: bool
    autocontinue_kept: bool


# Commands (MAV_CMD numbers): 16 NAV_WAYPOINT, 17 NAV_LOITER_UNLIM, 19 NAV_LOITER_TIME,
# 20 NAV_RETURN_TO_LAUNCH, 21 NAV_LAND, 22 NAV_TAKEOFF, 178 DO_CHANGE_SPEED,
# 183 DO_SET_SERVO, 211 DO_GRIPPER.
_P4 = frozenset({4})

ARDUCOPTER_STORAGE = MissionStorage(
    commands={
        # Copter keeps only the hold time (p1); SITL (2.7, 5, 0, NaN) -> (2, 0, 0, 0).
        16: CommandStorage((uint16, zero, zero, zero), True, _P4),
        # SITL (1, 2, -33.7, 45) -> (0, 0, -33, 0).
        17: CommandStorage((zero, zero, signed_uint16, zero), True),
        # SITL (5.9, 7, -2, 1) -> (5, 0, -1, 1).
        19: CommandStorage((uint16, zero, sign, positive), True),
        # No storage at all: SITL x/y/z and params -> 0.
        20: CommandStorage((zero, zero, zero, zero), False),
        # SITL param4 NaN -> 1, -30 -> -1; (3, 4, 5, .) -> (3, 0, 0, .).
        21: CommandStorage((uint16, zero, zero, sign), True, _P4),
        # SITL (15, 2, 3, 90) -> (15, 0, 0, 0).
        22: CommandStorage((uint16, zero, zero, zero), True, _P4),
        # SITL (1, 7.5, 50, 9) -> (1, 7.5, 50, 0).
        178: CommandStorage((uint8, keep, keep, zero), False),
        # SITL (9, 1900.6, 3, 4) -> (9, 1900, 0, 0). Stored; the stub has no servos.
        183: CommandStorage((uint8, uint16, zero, zero), False),
        # SITL (1, 1, 5, 6) -> (1, 1, 0, 0).
        211: CommandStorage((uint8, uint8, zero, zero), False),
    },
    # SITL: 0, 2, 5 -> 0; 3, 6 -> 3; 10, 11 -> 10.
    positioned_frames={0: 0, 2: 0, 5: 0, 3: 3, 6: 3, 10: 10, 11: 10},
    unpositioned_frames=None,
    unpositioned_frame=0,  # SITL: DO_GRIPPER in frame 2 or 6 -> 0
    unpositioned_xyz=False,  # SITL: DO_GRIPPER x/y/z (123, 456, 7) -> 0
    altitude_cm=True,  # SITL: 12.345 -> 12.34
    checks_nan=True,  # SITL: DO_GRIPPER param3 NaN -> INVALID_PARAM3
    autocontinue_kept=False,  # SITL: 0 -> 1
)

PX4_STORAGE = MissionStorage(
    commands={
        # SITL (1, 2, 3, 4) -> (1, 2, 0, 3.9999998); yaw -90 -> 270; NaN kept.
        16: CommandStorage((keep, keep, zero, heading), True),
        # SITL (1, 2, -33.7, 45) -> (0, 0, -33.7, 45).
        17: CommandStorage((zero, zero, keep, heading), True),
        # SITL (5.9, 7, -2, 1) -> (5.9, 1, -2, 1).
        19: CommandStorage((keep, positive, keep, positive), True),
        # SITL: MAV_FRAME_MISSION only, (1, 2, 3, 4) kept.
        20: CommandStorage((keep, keep, keep, keep), False),
        # SITL (3, 4, 5, -30) -> (0, 4, 0, 330).
        21: CommandStorage((zero, uint16, zero, heading), True),
        # SITL (15, 2, 3, 90) -> (0, 0, 0, 90).
        22: CommandStorage((zero, zero, zero, heading), True),
        # SITL (1, 7.5, 50, 9) kept.
        178: CommandStorage((keep, keep, keep, keep), False),
        # SITL (1, 1, 5, 6) kept; DO_SET_SERVO (183) is refused (UNSUPPORTED).
        211: CommandStorage((keep, keep, keep, keep), False),
    },
    # SITL: 0, 5 -> 5; 3, 6 -> 6; terrain frames refused.
    positioned_frames={0: 5, 5: 5, 3: 6, 6: 6},
    unpositioned_frames=frozenset({2}),  # SITL: DO_GRIPPER in frame 6 -> UNSUPPORTED
    unpositioned_frame=None,
    unpositioned_xyz=True,  # SITL: x -353632110 -> -353632096 (float32)
    altitude_cm=False,
    checks_nan=False,  # SITL: NaN and inf params accepted
    autocontinue_kept=True,
)
