"""COMMAND_LONG / COMMAND_INT handling of a stub vehicle, with COMMAND_ACK.

Each handler returns a MAV_RESULT and refuses what a real autopilot refuses:
arming with an empty battery, in a mode that cannot be armed (ArduPilot: AUTO,
RTL, LAND) or before the position estimate exists (ArduPilot, GUIDED and the
other position modes; STATUSTEXT "PreArm: Need Position Estimate"),
disarming in flight, taking off disarmed, MISSION_START with no mission (and,
on ArduPilot, while disarmed; PX4 arms for it, as PX4 SITL does), releasing a
kit with none left, unknown modes, and commands the stub does not implement
(MAV_RESULT_UNSUPPORTED).
A PX4 DO_GRIPPER that moves the gripper is answered IN_PROGRESS, then ACCEPTED
``Flavour.gripper_delay_s`` simulated seconds later, and a DO_GRIPPER in
between TEMPORARILY_REJECTED, as PX4 SITL does.

ArduPilot habits, as ArduCopter SITL shows them: AUTO (DO_SET_MODE or
MISSION_START) armed on the ground is refused unless the next NAV item is a
take-off ("Auto: Missing Takeoff Cmd"); DO_REPOSITION is a COMMAND_INT only,
refused (DENIED) outside GUIDED without the change-mode flag, and with it
switches to GUIDED, which stops the mission; MAV_CMD_BATTERY_RESET sets the
battery (param1 battery mask, param2 percent, clamped to 0..100). A DO_GRIPPER
grab command loads a full set of kits (both flavours).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import Behaviour

if TYPE_CHECKING:
    from sim_stub.vehicle import Vehicle

__all__ = ["Command", "Later", "handle_command"]

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
_FORCE = 21196  # param2 magic of COMPONENT_ARM_DISARM that skips the checks
_RELATIVE_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}

_GLOBAL_INT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}


@dataclass(frozen=True)
class Command:
    """A command with COMMAND_LONG's seven params (COMMAND_INT x/y in degrees)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None = None  # COMMAND_INT's frame; None for COMMAND_LONG

    @classmethod
    def from_message(cls, msg) -> Command:
        if msg.get_type() == "COMMAND_INT":
            scale = 1e-7 if msg.frame in _GLOBAL_INT_FRAMES else 1.0
            params = (msg.param1, msg.param2, msg.param3, msg.param4,
                      msg.x * scale, msg.y * scale, msg.z)  # fmt: skip
            return cls(int(msg.command), tuple(float(p) for p in params), int(msg.frame))
        params = (msg.param1, msg.param2, msg.param3, msg.param4,
                  msg.param5, msg.param6, msg.param7)  # fmt: skip
        return cls(int(msg.command), tuple(float(p) for p in params))


@dataclass(frozen=True)
class Later:
    """A handler's final result, due `sim_s` simulated seconds after IN_PROGRESS."""

    result: int
    sim_s: float


def _int(value: float, default: int = 0) -> int:
    """A command param as an integer; NaN (MAVSDK's "unused") gives `default`."""
    return int(value) if math.isfinite(value) and abs(value) < 2**31 else default


def handle_command(v: Vehicle, msg, now: float) -> None:
    """Execute a COMMAND_LONG or COMMAND_INT and answer with COMMAND_ACK."""
    cmd = Command.from_message(msg)
    handler = _HANDLERS.get(cmd.command)
    after = None
    if handler is None:
        result = UNSUPPORTED
    else:
        try:
            result, after = handler(v, cmd, now)
        except Exception:
            # A command this stub cannot make sense of is refused, never left unanswered.
            result = FAILED
    sender = (msg.get_srcSystem(), msg.get_srcComponent())
    # PX4 marks IN_PROGRESS with progress 255 ("unknown"), as seen on SITL.
    progress = 255 if result == IN_PROGRESS else 0
    v.send(v.mav.command_ack_encode(cmd.command, result, progress, 0, *sender))
    if isinstance(after, Later):
        v.ack_later(after.sim_s, cmd.command, after.result, sender)
    elif after is not None:
        after()


def _refuse(v: Vehicle, text: str) -> tuple[int, None]:
    v.statustext(mavlink.MAV_SEVERITY_CRITICAL, text)
    return v.flavour.refusal_result, None


