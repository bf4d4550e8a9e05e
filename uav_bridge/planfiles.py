"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` text.

Both store positions as float degrees and the float frame spellings
(GLOBAL_RELATIVE_ALT = 3); in memory and on the wire the bridge uses
MISSION_ITEM_INT, so reading maps global frames to their ``*_INT`` twins
(3 -> 6, 0 -> 5, 10 -> 11) and degrees to degrees × 10^7, and writing maps back.
A write followed by a read gives the same items.

* ``.plan``: only SimpleItems are read (ComplexItems such as surveys are
  refused, naming the item); the home position lives in
  ``mission.plannedHomePosition``, never among the items, as QGroundControl
  does for both autopilots. See :func:`items_for_autopilot` for ArduPilot's
  seq-0 home.
* WPL (``.waypoints``, ``.txt``, ``.mission``): the items exactly as listed,
  seq 0 included (Mission Planner puts home there). pymavlink's
  ``mavwp.MAVWPLoader`` reads the files written here to the same items.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.inputfiles import InputFileError, read_text
from uav_bridge.mission_check import MissionCheckError, check_item
from uav_bridge.mission_items import FIRST_NON_NAV_COMMAND, MissionItem

__all__ = [
    "Plan",
    "PlanFileError",
    "check_writable",
    "items_for_autopilot",
    "read_mission_file",
    "read_plan",
    "read_wpl",
    "wpl_text",
    "write_mission_file",
    "write_plan",
    "write_wpl",
]

WPL_HEADER = "QGC WPL 110"
WPL_SUFFIXES = (".waypoints", ".txt", ".mission", ".wpl")

