"""Autopilot flavours: how PX4 and ArduCopter differ on the wire.

A vehicle's behaviour (hold, fly the mission, return, land, take off) is the same
for both flavours; what differs is how a mode is spelled in HEARTBEAT.custom_mode
and DO_SET_MODE, and a handful of protocol habits (home at mission seq 0, legacy
MISSION_REQUEST, streams off until asked, arming checks, PX4's UDP peer lock,
repeated MISSION_ITEM_REACHED, two-step gripper ACK, battery rounding, what is
reported reached, how an upload in flight takes effect, gripper and battery
habits; the ArduPilot values are what ArduCopter SITL does). This module holds those
differences as data so that the rest of the stub never branches on a name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.battery import SITL_COPTER_PACK, BatteryPack
from sim_stub.readback import ARDUCOPTER_STORAGE, PX4_STORAGE, MissionStorage

__all__ = ["ARDUPILOT", "PX4", "Behaviour", "Flavour", "flavour_named"]


class Behaviour(Enum):
    """What the vehicle does in a mode, independent of the autopilot's mode names."""

    MANUAL = "manual"  # no pilot input in a stub: holds position in the air
    HOLD = "hold"
    GUIDED = "guided"  # hold, or fly to a commanded target (DO_REPOSITION)
    MISSION = "mission"
    TAKEOFF = "takeoff"
    RTL = "rtl"
    LAND = "land"


def _px4(main: int, sub: int = 0) -> int:
    # PX4 packs (main, sub) into custom_mode as bytes 2 and 3 (px4_custom_mode.h).
    return (main << 16) | (sub << 24)


# PX4 main modes: 1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO, 6 OFFBOARD, 7 STABILIZED;
# AUTO sub modes: 1 READY, 2 TAKEOFF, 3 LOITER, 4 MISSION, 5 RTL, 6 LAND.
_PX4_MODES: dict[int, tuple[str, Behaviour]] = {
    _px4(1): ("MANUAL", Behaviour.MANUAL),
    _px4(2): ("ALTCTL", Behaviour.MANUAL),
    _px4(3): ("POSCTL", Behaviour.MANUAL),
    _px4(7): ("STABILIZED", Behaviour.MANUAL),
    _px4(4, 1): ("AUTO.READY", Behaviour.HOLD),
    _px4(4, 2): ("AUTO.TAKEOFF", Behaviour.TAKEOFF),
    _px4(4, 3): ("AUTO.LOITER", Behaviour.HOLD),
    _px4(4, 4): ("AUTO.MISSION", Behaviour.MISSION),
    _px4(4, 5): ("AUTO.RTL", Behaviour.RTL),
    _px4(4, 6): ("AUTO.LAND", Behaviour.LAND),
}

# ArduCopter mode numbers (ArduCopter/mode.h).
_COPTER_MODES: dict[int, tuple[str, Behaviour]] = {
    0: ("STABILIZE", Behaviour.MANUAL),
    2: ("ALT_HOLD", Behaviour.MANUAL),
    3: ("AUTO", Behaviour.MISSION),
    4: ("GUIDED", Behaviour.GUIDED),
    5: ("LOITER", Behaviour.HOLD),
    6: ("RTL", Behaviour.RTL),
    9: ("LAND", Behaviour.LAND),
    17: ("BRAKE", Behaviour.HOLD),
}