def _arm(v: Vehicle, behaviour: Behaviour, now: float, *, force: bool = False):
    """Arm to fly in `behaviour`; None, or the refusal a disarmed vehicle gives."""
    f = v.flight
    if not force:
        if f.battery.empty:
            return _refuse(v, "Arming denied: battery empty")
        if behaviour not in v.flavour.armable:
            return _refuse(v, "Arm: Mode not armable")
        if behaviour in v.flavour.needs_position_to_arm and not v.position_ready(now):
            return _refuse(v, "PreArm: Need Position Estimate")
    f.arm()
    v.statustext(mavlink.MAV_SEVERITY_INFO, "Armed")
    return None


def _arm_disarm(v: Vehicle, c: Command, now: float):
    f = v.flight
    force = _int(c.params[1]) == _FORCE
    if c.params[0] >= 0.5:
        if f.armed:
            return ACCEPTED, None
        return _arm(v, f.behaviour, now, force=force) or (ACCEPTED, None)
    if not f.armed:
        return ACCEPTED, None
    if not f.landed and not force:
        return _refuse(v, "Disarming denied: not landed")
    f.disarm()
    if not f.landed:
        f.landed = True  # a forced disarm in the air: the vehicle falls; keep it simple
        f.alt = 0.0
    v.statustext(mavlink.MAV_SEVERITY_INFO, "Disarmed")
    return ACCEPTED, None


def _takeoff(v: Vehicle, c: Command, now: float):
    f = v.flight
    if not f.armed:
        return _refuse(v, "Takeoff denied: disarmed")
    alt = c.params[6]
    if not math.isfinite(alt):
        rel = v.config.takeoff_alt_m
    elif v.flavour.takeoff_alt_is_amsl:
        rel = alt - f.home_alt_amsl
    else:
        rel = alt
    if not v.flavour.takeoff_alt_is_amsl and f.behaviour is not Behaviour.GUIDED:
        return _refuse(v, "Takeoff: mode must be GUIDED")
    f.takeoff(max(rel, 1.0))
    return ACCEPTED, None


def _mission_start(v: Vehicle, c: Command, now: float):
    f = v.flight
    if not f.mission:
        return _refuse(v, "Mission start denied: no mission")
    if v.flavour.mission_start_needs_arm and not f.armed:
        return _refuse(v, "Mission start denied: disarmed")
    # PX4 (commander): "switch to AUTO_MISSION and ARM"; refused as an arm is.
    refused = None if f.armed else _arm(v, Behaviour.MISSION, now)
    if refused:
        return refused
    first = _int(c.params[0])
    if first >= v.flavour.first_item and f.set_current(first):
        pass
    elif f.mission_done:
        f.set_current(v.flavour.first_item)
    if _auto_refused(v):
        return v.flavour.refusal_result, None
    f.set_behaviour(Behaviour.MISSION)
    return ACCEPTED, v.send_mission_current


def _auto_refused(v: Vehicle) -> bool:
    """ArduCopter's AUTO init check; True (and the reason said) when it fails."""
    f = v.flight
    if not (v.flavour.takeoff_item_required and f.armed and f.landed):
        return False
    if f.behaviour is Behaviour.MISSION or f.takeoff_next():
        return False
    v.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Auto: Missing Takeoff Cmd")
    v.statustext(mavlink.MAV_SEVERITY_WARNING, "Mode change to AUTO failed: init failed")
    return True


def _rtl(v: Vehicle, c: Command, now: float):
    v.flight.set_behaviour(Behaviour.RTL)
    return ACCEPTED, None


def _land(v: Vehicle, c: Command, now: float):
    v.flight.set_behaviour(Behaviour.LAND)
    return ACCEPTED, None


def _set_mode(v: Vehicle, c: Command, now: float):
    base = _int(c.params[0])
    if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return _refuse(v, "Mode change denied: only custom modes are supported")
    custom = v.flavour.custom_mode_from_command(c.params[1], c.params[2])
    if custom not in v.flavour.modes:
        return _refuse(v, f"Mode change denied: unknown mode {custom}")
    behaviour = v.flavour.behaviour(custom)
    if behaviour is Behaviour.MISSION and _auto_refused(v):
        return v.flavour.refusal_result, None
    if behaviour is Behaviour.TAKEOFF and v.flight.behaviour is not Behaviour.TAKEOFF:
        v.flight.takeoff(v.config.takeoff_alt_m)
    v.flight.set_mode(custom)
    return ACCEPTED, v.send_heartbeat


