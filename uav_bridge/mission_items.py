"""Allocator assignments -> MAVLink mission items, for PX4 and ArduPilot.

A Dec-MRTA decision (Ghassemi et al., Sec. III: each robot takes its own edge
of the maximum weight matching, or returns to the depot) becomes a short
mission: take off when on the ground, fly to each assigned victim at the
delivery altitude, release the payload there (MAV_CMD_DO_GRIPPER by default),
and, when the plan says so, fly back to the depot and land. Altitudes are
relative to home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) and positions are WGS84
degrees × 10^7, as MISSION_ITEM_INT carries them.

The two autopilots differ in ways that matter here:

* ArduPilot keeps the home position at seq 0 of every mission (it overwrites
  whatever is uploaded there); PX4 has no home item, so seq 0 is the first
  real item.
* On download neither returns exactly what was uploaded (ArduPilot: other
  frames, unused params 0, integers, centimetres; PX4: INT frames, unused
  params 0, wrapped yaw); :func:`same_mission` compares what each keeps
  (:mod:`uav_bridge.readback`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.readback import READBACK, item_difference, mission_difference

__all__ = [
    "FlightProfile",
    "Mission",
    "MissionItem",
    "ReleaseAction",
    "build_mission",
    "mission_for_decision",
    "same_item",
    "same_mission",
]

AUTOPILOTS = ("px4", "ardupilot")

_GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_LOCAL_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU}
# The *_INT frames and their float spellings mean the same reference.
_FRAME_FAMILY = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
# MAV_CMD values below this are NAV commands (they have a position).
FIRST_NON_NAV_COMMAND = 112


@dataclass(frozen=True)
class MissionItem:
    """One mission item, exactly the fields of MISSION_ITEM_INT.

    For global frames `x` and `y` are latitude and longitude in degrees × 10^7
    and `z` is the altitude in metres in the frame's reference.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @property
    def lat(self) -> float:
        """Latitude in degrees (global frames)."""
        return self.x / 1e7

    @property
    def lon(self) -> float:
        """Longitude in degrees (global frames)."""
        return self.y / 1e7

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @classmethod
    def from_message(cls, msg) -> MissionItem:
        """From a MISSION_ITEM_INT, or a legacy float MISSION_ITEM."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if msg.frame in _GLOBAL_FRAMES:
                x, y = round(x * 1e7), round(y * 1e7)
            elif msg.frame in _LOCAL_FRAMES:
                x, y = round(x * 1e4), round(y * 1e4)
            else:
                x, y = round(x), round(y)
        return cls(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=int(x),
            y=int(y),
            z=msg.z,
            mission_type=getattr(msg, "mission_type", 0),
        )

    def to_message(self, target_system: int, target_component: int):
        """As a MISSION_ITEM_INT addressed to a vehicle."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