@dataclass(frozen=True)
class Flavour:
    """Wire habits of one autopilot family.

    Attributes
    ----------
    name : str
        ``"px4"`` or ``"ardupilot"``.
    autopilot : int
        HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 or MAV_AUTOPILOT_ARDUPILOTMEGA).
    modes : dict
        custom_mode -> (name, behaviour) of every mode DO_SET_MODE may select.
    boot_mode : int
        custom_mode after boot.
    mode_for : dict
        The custom_mode the vehicle switches to by itself for a behaviour
        (failsafe landing, end of take-off, MISSION_START).
    home_in_mission : bool
        ArduPilot keeps home as mission item 0: an uploaded item 0 is ignored and
        a download returns the vehicle's home there.
    legacy_item_request : bool
        ArduPilot asks for upload items with MISSION_REQUEST even when the client
        sends MISSION_ITEM_INT.
    mission_storage : MissionStorage
        How mission items are stored, hence what a download hands back (frames,
        params kept or dropped, centimetre altitudes) and which items are
        refused (:mod:`sim_stub.readback`).
    streams_by_default : bool
        PX4 streams telemetry at once; ArduPilot only once a client asks with
        SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM (heartbeats always flow).
    needs_position_to_arm : frozenset of Behaviour
        Behaviours in which arming waits for the position estimate that exists
        only some seconds after boot (mode changes are allowed before it, so
        that a client sees the arming refusal and its STATUSTEXT).
    armable : frozenset of Behaviour
        Behaviours in which the vehicle may be armed at all.
    auto_disarm : bool
        An armed vehicle left on the ground disarms itself after a delay.
    takeoff_alt_is_amsl : bool
        PX4's NAV_TAKEOFF command takes param7 as altitude AMSL; ArduCopter's as
        altitude above home.
    refusal_result : int
        MAV_RESULT of a command refused by a check (PX4: DENIED, ArduPilot: FAILED).
    mission_start_needs_arm : bool
        ArduPilot refuses MISSION_START while disarmed; PX4 accepts it.
    locks_first_peer : bool
        PX4 answers only the first address that talks to its UDP link, for the
        whole run (it still executes what others send).
    reached_repeats : int
        PX4 sends each MISSION_ITEM_REACHED this many more times, 1 s apart
        (wall-clock here, like the telemetry rates), until the next item is
        reached or a mission is loaded.
    gripper_delay_s : float
        PX4 answers a DO_GRIPPER command that moves the gripper with
        COMMAND_ACK IN_PROGRESS, then ACCEPTED this many simulated seconds
        later (0: one ACK at once).
    no_mission_total : int
        MISSION_CURRENT.total while there is no mission (PX4: 65535).
    battery_status_rounding, sys_status_rounding : {"floor", "round", "ceil"}
        How battery_remaining (%) is made an integer in BATTERY_STATUS and in
        SYS_STATUS (PX4 rounds one and ceils the other: 50 vs 51).
    reports_do_reached : bool
        PX4 sends MISSION_ITEM_REACHED for every item; ArduPilot for NAV items
        only (never for DO_GRIPPER, DO_CHANGE_SPEED, ...).
    item_names : dict
        Command -> name in ArduPilot's "Mission: 3 Gripper" STATUSTEXT, sent as
        each item starts (with "Reached command #N" for waypoints reached).
        Empty: no such texts (PX4).
    mission_retry_s, mission_give_up_s : float
        An upload's re-request period, and the silence after which the vehicle
        abandons it (PX4 mavlink_mission.h: MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
        250 ms, MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT 5 s; ArduPilot 1 s and 8 s).
        None: after five re-requests.
    atomic_upload : bool
        PX4 replaces the mission when an upload is complete and starts it from
        the first item. ArduPilot writes each item as it arrives and keeps the
        current index; while it flies a waypoint in AUTO, every item written
        restarts the current item ("Auto mission changed, restarted command"),
        so a DO item that now sits at the current index runs at once.
    copter_reposition : bool
        DO_REPOSITION as ArduCopter takes it: COMMAND_INT only, z in the
        command's frame, and outside GUIDED only with the change-mode flag
        (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), which switches to GUIDED.
        PX4 repositions from any mode, z always AMSL.
    takeoff_item_required : bool
        ArduCopter refuses AUTO armed on the ground unless the next NAV item
        is a NAV_TAKEOFF ("Auto: Missing Takeoff Cmd").
    disarm_resets_mission : bool
        ArduCopter resets the mission on every disarm: after a mission's
        NAV_LAND the land detector disarms before the item completes (no
        MISSION_ITEM_REACHED for it) and, in AUTO, the mission starts over at
        item 1 ("Mission: 1 Takeoff") without moving.
    refills_on_ground : bool
        PX4 stub vehicles get a fresh battery and payload after ``turnaround_s``
        disarmed at home. ArduPilot ones never refill by themselves: the
        battery comes back with MAV_CMD_BATTERY_RESET, the kits with a
        DO_GRIPPER grab command (or the stub's refill API).
    battery_reset : bool
        MAV_CMD_BATTERY_RESET is supported (ArduPilot; PX4 answers UNSUPPORTED).
    set_current_command : bool
        MAV_CMD_DO_SET_MISSION_CURRENT is supported (ArduPilot; PX4 SIH SITL
        answers UNSUPPORTED, seen; the MISSION_SET_CURRENT message is taken by both).
    servo_gripper : bool
        ArduPilot's servo gripper reports its state in STATUSTEXT ("Gripper
        load releasing", then "... released" once the servo has moved) and a
        mission's DO_GRIPPER says "Gripper Released" / "Gripper Grabbed"; the
        stub's own "Payload released, N left" is not sent.
    signing : bool
        MAVLink 2 signing with SETUP_SIGNING, as ArduPilot does it
        (:mod:`sim_stub.signing`); the PX4 SITL build has none.
    battery : BatteryPack
        The pack a vehicle gets when its VehicleConfig names none.
    disarm_text : str
        STATUSTEXT when the vehicle disarms at touchdown.
    """

    name: str
    autopilot: int
    modes: dict[int, tuple[str, Behaviour]]
    boot_mode: int
    mode_for: dict[Behaviour, int]
    home_in_mission: bool
    legacy_item_request: bool
    mission_storage: MissionStorage
    streams_by_default: bool
    needs_position_to_arm: frozenset[Behaviour] = field(default_factory=frozenset)
    armable: frozenset[Behaviour] = field(default_factory=lambda: frozenset(Behaviour))
    auto_disarm: bool = False
    takeoff_alt_is_amsl: bool = False
    refusal_result: int = mavlink.MAV_RESULT_DENIED
    mission_start_needs_arm: bool = False
    locks_first_peer: bool = False
    reached_repeats: int = 0
    gripper_delay_s: float = 0.0
    no_mission_total: int = 0
    battery_status_rounding: str = "floor"
    sys_status_rounding: str = "floor"
    reports_do_reached: bool = True
    item_names: dict[int, str] = field(default_factory=dict)
    atomic_upload: bool = True
    mission_retry_s: float = 0.25
    mission_give_up_s: float | None = 5.0
    copter_reposition: bool = False
    takeoff_item_required: bool = False
    disarm_resets_mission: bool = False
    refills_on_ground: bool = True
    battery_reset: bool = False
    set_current_command: bool = False
    servo_gripper: bool = False
    signing: bool = False
    battery: BatteryPack = field(default_factory=BatteryPack)
    disarm_text: str = "Landing detected, disarmed"

    @property
    def first_item(self) -> int:
        """Index of the first flyable mission item (1 when home sits at seq 0)."""
        return 1 if self.home_in_mission else 0

    def behaviour(self, custom_mode: int) -> Behaviour:
        return self.modes[custom_mode][1]

    def mode_name(self, custom_mode: int) -> str:
        return self.modes[custom_mode][0]

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        """custom_mode selected by DO_SET_MODE's params 2 (and 3 for PX4's sub mode)."""
        main = int(param2) if math.isfinite(param2) and 0 <= param2 < 256 else -1
        sub = int(param3) if math.isfinite(param3) and 0 <= param3 < 256 else 0
        if self.name == "px4":
            return _px4(main, sub) if main >= 0 else -1
        return main