def _gripper(v: Vehicle, c: Command, now: float):
    # Every RELEASE drops one kit (the stub's gripper is a dispenser); the
    # ACKs follow PX4: IN_PROGRESS then ACCEPTED when the gripper moves,
    # one ACCEPTED when it is already open (RELEASE) or closed (GRAB), and
    # TEMPORARILY_REJECTED for one that comes while the gripper moves.
    if v.ack_pending(mavlink.MAV_CMD_DO_GRIPPER):
        return TEMPORARILY_REJECTED, None
    action = c.params[1]
    if action == mavlink.GRIPPER_ACTION_RELEASE:
        if not v.flight.release(None):
            return FAILED, None
        moves, v.gripper_open = not v.gripper_open, True
    elif action == mavlink.GRIPPER_ACTION_GRAB:
        v.flight.grab(None)  # kits loaded (the depot's reload)
        moves, v.gripper_open = v.gripper_open, False
    else:
        return DENIED, None
    if moves and v.flavour.gripper_delay_s > 0:
        return IN_PROGRESS, Later(ACCEPTED, v.flavour.gripper_delay_s)
    return ACCEPTED, None


def _battery_reset(v: Vehicle, c: Command, now: float):
    if not v.flavour.battery_reset:
        return UNSUPPORTED, None
    percent = c.params[1]
    if not math.isfinite(percent):
        return FAILED, None
    if _int(c.params[0]) & 1:  # the stub has one battery: bit 0 of the mask
        v.flight.reset_battery(min(max(percent, 0.0), 100.0) / 100.0)
    return ACCEPTED, None


def _set_current(v: Vehicle, c: Command, now: float):
    if not v.flavour.set_current_command:
        return UNSUPPORTED, None
    seq = _int(c.params[0], -1)
    if not v.flight.set_current(seq):
        return _refuse(v, f"Set current denied: no mission item {seq}")
    return ACCEPTED, v.send_mission_current


def _change_speed(v: Vehicle, c: Command, now: float):
    speed = c.params[1]
    if not (math.isfinite(speed) and speed > 0):
        return ACCEPTED, None  # -1 means "no change"
    v.flight.speed = min(speed, 30.0)
    return ACCEPTED, None


def _set_home(v: Vehicle, c: Command, now: float):
    f = v.flight
    if c.params[0] >= 0.5:
        lat, lon = f.lat_lon
        alt = f.home_alt_amsl + f.alt
    else:
        lat, lon, alt = c.params[4], c.params[5], c.params[6]
        if not (math.isfinite(lat) and -90 <= lat <= 90 and math.isfinite(lon)):
            return DENIED, None
        if abs(lon) > 180 or not math.isfinite(alt):
            return DENIED, None
    f.home_n, f.home_e = f.frame.to_ne(lat, lon)
    f.home_alt_amsl = alt
    return ACCEPTED, v.send_home


def _reposition(v: Vehicle, c: Command, now: float):
    f = v.flight
    copter = v.flavour.copter_reposition
    if copter and c.frame is None:
        return UNSUPPORTED, None  # ArduPilot takes DO_REPOSITION as COMMAND_INT only
    change_mode = _int(c.params[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    if copter and not change_mode and f.behaviour is not Behaviour.GUIDED:
        return DENIED, None
    if not f.armed:
        return _refuse(v, "Reposition denied: disarmed")
    lat, lon, alt = c.params[4], c.params[5], c.params[6]
    if not (math.isfinite(lat) and math.isfinite(lon)):
        lat, lon = f.lat_lon
    if not math.isfinite(alt):
        rel = f.alt
    elif copter and c.frame in _RELATIVE_FRAMES:
        rel = alt
    else:
        rel = alt - f.home_alt_amsl
    f.reposition(lat, lon, max(rel, 1.0))
    return ACCEPTED, None


def _message_interval(v: Vehicle, c: Command, now: float):
    ok = v.streams.set_interval(_int(c.params[0], -1), c.params[1], now)
    return (ACCEPTED if ok else UNSUPPORTED), None


def _get_message_interval(v: Vehicle, c: Command, now: float):
    msg_id = _int(c.params[0], -1)
    return ACCEPTED, lambda: v.send(
        v.mav.message_interval_encode(msg_id, v.streams.interval_us(msg_id))
    )


def _request_message(v: Vehicle, c: Command, now: float):
    msg_id = _int(c.params[0], -1)
    if not v.can_send(msg_id):
        return UNSUPPORTED, None
    return ACCEPTED, lambda: v.send_message(msg_id)


def _capabilities(v: Vehicle, c: Command, now: float):
    return ACCEPTED, v.send_autopilot_version


_HANDLERS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_MISSION_START: _mission_start,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_DO_GRIPPER: _gripper,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _set_current,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mavlink.MAV_CMD_DO_SET_HOME: _set_home,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
    mavlink.MAV_CMD_BATTERY_RESET: _battery_reset,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
}