def _close(a: float, b: float, tol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        # Without an autopilot to ask, "unset" may be spelled NaN or 0.
        return (math.isnan(a) or a == 0) and (math.isnan(b) or b == 0)
    return abs(a - b) <= tol + 1e-6 * max(abs(a), abs(b))


def _same_encoding(sent: MissionItem, got: MissionItem, tol: float) -> bool:
    if (sent.seq, sent.command, sent.mission_type) != (got.seq, got.command, got.mission_type):
        return False
    if bool(sent.autocontinue) != bool(got.autocontinue):
        return False
    has_position = sent.command < FIRST_NON_NAV_COMMAND
    if has_position and _FRAME_FAMILY.get(sent.frame, sent.frame) != _FRAME_FAMILY.get(
        got.frame, got.frame
    ):
        return False
    if not all(_close(a, b, tol) for a, b in zip(sent.params, got.params, strict=True)):
        return False
    return abs(sent.x - got.x) <= 1 and abs(sent.y - got.y) <= 1 and _close(sent.z, got.z, 0.011)


def same_item(
    sent: MissionItem, got: MissionItem, *, tol: float = 1e-3, autopilot: str | None = None
) -> bool:
    """Whether a downloaded item is the one uploaded, as the autopilot keeps it.

    With `autopilot` (``"px4"`` or ``"ardupilot"``) the comparison follows that
    autopilot's readback table (:func:`uav_bridge.readback.item_difference`):
    only what it keeps is compared. Without one (a file round trip, or a
    ``"generic"`` vehicle) every field is compared up to re-encoding: frames by
    meaning (GLOBAL_RELATIVE_ALT_INT equals GLOBAL_RELATIVE_ALT), the frame of
    commands without a position ignored, params within `tol` with NaN equal to
    0, `z` within 1 cm and latitude/longitude to 1e-7 degrees; `current` is
    never compared.
    """
    if autopilot in READBACK:
        return item_difference(sent, got, autopilot, tol=tol) is None
    return _same_encoding(sent, got, tol)


def same_mission(
    sent: Sequence[MissionItem], got: Sequence[MissionItem], *, autopilot: str = "px4"
) -> str | None:
    """``None`` if `got` is `sent` item by item, else a description of the first difference.

    The items are compared as `autopilot` keeps them
    (:func:`uav_bridge.readback.mission_difference`); the description names the
    item, its command and the field. With ``autopilot="ardupilot"`` seq 0
    (home, which ArduPilot rewrites) is not compared. Any other autopilot name
    (``"generic"``) compares every field, as :func:`same_item` does without one.
    """
    if autopilot in READBACK:
        return mission_difference(sent, got, autopilot)
    if len(sent) != len(got):
        return f"vehicle holds {len(got)} items, {len(sent)} were uploaded"
    for a, b in zip(sent, got, strict=True):
        if not _same_encoding(a, b, 1e-3):
            return f"item {a.seq} differs: uploaded {a}, vehicle holds {b}"
    return None


# ----------------------------------------------------------------------------- building


@dataclass(frozen=True)
class ReleaseAction:
    """The mission item that drops the payload at a victim.

    Defaults to MAV_CMD_DO_GRIPPER(instance 1, GRIPPER_ACTION_RELEASE). Any
    non-NAV command works, e.g. ``ReleaseAction(mavlink.MAV_CMD_DO_SET_SERVO,
    (9, 1900, 0, 0))`` for a servo-driven hook.
    """

    command: int = mavlink.MAV_CMD_DO_GRIPPER
    params: tuple[float, float, float, float] = (1.0, mavlink.GRIPPER_ACTION_RELEASE, 0.0, 0.0)

    def __post_init__(self) -> None:
        if len(self.params) != 4:
            raise ValueError(f"release params must be 4 numbers, got {self.params!r}")
        if self.command < FIRST_NON_NAV_COMMAND:
            raise ValueError(
                f"release command {self.command} is a NAV command; use a DO command "
                "(e.g. MAV_CMD_DO_GRIPPER=211, MAV_CMD_DO_SET_SERVO=183)"
            )


@dataclass(frozen=True)
class FlightProfile:
    """Altitudes and tolerances of the missions the bridge builds.

    Parameters
    ----------
    cruise_alt_m : float, default 30
        Transit altitude above home (also the take-off altitude).
    delivery_alt_m : float, default 10
        Altitude above home of the waypoint over a victim.
    acceptance_radius_m : float, default 5
        Radius within which a waypoint counts as reached.
    hold_s : float, default 0
        Seconds to hold over a victim before releasing.
    release : ReleaseAction
        The payload release item.
    """

    cruise_alt_m: float = 30.0
    delivery_alt_m: float = 10.0
    acceptance_radius_m: float = 5.0
    hold_s: float = 0.0
    release: ReleaseAction = field(default_factory=ReleaseAction)

    def __post_init__(self) -> None:
        for name in ("cruise_alt_m", "delivery_alt_m", "acceptance_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ValueError(f"hold_s must be >= 0, got {self.hold_s}")


@dataclass(frozen=True)
class Mission:
    """Mission items and where in them the payload is released.

    Attributes
    ----------
    items : tuple of MissionItem
        In upload order, seq 0.. (ArduPilot: seq 0 is home).
    release_seq : dict
        Sequence number of each release item -> the task id it delivers. The
        vehicle's MISSION_ITEM_REACHED for that seq means the task is done.
    autopilot : str
    """

    items: tuple[MissionItem, ...]
    release_seq: dict[int, object]
    autopilot: str

    def __len__(self) -> int:
        return len(self.items)

    def release_of(self, task: object) -> int:
        """Sequence number of the release item of `task`."""
        return next(s for s, tid in self.release_seq.items() if tid == task)


def _wire(lat: float, lon: float) -> tuple[int, int]:
    return round(lat * 1e7), round(lon * 1e7)


def _check_position(pos: Sequence[float], where: str) -> tuple[float, float]:
    from mission.geodesy import check_lat_lon

    if len(pos) < 2:
        raise ValueError(f"{where}: expected (lat, lon), got {pos!r}")
    lat, lon = float(pos[0]), float(pos[1])
    check_lat_lon(lat, lon, where)
    return lat, lon


def build_mission(
    targets: Sequence[Sequence[float]],
    *,
    autopilot: str,
    depot: Sequence[float],
    task_ids: Sequence[object] | None = None,
    position: Sequence[float] | None = None,
    on_ground: bool = True,
    return_to_depot: bool = True,
    home: Sequence[float] | None = None,
    profile: FlightProfile | None = None,
) -> Mission:
    """Build the mission that delivers to `targets` in order.

    Parameters
    ----------
    targets : sequence of (lat, lon)
        Victims in visiting order (WGS84 degrees). Empty: go back to the depot.
    autopilot : {"px4", "ardupilot"}
    depot : (lat, lon)
        Where the vehicle refills and lands.
    task_ids : sequence, optional
        The task id of each target, for :attr:`Mission.release_seq`
        (default 0, 1, ...).
    position : (lat, lon), optional
        The vehicle's position, for the take-off item (default: the depot).
    on_ground : bool, default True
        Start with a take-off (MAV_CMD_NAV_TAKEOFF to the cruise altitude).
    return_to_depot : bool, default True
        End with a waypoint over the depot and MAV_CMD_NAV_LAND there.
        ``False`` ends at the last victim (the next decision extends the plan).
    home : (lat, lon[, alt_m]), optional
        ArduPilot's seq-0 home item (default: the depot, altitude 0).
    profile : FlightProfile, optional

    Returns
    -------
    Mission
    """
    if autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
    profile = profile or FlightProfile()
    depot_ll = _check_position(depot, "depot")
    points = [_check_position(t, f"target {k}") for k, t in enumerate(targets)]
    ids = list(range(len(points))) if task_ids is None else list(task_ids)
    if len(ids) != len(points):
        raise ValueError(f"task_ids has {len(ids)} entries for {len(points)} targets")
    start = _check_position(position, "position") if position is not None else depot_ll

    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    raw: list[MissionItem] = []
    if autopilot == "ardupilot":
        h = list(home) if home is not None else [*depot_ll, 0.0]
        h_lat, h_lon = _check_position(h, "home")
        raw.append(
            MissionItem(
                0,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                *(0, 1),
                *(0.0, 0.0, 0.0, 0.0),
                *_wire(h_lat, h_lon),
                float(h[2]) if len(h) > 2 else 0.0,
            )
        )
    if on_ground and (points or not return_to_depot):
        raw.append(
            MissionItem(
                0,
                rel,
                mavlink.MAV_CMD_NAV_TAKEOFF,
                *(0, 1),
                *(0.0, 0.0, 0.0, float("nan")),
                *_wire(*start),
                profile.cruise_alt_m,
            )
        )
    release_at: list[tuple[int, object]] = []
    for point, task_id in zip(points, ids, strict=True):
        raw.append(
            MissionItem(
                0,
                rel,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                *(0, 1),
                *(profile.hold_s, profile.acceptance_radius_m, 0.0, float("nan")),
                *_wire(*point),
                profile.delivery_alt_m,
            )
        )
        release_at.append((len(raw), task_id))
        raw.append(
            MissionItem(
                0,
                mavlink.MAV_FRAME_MISSION,
                profile.release.command,
                *(0, 1),
                *(float(p) for p in profile.release.params),
            )
        )
    if return_to_depot and not (on_ground and not points):
        raw.append(
            MissionItem(
                0,
                rel,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                *(0, 1),
                *(0.0, profile.acceptance_radius_m, 0.0, float("nan")),
                *_wire(*depot_ll),
                profile.cruise_alt_m,
            )
        )
        raw.append(
            MissionItem(
                0,
                rel,
                mavlink.MAV_CMD_NAV_LAND,
                *(0, 1),
                *(0.0, 0.0, 0.0, float("nan")),
                *_wire(*depot_ll),
                0.0,
            )
        )
    items = tuple(replace(item, seq=k) for k, item in enumerate(raw))
    return Mission(items, dict(release_at), autopilot)


def mission_for_decision(
    decision,
    tasks,
    frame,
    *,
    autopilot: str,
    position_km: Sequence[float] | None = None,
    on_ground: bool = True,
    return_to_depot: bool = True,
    profile: FlightProfile | None = None,
) -> Mission:
    """The mission that flies one allocator :class:`~allocator.Decision`.

    Parameters
    ----------
    decision : allocator.Decision
        ``task_id`` None means back to the depot.
    tasks : allocator.Tasks
        The tasks the decision was taken on (positions in the local frame, km).
    frame : mission.geodesy.LocalFrame
        The depot-centred frame; its origin is the depot.
    autopilot : {"px4", "ardupilot"}
    position_km : (x, y), optional
        The vehicle's position in the local frame, for the take-off item.
    on_ground, return_to_depot, profile
        As in :func:`build_mission`. With ``return_to_depot=True`` the
        vehicle comes home after the delivery unless told otherwise by the
        next decision.
    """
    depot_lat, depot_lon = frame.lat, frame.lon
    targets: list[tuple[float, float]] = []
    ids: list[object] = []
    if decision.task_id is not None:
        where = np.flatnonzero(np.asarray(tasks.ids) == decision.task_id)
        if where.size == 0:
            raise ValueError(f"decision names task {decision.task_id}, which is not in tasks")
        x, y = tasks.position[where[0]]
        lat, lon = frame.to_wgs84(x, y)
        targets.append((float(lat), float(lon)))
        ids.append(decision.task_id)
    position = None
    if position_km is not None:
        lat, lon = frame.to_wgs84(position_km[0], position_km[1])
        position = (float(lat), float(lon))
    return build_mission(
        targets,
        task_ids=ids,
        autopilot=autopilot,
        depot=(depot_lat, depot_lon),
        position=position,
        on_ground=on_ground,
        return_to_depot=return_to_depot,
        profile=profile,
    )