# AP_Mission::Mission_Command::type() of the commands the stub flies.
_COPTER_ITEM_NAMES = {
    mavlink.MAV_CMD_NAV_WAYPOINT: "WP",
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: "LoitUnlim",
    mavlink.MAV_CMD_NAV_LOITER_TIME: "LoitTime",
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
    mavlink.MAV_CMD_NAV_LAND: "Land",
    mavlink.MAV_CMD_NAV_TAKEOFF: "Takeoff",
    mavlink.MAV_CMD_DO_CHANGE_SPEED: "ChangeSpeed",
    mavlink.MAV_CMD_DO_GRIPPER: "Gripper",
    mavlink.MAV_CMD_DO_SET_SERVO: "SetServo",
}

PX4 = Flavour(
    name="px4",
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    modes=_PX4_MODES,
    boot_mode=_px4(4, 3),
    mode_for={
        Behaviour.HOLD: _px4(4, 3),
        Behaviour.MISSION: _px4(4, 4),
        Behaviour.TAKEOFF: _px4(4, 2),
        Behaviour.RTL: _px4(4, 5),
        Behaviour.LAND: _px4(4, 6),
        Behaviour.GUIDED: _px4(4, 3),
    },
    home_in_mission=False,
    legacy_item_request=False,
    mission_storage=PX4_STORAGE,
    streams_by_default=True,
    takeoff_alt_is_amsl=True,
    # The habits below were seen on PX4 SITL (see uav_bridge.autopilot_habits).
    locks_first_peer=True,
    reached_repeats=10,
    gripper_delay_s=1.0,
    no_mission_total=65535,
    battery_status_rounding="round",
    sys_status_rounding="ceil",
)

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_COPTER_MODES,
    boot_mode=0,
    mode_for={
        Behaviour.HOLD: 5,
        Behaviour.MISSION: 3,
        Behaviour.TAKEOFF: 4,
        Behaviour.RTL: 6,
        Behaviour.LAND: 9,
        Behaviour.GUIDED: 4,
    },
    home_in_mission=True,
    legacy_item_request=True,
    mission_storage=ARDUCOPTER_STORAGE,
    streams_by_default=False,
    needs_position_to_arm=frozenset(
        {Behaviour.GUIDED, Behaviour.HOLD, Behaviour.MISSION, Behaviour.RTL}
    ),
    armable=frozenset({Behaviour.MANUAL, Behaviour.GUIDED, Behaviour.HOLD}),
    auto_disarm=True,
    refusal_result=mavlink.MAV_RESULT_FAILED,
    mission_start_needs_arm=True,
    reports_do_reached=False,
    item_names=_COPTER_ITEM_NAMES,
    atomic_upload=False,
    # ArduPilot re-requests an item after 1 s without it and gives up after 8 s
    # (MissionItemProtocol.cpp: wp_recv_timeout_ms, upload_timeout_ms).
    mission_retry_s=1.0,
    mission_give_up_s=8.0,
    copter_reposition=True,
    takeoff_item_required=True,
    disarm_resets_mission=True,
    refills_on_ground=False,
    battery_reset=True,
    set_current_command=True,
    servo_gripper=True,
    signing=True,
    battery=SITL_COPTER_PACK,
    disarm_text="Disarming motors",
)


def flavour_named(name: str) -> Flavour:
    """The flavour called `name` (``"px4"`` or ``"ardupilot"``)."""
    key = name.strip().lower()
    if key == "px4":
        return PX4
    if key in ("ardupilot", "arducopter", "apm"):
        return ARDUPILOT
    raise ValueError(f"autopilot {name!r} is not one of 'px4', 'ardupilot'")