_TO_INT = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_TO_FLOAT = {v: k for k, v in _TO_INT.items()}
_GLOBAL = set(_TO_INT) | set(_TO_FLOAT)
_LOCAL = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU}
#: Items in one mission at most: MISSION_COUNT is a uint16.
MAX_ITEMS = 65535
_FIRMWARE = {"px4": mavlink.MAV_AUTOPILOT_PX4, "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}


@dataclass(frozen=True)
class Plan:
    """A mission read from a file.

    Attributes
    ----------
    items : list of MissionItem
    home : (lat, lon, alt_m) or None
        ``.plan``: plannedHomePosition. WPL: None (home, if any, is item 0).
    autopilot : str or None
        ``"px4"`` / ``"ardupilot"`` from a ``.plan``'s firmwareType, else None.
    """

    items: list[MissionItem]
    home: tuple[float, float, float] | None = None
    autopilot: str | None = None


def _wire_xy(frame: int, x: float, y: float) -> tuple[int, int]:
    if frame in _GLOBAL:
        return round(x * 1e7), round(y * 1e7)
    if frame in _LOCAL:
        return round(x * 1e4), round(y * 1e4)
    return round(x), round(y)


def _file_xy(item: MissionItem) -> tuple[float, float]:
    if item.frame in _GLOBAL:
        return item.x / 1e7, item.y / 1e7
    if item.frame in _LOCAL:
        return item.x / 1e4, item.y / 1e4
    return float(item.x), float(item.y)


class PlanFileError(InputFileError):
    """A mission file that cannot be used (or written); names file, item/line and field."""


def _number(value, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanFileError(f"{where}: expected a number, got {value!r}")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond any float
        text = str(value)
        raise PlanFileError(f"{where}: {text[:12]}... ({len(text)} digits) is too large") from None
    if math.isinf(x):
        raise PlanFileError(f"{where}: {value!r} is not finite")
    return x


def _item(where: str, frame: int, command: int, p: Sequence[float], **fields) -> MissionItem:
    """A MissionItem from a file's float fields (`p`: params 1-7), checked.

    x/y/z of an item that names a place (a NAV command in a global frame) must
    be given; elsewhere a missing (NaN) x/y is 0 (MISSION_ITEM_INT holds
    integers there) and a missing z is 0, as the autopilots store it.
    """
    for name, value in (("command", command), ("frame", frame)):
        if not 0 <= value <= (65535 if name == "command" else 255):
            raise PlanFileError(f"{where}, field {name}: {value} is out of range")
    # RTL is a NAV command whose x/y/z nobody reads.
    positioned = (
        command < FIRST_NON_NAV_COMMAND
        and frame in _GLOBAL
        and command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    )
    names = ("x (latitude)", "y (longitude)", "z (altitude)") if positioned else ("x", "y", "z")
    x, y, z = p[4], p[5], p[6]
    for name, value in zip(names, (x, y, z), strict=True):
        if positioned and math.isnan(value):
            raise PlanFileError(f"{where}, field {name}: missing (null or NaN)")
    x, y = (0.0 if math.isnan(v) else v for v in (x, y))
    if frame in _GLOBAL:
        for name, value, bound in (("x (latitude)", x, 90.0), ("y (longitude)", y, 180.0)):
            if abs(value) > bound:
                raise PlanFileError(
                    f"{where}, field {name}: {value:g} is outside [-{bound:g}, {bound:g}]"
                )
    if not positioned and math.isnan(z):
        z = 0.0  # what both autopilots store for it
    try:
        wx, wy = _wire_xy(frame, x, y)
    except OverflowError:
        raise PlanFileError(f"{where}, field x/y: not finite") from None
    item = MissionItem(
        seq=fields.pop("seq"),
        frame=_TO_INT.get(frame, frame),
        command=command,
        param1=p[0],
        param2=p[1],
        param3=p[2],
        param4=p[3],
        x=wx,
        y=wy,
        z=z,
        **fields,
    )
    try:
        check_item(item.seq, item)
    except MissionCheckError as exc:
        field = f", field {exc.field}" if exc.field else ""
        raise PlanFileError(f"{where}{field}: {exc.problem}") from None
    return item


# ----------------------------------------------------------------------------- .plan


def read_plan(path: str | os.PathLike) -> Plan:
    """Read a QGroundControl ``.plan`` file (SimpleItems only).

    Raises
    ------
    PlanFileError
        A ``ValueError`` naming the file and the item and field at fault (also
        for a file too large, binary or not UTF-8: :func:`mission.inputfiles.read_text`).
    """
    path = Path(path)
    try:
        doc = json.loads(read_text(path, "mission file", PlanFileError))
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise PlanFileError(f"{path}: JSON nested too deeply to be a plan") from None
    except PlanFileError:
        raise
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise PlanFileError(f"{path}: not usable JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanFileError(f"{path}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise PlanFileError(f"{path}: no mission.items list")
    if len(mission["items"]) > MAX_ITEMS:
        raise PlanFileError(
            f"{path}: {len(mission['items'])} mission items, more than the {MAX_ITEMS} "
            "a MAVLink mission holds"
        )
    home = None
    planned = mission.get("plannedHomePosition")
    if planned is not None:
        if not (isinstance(planned, list) and len(planned) == 3):
            raise PlanFileError(f"{path}: mission.plannedHomePosition must be [lat, lon, alt]")
        home = _home(path, planned)
    firmware = mission.get("firmwareType")
    autopilot = {v: k for k, v in _FIRMWARE.items()}.get(firmware)
    items = []
    for k, entry in enumerate(mission["items"]):
        where = f"{path}: mission item {k}"
        if not isinstance(entry, dict):
            raise PlanFileError(f"{where}: expected an object")
        kind = entry.get("type")
        if kind == "ComplexItem":
            raise PlanFileError(
                f"{where} is a ComplexItem ({entry.get('complexItemType', 'unknown')}); "
                "only SimpleItems are supported: convert it to waypoints in QGroundControl"
            )
        if kind != "SimpleItem":
            raise PlanFileError(f"{where}: unknown item type {kind!r}")
        for key in ("command", "frame", "params"):
            if key not in entry:
                raise PlanFileError(f"{where}: missing {key!r}")
        params = entry["params"]
        if not (isinstance(params, list) and len(params) == 7):
            raise PlanFileError(f"{where}: 'params' must be a list of 7 numbers or nulls")
        p = [_number(v, f"{where}, params[{i}]") for i, v in enumerate(params)]
        command, frame = entry["command"], entry["frame"]
        for name, value in (("command", command), ("frame", frame)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise PlanFileError(f"{where}, field {name}: {value!r} is not an integer")
        items.append(
            _item(
                where,
                frame,
                command,
                p,
                seq=k,
                autocontinue=int(bool(entry.get("autoContinue", True))),
            )
        )
    return Plan(items, home, autopilot)


def _home(path: Path, planned: list) -> tuple[float, float, float]:
    where = f"{path}: plannedHomePosition"
    lat, lon, alt = (_number(v, where) for v in planned)
    for name, value, bound in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
        if math.isnan(value) or abs(value) > bound:
            raise PlanFileError(f"{where}: {name} {value!r} is not in [-{bound:g}, {bound:g}]")
    if math.isnan(alt):
        alt = 0.0  # QGroundControl takes the terrain's, and ArduPilot its own home anyway
    return lat, lon, alt


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


def write_plan(
    path: str | os.PathLike,
    items: Sequence[MissionItem],
    *,
    home: Sequence[float] | None = None,
    autopilot: str = "px4",
) -> None:
    """Write `items` as a QGroundControl ``.plan`` (home goes to plannedHomePosition)."""
    if autopilot not in _FIRMWARE:
        raise ValueError(f"autopilot must be one of {sorted(_FIRMWARE)}, got {autopilot!r}")
    if home is None:
        first = next((it for it in items if it.frame in _GLOBAL and (it.x or it.y)), None)
        home = (first.lat, first.lon, 0.0) if first else (0.0, 0.0, 0.0)
    entries = []
    for k, item in enumerate(items):
        x, y = _file_xy(item)
        entries.append(
            {
                "type": "SimpleItem",
                "autoContinue": bool(item.autocontinue),
                "command": item.command,
                "doJumpId": k + 1,
                "frame": _TO_FLOAT.get(item.frame, item.frame),
                "params": [_json_number(float(v)) for v in (*item.params, x, y, item.z)],
            }
        )
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "dec-mrta",
        "mission": {
            "version": 2,
            "firmwareType": _FIRMWARE[autopilot],
            "vehicleType": mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": 15,
            "hoverSpeed": 5,
            "plannedHomePosition": [float(v) for v in (*home[:2], home[2] if len(home) > 2 else 0)],
            "items": entries,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }
    Path(path).write_text(json.dumps(doc, indent=4) + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------- WPL


def read_wpl(path: str | os.PathLike) -> Plan:
    """Read a ``QGC WPL 110`` file.

    Raises
    ------
    PlanFileError
        A ``ValueError`` naming the file, line and field at fault.
    """
    path = Path(path)
    lines = read_text(path, "mission file", PlanFileError).splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise PlanFileError(f"{path}, line 1: expected the header {WPL_HEADER!r}")
    names = "seq current frame command param1 param2 param3 param4 x y z autocontinue".split()
    items = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue
        where = f"{path}, line {n}"
        if len(items) >= MAX_ITEMS:
            raise PlanFileError(f"{where}: more than the {MAX_ITEMS} items a MAVLink mission holds")
        fields = line.split()
        if len(fields) != 12:
            raise PlanFileError(f"{where}: expected 12 fields, got {len(fields)}")
        values: dict[str, float] = {}
        for name, text in zip(names, fields, strict=True):
            try:
                values[name] = float(text)
            except ValueError:
                raise PlanFileError(f"{where}, field {name}: {text!r} is not a number") from None
            if math.isinf(values[name]):
                raise PlanFileError(f"{where}, field {name}: {text!r} is not finite")
        for name in ("seq", "current", "frame", "command", "autocontinue"):
            if not values[name].is_integer():
                raise PlanFileError(
                    f"{where}, field {name}: {fields[names.index(name)]!r} is not an integer"
                )
        seq = int(values["seq"])
        if seq != len(items):
            raise PlanFileError(f"{where}: seq {seq} out of order (expected {len(items)})")
        for name in ("current", "autocontinue"):
            if values[name] not in (0, 1):
                raise PlanFileError(
                    f"{where}, field {name}: {fields[names.index(name)]} must be 0 or 1"
                )
        p = [values[f"param{i}"] for i in range(1, 5)] + [values["x"], values["y"], values["z"]]
        items.append(
            _item(
                where,
                int(values["frame"]),
                int(values["command"]),
                p,
                seq=seq,
                current=int(values["current"]),
                autocontinue=int(values["autocontinue"]),
            )
        )
    return Plan(items)


def write_wpl(path: str | os.PathLike, items: Sequence[MissionItem]) -> None:
    """Write `items` as ``QGC WPL 110`` (tab-separated, degrees with 8 decimals)."""
    Path(path).write_text(wpl_text(items), encoding="utf-8")


def wpl_text(items: Sequence[MissionItem]) -> str:
    """`items` as the text of a ``QGC WPL 110`` file (see :func:`write_wpl`)."""
    out = [WPL_HEADER]
    for k, item in enumerate(items):
        x, y = _file_xy(item)
        xy = f"{x:.8f}\t{y:.8f}" if item.frame in _GLOBAL else f"{x!r}\t{y!r}"
        params = "\t".join(repr(float(v)) for v in item.params)
        out.append(
            f"{k}\t{item.current}\t{_TO_FLOAT.get(item.frame, item.frame)}\t{item.command}\t"
            f"{params}\t{xy}\t{float(item.z)!r}\t{item.autocontinue}"
        )
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- dispatch


def read_mission_file(path: str | os.PathLike) -> Plan:
    """Read a ``.plan`` or WPL file, chosen by its extension."""
    path = Path(path)
    if not path.is_file():
        raise OSError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".plan":
        return read_plan(path)
    if suffix in WPL_SUFFIXES:
        return read_wpl(path)
    raise PlanFileError(f"{path}: unknown mission file type {suffix!r} (use .plan or .waypoints)")


def write_mission_file(
    path: str | os.PathLike,
    items: Sequence[MissionItem],
    *,
    home: Sequence[float] | None = None,
    autopilot: str = "px4",
) -> None:
    """Write a ``.plan`` or WPL file, chosen by its extension.

    Raises
    ------
    PlanFileError
        An item that the readers here would refuse (the same check,
        :func:`~uav_bridge.mission_check.check_item`): nothing is written, so
        what is written always loads back.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in (".plan", *WPL_SUFFIXES):
        raise PlanFileError(
            f"{path}: unknown mission file type {suffix!r} (use .plan or .waypoints)"
        )
    check_writable(items, path)
    if home is not None and not (
        len(home) >= 2
        and all(math.isfinite(float(v)) for v in home)
        and abs(home[0]) <= 90
        and abs(home[1]) <= 180
    ):
        raise PlanFileError(f"{path}: not written: home {tuple(home)} is not a position")
    if suffix == ".plan":
        write_plan(path, items, home=home, autopilot=autopilot)
    elif suffix in WPL_SUFFIXES:
        write_wpl(path, items)
    else:
        raise PlanFileError(
            f"{path}: unknown mission file type {suffix!r} (use .plan or .waypoints)"
        )


def check_writable(items: Sequence[MissionItem], path: str | os.PathLike = "mission") -> None:
    """Refuse `items` that would not load back from a file (see :func:`write_mission_file`).

    Raises
    ------
    PlanFileError
        Naming `path`, the item and the field.
    """
    if len(items) > MAX_ITEMS:
        raise PlanFileError(f"{path}: {len(items)} items, more than the {MAX_ITEMS} a file holds")
    for k, item in enumerate(items):
        try:
            check_item(k, item)
        except MissionCheckError as exc:
            raise PlanFileError(f"{path}: not written: {exc}") from None
        positioned = (
            item.command < FIRST_NON_NAV_COMMAND
            and item.frame in _GLOBAL
            and item.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
        )
        if item.frame in _GLOBAL and (abs(item.x) > 90e7 or abs(item.y) > 180e7):
            # check_item looks at NAV items only; the reader at every global item.
            field = "x (latitude)" if abs(item.x) > 90e7 else "y (longitude)"
            raise PlanFileError(
                f"{path}: not written: mission item {k}, field {field}: out of range"
            )
        for n, value in enumerate(item.params, start=1):
            if math.isinf(value):  # sendable, but JSON and the readers here have no Infinity
                raise PlanFileError(
                    f"{path}: not written: mission item {k}, field param{n}: {value} is not finite"
                )
        if positioned and math.isnan(item.z):
            raise PlanFileError(f"{path}: not written: mission item {k}, field z (altitude): NaN")


def items_for_autopilot(plan: Plan, autopilot: str) -> list[MissionItem]:
    """The items to upload to `autopilot` from a file's `plan`.

    A ``.plan`` has no home item: for ArduPilot one is put at seq 0 (from
    plannedHomePosition; ArduPilot replaces it with its own home anyway) and
    the others are renumbered. WPL files and PX4 get the items as they are.
    """
    if autopilot != "ardupilot" or plan.home is None:
        return list(plan.items)
    lat, lon, alt = plan.home
    home = MissionItem(
        0,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=float(alt),
    )
    return [home, *(replace(item, seq=k + 1) for k, item in enumerate(plan.items))]
