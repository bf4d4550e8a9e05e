"""Vehicle subcommands of ``mrta``: ``upload``, ``download``, ``status``."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import replace

from mission.argtypes import non_negative, positive, positive_int
from mission.outputs import check_output_file
from uav_bridge.battery import RangeModel
from uav_bridge.connection import Connection
from uav_bridge.mission_check import DEFAULT_LIMITS, MissionCheckError, MissionLimits, check_mission
from uav_bridge.mission_items import Mission
from uav_bridge.mission_protocol import RETRIES, MissionError
from uav_bridge.planfiles import (
    WPL_SUFFIXES,
    PlanFileError,
    items_for_autopilot,
    read_mission_file,
    wpl_text,
    write_mission_file,
)
from uav_bridge.signing import add_key_option, key_from_args, start_signing
from uav_bridge.takeover import take_over

__all__ = ["add_parser"]


def _progress(label: str, quiet: bool):
    if quiet or not sys.stderr.isatty():
        return None

    def show(done: int, total: int) -> None:
        end = "\n" if done >= total else ""
        print(f"\r{label} {done}/{total}", end=end, file=sys.stderr, flush=True)

    return show


def _open(args: argparse.Namespace, streams: dict | None = None) -> Connection:
    key = key_from_args(args)  # a bad key file fails before any link opens
    return Connection(
        args.connect, stream_rates=streams if streams is not None else {}, signing_key=key
    )


#: Seconds after a vehicle's discovery in which a second vehicle with its
#: system id shows (one heartbeat period, and some).
SETTLE_S = 1.5


def _vehicle(conn: Connection, args: argparse.Namespace):
    vehicle = conn.wait_vehicle(args.sysid, timeout=args.timeout)
    conn.check_system_ids(settle_s=SETTLE_S)  # before anything is sent to two vehicles
    start_signing([vehicle], conn.signing_key)
    return vehicle


@contextlib.contextmanager
def _one_id_per_vehicle(conn: Connection) -> Iterator[None]:
    """Fail the block if a system id was heard on two links meanwhile.

    Two vehicles with one id garble a transfer (replies from either), so that
    error replaces whatever the block raised: it is the cause to fix.
    """
    try:
        yield
    except Exception:
        conn.check_system_ids()
        raise
    conn.check_system_ids()


def _cmd_upload(args: argparse.Namespace) -> int:
    plan = read_mission_file(args.plan)  # bad files fail before any link opens
    limits = MissionLimits(max_items=args.max_items, max_distance_km=args.max_distance)
    try:
        # What needs no vehicle, before a link opens (distances from the plan's home);
        # the upload checks again, from the vehicle's home.
        check_mission(plan.items, home=plan.home, limits=limits, home_name="the plan's home")
    except MissionCheckError as exc:
        raise ValueError(f"{args.plan}: {exc}") from None
    with _open(args) as conn, _one_id_per_vehicle(conn):
        vehicle = _vehicle(conn, args)
        vehicle.mission_limits = limits
        items = items_for_autopilot(plan, vehicle.autopilot)
        if not items:
            raise ValueError(f"{args.plan}: the mission has no items")
        options = {
            "retries": args.retries,
            "progress": _progress(f"vehicle {vehicle.sysid}: uploading item", args.json),
        }
        try:
            if args.start:
                # The way this autopilot takes a new mission, in flight too
                # (ArduPilot: diverted in GUIDED while it goes up).
                mission = Mission(tuple(items), {}, vehicle.autopilot)
                report = take_over(
                    vehicle,
                    mission,
                    start_seq=1 if vehicle.autopilot == "ardupilot" and len(items) > 1 else 0,
                    verify=not args.no_verify,
                    arm_timeout=args.arm_timeout,
                    **options,
                ).upload
            else:
                report = vehicle.upload_mission(items, verify=not args.no_verify, **options)
        except MissionError as exc:
            raise ValueError(str(exc)) from None
    summary = {
        "sysid": vehicle.sysid,
        "autopilot": vehicle.autopilot,
        "items": report.count,
        "verified": report.verified,
        "resends": report.resends,
        "upload_ms": round(report.seconds * 1e3, 3),
        "started": bool(args.start),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"uploaded {report.count} items to vehicle {vehicle.sysid} ({vehicle.autopilot})"
            f"{', verified' if report.verified else ''} in {summary['upload_ms']:.1f} ms"
            f"{f' ({report.resends} re-sent)' if report.resends else ''}"
            f"{'; mission started' if args.start else ''}"
        )
    return 0


def _cmd_download(args: argparse.Namespace) -> int:
    check_output_file(args.out, "--out", (".plan", *WPL_SUFFIXES))  # before any link opens
    with _open(args) as conn, _one_id_per_vehicle(conn):
        vehicle = _vehicle(conn, args)
        try:
            items = vehicle.download_mission(
                retries=args.retries,
                progress=_progress(f"vehicle {vehicle.sysid}: downloading item", args.json),
            )
        except MissionError as exc:
            raise ValueError(str(exc)) from None
        home = vehicle.telemetry.home
    autopilot = vehicle.autopilot if vehicle.autopilot != "generic" else "px4"
    if args.out.lower().endswith(".plan") and autopilot == "ardupilot" and items:
        # ArduPilot's seq 0 is home; a .plan keeps home outside the items.
        first, items = items[0], items[1:]
        home = (first.lat, first.lon, first.z)
        items = [replace(it, seq=k) for k, it in enumerate(items)]
    try:
        write_mission_file(args.out, items, home=home, autopilot=autopilot)
    except OSError as exc:
        # The vehicle's mission is not lost with the file: it goes to stdout.
        if not args.json:
            print(wpl_text(items), end="")
        raise OSError(
            f"could not write {args.out}: {exc.strerror or exc}"
            + ("" if args.json else "; the mission is above, as QGC WPL 110")
        ) from None
    except PlanFileError as exc:
        raise PlanFileError(
            f"vehicle {vehicle.sysid} holds a mission that would not load back: {exc}"
        ) from None
    if args.json:
        print(json.dumps({"sysid": vehicle.sysid, "items": len(items), "out": args.out}))
    else:
        print(f"downloaded {len(items)} items from vehicle {vehicle.sysid} to {args.out}")
    return 0


def _fmt(value, spec: str, none: str = "-") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return none
    return format(value, spec)


def _cmd_status(args: argparse.Namespace) -> int:
    model = RangeModel(full_range_km=args.full_range, reserve_km=args.reserve)
    conn = Connection(
        args.connect, stream_rates=None, range_model=model, signing_key=key_from_args(args)
    )
    with conn, _one_id_per_vehicle(conn):
        conn.wait_vehicles(1, timeout=args.timeout)
        time.sleep(args.listen)  # let the requested streams arrive
        conn.check_system_ids(settle_s=SETTLE_S)
        # HOME_POSITION comes every 2 s: a vehicle with a fix may need that long
        # more before its position counts (an origin known).
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline and any(
            (t := v.telemetry).gps_fix is not None and t.gps_fix >= 3 and not t.position_ready
            for v in conn.vehicles
        ):
            time.sleep(0.1)
        rows = [v.telemetry for v in conn.vehicles]
    if args.json:
        print(json.dumps({"vehicles": [t.as_dict() for t in rows]}))
        return 0
    header = (
        f"{'sysid':>5}  {'autopilot':<9}  {'mode':<12}  {'armed':<5}  {'battery':>7}  "
        f"{'range km':>8}  {'lat':>11}  {'lon':>12}  {'alt m':>6}  {'mission':>9}  state"
    )
    print(header)
    for t in rows:
        mission = "-"
        if t.mission_current is not None:
            total = t.mission_total if t.mission_total is not None else "?"
            mission = f"{t.mission_current}/{total}"
        battery = _fmt(None if t.battery_fraction is None else 100 * t.battery_fraction, ".0f")
        battery += "%" if battery != "-" else ""
        state = "LOST" if t.lost else (t.landed_state or "ok")
        if t.position_ready:
            position = f"{_fmt(t.lat, '.7f'):>11}  {_fmt(t.lon, '.7f'):>12}"
        else:
            # Not the 0,0 (or GPS-only) placeholder the vehicle sends meanwhile.
            position = f"{t.position_note or '-':^25}"
        print(
            f"{t.sysid:>5}  {t.autopilot:<9}  {t.mode[:12]:<12}  {'yes' if t.armed else 'no':<5}  "
            f"{battery:>7}  {_fmt(t.remaining_range_km, '.1f'):>8}  {position}  "
            f"{_fmt(t.relative_alt_m, '.1f'):>6}  {mission:>9}  {state}"
        )
    return 0


def _sysid(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a system id") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"system id {value} is outside 1..255")
    return value


def _common(p: argparse.ArgumentParser, *, many: bool = False) -> None:
    p.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        action="append" if many else "store",
        help=(
            "vehicle link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
            "/dev/ttyUSB0,57600, or the MAVSDK forms udpin://, udpout://, tcpout://, serial://"
            + (" (repeat for several links)" if many else "")
            + "; udpout sends from local port PORT+6000 (PX4 answers only the first port "
            "it heard), or udpout:HOST:PORT?bind=LOCAL"
        ),
    )
    p.add_argument(
        "--timeout",
        type=non_negative,
        default=5.0,
        help="seconds to wait for a vehicle's HEARTBEAT (default: 5)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_key_option(p)


def add_parser(sub: argparse._SubParsersAction) -> None:
    up = sub.add_parser(
        "upload",
        help="upload a mission file to a vehicle (verified by download)",
        description=(
            "Upload a QGroundControl .plan or QGC WPL 110 file over MAVLink with the mission "
            "protocol (retries on a lossy link), then download it again and compare item by "
            "item. ArduPilot gets the plan's home as item 0."
        ),
    )
    _common(up)
    up.add_argument("--plan", required=True, metavar="FILE", help=".plan or .waypoints file")
    up.add_argument("--sysid", type=_sysid, help="system id of the vehicle (default: first heard)")
    up.add_argument("--no-verify", action="store_true", help="skip the read-back check")
    up.add_argument(
        "--start", action="store_true", help="arm if needed and start it (MAV_CMD_MISSION_START)"
    )
    up.add_argument(
        "--retries",
        type=int,
        default=RETRIES,
        help=f"re-sends per protocol message before giving up (default: {RETRIES})",
    )
    up.add_argument(
        "--arm-timeout",
        type=non_negative,
        default=30.0,
        help="with --start: seconds to keep trying to arm (default: 30)",
    )
    up.add_argument(
        "--max-distance",
        type=positive,
        default=DEFAULT_LIMITS.max_distance_km,
        metavar="KM",
        help="refuse a mission with an item farther than KM from the vehicle's home (or the "
        f"first item) (default: {DEFAULT_LIMITS.max_distance_km:g})",
    )
    up.add_argument(
        "--max-items",
        type=positive_int,
        default=DEFAULT_LIMITS.max_items,
        metavar="N",
        help="refuse a mission of more than N items, the vehicle's capacity where known; "
        f"65535 is the most MAVLink carries (default: {DEFAULT_LIMITS.max_items})",
    )
    up.set_defaults(func=_cmd_upload)

    down = sub.add_parser(
        "download",
        help="download a vehicle's mission to a file",
        description="Download the mission of a vehicle to a .plan or .waypoints file.",
    )
    _common(down)
    down.add_argument(
        "--sysid", type=_sysid, help="system id of the vehicle (default: first heard)"
    )
    down.add_argument(
        "--out", required=True, metavar="FILE", help="output file; .plan or .waypoints by extension"
    )
    down.add_argument(
        "--retries", type=int, default=RETRIES, help=f"re-sends per request (default: {RETRIES})"
    )
    down.set_defaults(func=_cmd_download)

    st = sub.add_parser(
        "status",
        help="table of the vehicles on a link: battery, range, position, mode, mission",
        description=(
            "Listen on one or more links, ask each vehicle for its telemetry streams, and print "
            "a table: battery, remaining range l^r (battery share of the full range minus the "
            "reserve), position, mode and mission progress."
        ),
    )
    _common(st, many=True)
    st.add_argument(
        "--listen",
        type=non_negative,
        default=1.5,
        help="seconds to collect telemetry after the first vehicle is heard (default: 1.5)",
    )
    st.add_argument(
        "--full-range",
        type=non_negative,
        default=140.0,
        help="range on a full battery, km (default: 140)",
    )
    st.add_argument(
        "--reserve", type=non_negative, default=14.0, help="range kept in reserve, km (default: 14)"
    )
    st.set_defaults(func=_cmd_status)
