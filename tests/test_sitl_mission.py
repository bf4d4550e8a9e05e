"""Mission upload, download and verify against ArduCopter SITL and PX4 SITL, and the stubs.

One ArduCopter (speedup 10) and one PX4 SIH instance serve the whole module;
tests skip when the binaries are absent (tests/sitl.py). The same tests run on
the stub flavours, and :func:`test_stub_readback_equals_sitl` holds the stub
to SITL item by item (SITL is right where they differ).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm
from tests.sitl import HOME, sitl
from uav_bridge.cli import main
from uav_bridge.connection import Connection
from uav_bridge.mission_check import MissionCheckError, has_position
from uav_bridge.mission_items import (
    FlightProfile,
    MissionItem,
    ReleaseAction,
    build_mission,
    same_mission,
)
from uav_bridge.mission_protocol import (
    MissionGenericError,
    MissionInvalidParamError,
    MissionNoSpaceError,
    MissionUnsupportedError,
)
from uav_bridge.planfiles import items_for_autopilot, read_mission_file, write_mission_file
from uav_bridge.readback import expected_readback
from uav_bridge.vehicle import Vehicle

AUTOPILOTS = ("ardupilot", "px4")
NAN = math.nan
DEPOT = HOME[:2]


# ----------------------------------------------------------------------------- vehicles


class UdpRelay:
    """One fixed UDP peer towards PX4 for any number of local clients.

    PX4 answers only the first address that talks to a link, for the whole run;
    a ground station that reconnects (every ``mrta`` command does) must come
    from the same address, as through mavlink-router. Clients not heard from
    for 5 s are forgotten.
    """

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind(("127.0.0.1", 0))
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.down.bind(("127.0.0.1", 0))
        self.url = f"udpout:127.0.0.1:{self.down.getsockname()[1]}"
        self.clients: dict[tuple[str, int], float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.up, self.down], [], [], 0.1)
            now = time.monotonic()
            for sock in ready:
                with contextlib.suppress(OSError):  # ICMP from a client that left
                    data, addr = sock.recvfrom(65535)
                    if sock is self.down:
                        self.clients[addr] = now
                        self.up.sendto(data, self.target)
                    else:
                        for client, seen in list(self.clients.items()):
                            if now - seen > 5.0:
                                del self.clients[client]
                            else:
                                self.down.sendto(data, client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.up.close()
        self.down.close()


@dataclass
class Backend:
    """A vehicle to test against: its bridge handle and a URL for ``mrta`` commands."""

    kind: str  # "sitl" or "stub"
    autopilot: str
    vehicle: Vehicle
    cli_url: str

    @property
    def sysid(self) -> int:
        return self.vehicle.sysid


def _first_upload(vehicle, timeout: float = 20.0) -> None:
    # ArduCopter answers MAV_MISSION_NO_SPACE for a short while after boot
    # (seen on SITL: ~0.2 s after the first client connects).
    items = build_mission([], autopilot=vehicle.autopilot, depot=DEPOT, on_ground=False).items
    deadline = time.monotonic() + timeout
    while True:
        try:
            vehicle.upload_mission(items)
            return
        except MissionNoSpaceError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@contextlib.contextmanager
def _sitl_backend(autopilot: str) -> Iterator[Backend]:
    with sitl(autopilot, 1) as (v,):
        relay = (
            UdpRelay(("127.0.0.1", int(v.url.rsplit(":", 1)[1]))) if autopilot == "px4" else None
        )
        try:
            url = relay.url if relay else v.url
            with Connection([url]) as conn:
                vehicle = conn.wait_vehicle(v.sysid, timeout=30)
                _first_upload(vehicle)
                # ArduPilot: serial1 (a second MAVLink port); PX4: the relay again.
                yield Backend("sitl", autopilot, vehicle, url if relay else v.observer_url)
        finally:
            if relay:
                relay.close()


@contextlib.contextmanager
def _stub_backend(autopilot: str) -> Iterator[Backend]:
    with Swarm(n=1, autopilot=autopilot, home=DEPOT, speedup=50) as swarm:
        if autopilot == "px4":
            # Its PX4 flavour answers only the first address that talks to it, as PX4 does.
            relay = UdpRelay(swarm.vehicle(1).address)
            try:
                with Connection([relay.url]) as conn:
                    vehicle = conn.wait_vehicle(1, timeout=10)
                    yield Backend("stub", autopilot, vehicle, relay.url)
            finally:
                relay.close()
            return
        with Connection([url for _, url in swarm.endpoints]) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            # ArduPilot answers every address that talks to it.
            yield Backend(
                "stub", autopilot, vehicle, f"udpout:127.0.0.1:{swarm.vehicle(1).address[1]}"
            )


@pytest.fixture(scope="module")
def sitl_ardupilot():
    with _sitl_backend("ardupilot") as backend:
        yield backend


@pytest.fixture(scope="module")
def sitl_px4():
    with _sitl_backend("px4") as backend:
        yield backend


@pytest.fixture(scope="module")
def stub_ardupilot():
    with _stub_backend("ardupilot") as backend:
        yield backend


@pytest.fixture(scope="module")
def stub_px4():
    with _stub_backend("px4") as backend:
        yield backend


@pytest.fixture(params=[(k, a) for k in ("sitl", "stub") for a in AUTOPILOTS], ids="-".join)
def backend(request) -> Backend:
    kind, autopilot = request.param
    return request.getfixturevalue(f"{kind}_{autopilot}")


# ----------------------------------------------------------------------------- missions


def _at(north_m: float, east_m: float) -> tuple[int, int]:
    lat = DEPOT[0] + north_m / 111_132.0
    lon = DEPOT[1] + east_m / (111_320.0 * math.cos(math.radians(DEPOT[0])))
    return round(lat * 1e7), round(lon * 1e7)


def _targets(n: int = 2) -> list[tuple[float, float]]:
    return [(x / 1e7, y / 1e7) for x, y in (_at(40.0 * k, 25.0 * k) for k in range(1, n + 1))]


def _catalogue(autopilot: str) -> list[MissionItem]:
    """Every command the readback table names, with odd params and each frame it takes."""
    rows = [
        (6, 22, (0, 0, 0, NAN), _at(0, 0), 30.0),
        (6, 22, (15, 2, 3, 90), _at(0, 0), 30.0),
        (6, 16, (2.7, 5, 0, NAN), _at(10, 10), 10.0),
        (6, 16, (0, 5, 1, 45), _at(20, 10), 12.345),
        (3, 16, (1, 2, 3, 4), _at(30, 10), 10.0),
        (0, 16, (0, 0, 0, -90), _at(30, 30), 600.5),
        (5, 16, (4, 0, 0, 0), _at(30, 40), 600.5),
        (6, 17, (1, 2, -33.7, 45), _at(40, 0), 10.0),
        (6, 19, (5.9, 7, -2, 1), _at(40, 40), 20.0),
        (6, 19, (5, 0, 3, 0), _at(40, 41), 20.0),
        (6, 21, (0, 0, 0, NAN), _at(0, 0), 0.0),
        (6, 21, (3, 4, 5, -30), _at(1, 0), 0.0),
        (2, 20, (1, 2, 3, 4), (0, 0), 0.0),
        (2, 211, (1, 0, 0, 0), (0, 0), 0.0),
        (2, 211, (1, 1, 5, 6), (123, 456), 7.0),
        (2, 178, (1, 7.5, 50, 9), (0, 0), 0.0),
        (2, 112, (3.25, 1, 2, 3), (0, 0), 0.0),
        (2, 177, (3, 2.6, 0, 0), (0, 0), 0.0),
    ]
    if autopilot == "ardupilot":
        rows += [
            (2, 16, (0, 0, 0, 0), _at(50, 0), 584.0),
            (10, 16, (0, 0, 0, 0), _at(50, 10), 10.0),
            (11, 16, (-1, 0, 0, 0), _at(50, 20), 10.0),
            (6, 16, (70000, 0, 0, 0), _at(50, 30), 10.0),
            (6, 211, (1, 1, 0, 0), _at(50, 40), 10.0),
            (2, 183, (9, 1900.6, 3, 4), (0, 0), 0.0),
            (6, 183, (9, 1100, 0, 0), _at(1, 1), 5.0),
            (6, 20, (0, 0, 0, 0), _at(5, 5), 20.0),
        ]
    else:
        rows += [
            (2, 20, (0, 0, 0, 0), _at(5, 5), 3.3),  # x/y as float32 params 5, 6
            (6, 16, (0, 0, 0, math.inf), _at(50, 0), 10.0),
        ]
    items = (
        [MissionItem(0, 0, 16, x=_at(0, 0)[0], y=_at(0, 0)[1])] if autopilot == "ardupilot" else []
    )
    for frame, command, params, (x, y), z in rows:
        items.append(MissionItem(len(items), frame, command, 0, 1, *map(float, params), x, y, z))
    items.append(MissionItem(len(items), 6, 16, 0, 0, 0, 0, 0, 0, *_at(60, 0), 10.0))
    return items


def _upload_and_read(vehicle, items: list[MissionItem]) -> list[MissionItem]:
    """Upload without verify, then download once the vehicle holds the new mission.

    Right after its upload ACK, PX4 SITL sometimes answers a download from the
    previous mission (or with MAV_MISSION_ERROR) for some 20 ms; the bridge's
    verify re-reads for the same reason (uav_bridge.vehicle.VERIFY_READS).
    """
    vehicle.upload_mission(items, verify=False)
    got: list[MissionItem] = []
    for _ in range(20):
        with contextlib.suppress(MissionGenericError):
            got = vehicle.download_mission()
            if [g.command for g in got] == [i.command for i in items]:
                break
        time.sleep(0.05)
    return got


def _same_fields(a: MissionItem, b: MissionItem) -> bool:
    def close(u: float, v: float) -> bool:
        if math.isnan(u) or math.isnan(v):
            return math.isnan(u) and math.isnan(v)
        return abs(u - v) <= 1e-5 + 1e-6 * abs(u)

    return (
        (a.seq, a.frame, a.command, a.autocontinue, a.x, a.y)
        == (b.seq, b.frame, b.command, b.autocontinue, b.x, b.y)
        and close(a.z, b.z)
        and all(close(u, v) for u, v in zip(a.params, b.params, strict=True))
    )


def _stub_accepts(item: MissionItem, autopilot: str) -> bool:
    # The stub flies fewer commands than the autopilots store, and is stricter.
    commands = {16, 17, 19, 20, 21, 22, 178, 211} | ({183} if autopilot == "ardupilot" else set())
    if item.command not in commands or (item.command in (16, 19) and not item.param1 >= 0):
        return False
    return not (item.command == 211 and item.param2 not in (0.0, 1.0))


# ----------------------------------------------------------------------------- readback


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_readback_table_matches_sitl(request, autopilot):
    """uav_bridge.readback's table gives what SITL hands back, field for field."""
    backend = request.getfixturevalue(f"sitl_{autopilot}")
    items = _catalogue(autopilot)
    got = _upload_and_read(backend.vehicle, items)
    assert len(got) == len(items)
    first = 1 if autopilot == "ardupilot" else 0
    for sent, held in zip(items[first:], got[first:], strict=True):
        want = expected_readback(sent, autopilot)
        assert _same_fields(want, held), f"sent {sent}\nwant {want}\nheld {held}"
    assert same_mission(items, got, autopilot=autopilot) is None


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_stub_readback_equals_sitl(request, autopilot):
    """The stub stores what SITL stores: same upload, same download, item by item."""
    sitl_v = request.getfixturevalue(f"sitl_{autopilot}").vehicle
    stub_v = request.getfixturevalue(f"stub_{autopilot}").vehicle
    first = 1 if autopilot == "ardupilot" else 0
    catalogue = _catalogue(autopilot)
    kept = [it for it in catalogue[first:] if _stub_accepts(it, autopilot)]
    items = [replace(it, seq=k) for k, it in enumerate([*catalogue[:first], *kept])]
    held = []
    for vehicle in (sitl_v, stub_v):
        held.append(_upload_and_read(vehicle, items))
    for sent, real, stub in zip(items[first:], held[0][first:], held[1][first:], strict=True):
        assert _same_fields(real, stub), f"sent {sent}\nSITL {real}\nstub {stub}"


@pytest.mark.parametrize(
    ("autopilot", "item", "error"),
    [
        ("ardupilot", MissionItem(1, 2, 211, param1=1, param3=NAN), MissionInvalidParamError),
        ("ardupilot", MissionItem(1, 2, 183, param1=9, param2=NAN), MissionInvalidParamError),
        ("px4", MissionItem(0, 2, 183, param1=9, param2=1900), MissionUnsupportedError),
        ("px4", MissionItem(0, 6, 211, param1=1, x=1, y=1), MissionUnsupportedError),
        ("px4", MissionItem(0, 2, 16, x=_at(1, 1)[0], y=_at(1, 1)[1]), MissionUnsupportedError),
    ],
)
@pytest.mark.parametrize("kind", ["sitl", "stub"])
def test_refused_items(request, kind, autopilot, item, error):
    vehicle = request.getfixturevalue(f"{kind}_{autopilot}").vehicle
    home = (
        [MissionItem(0, 0, 16, x=_at(0, 0)[0], y=_at(0, 0)[1])] if autopilot == "ardupilot" else []
    )
    with pytest.raises(error):
        vehicle.upload_mission([*home, item])


# ----------------------------------------------------------------------------- build_mission

_SERVO = ReleaseAction(mavlink.MAV_CMD_DO_SET_SERVO, (9, 1900, 0, 0))
_VARIANTS = {
    "takeoff-and-return": {},
    "in-the-air": {"on_ground": False},
    "no-return": {"return_to_depot": False},
    "hold": {"profile": FlightProfile(hold_s=2.5, acceptance_radius_m=3.0)},
    "servo-release": {"profile": FlightProfile(release=_SERVO)},
    "back-to-depot": {"targets": []},
}


@pytest.mark.parametrize("variant", list(_VARIANTS))
def test_build_mission_uploads_verified(backend, variant):
    kw = dict(_VARIANTS[variant])
    targets = kw.pop("targets", _targets(2))
    mission = build_mission(targets, autopilot=backend.autopilot, depot=DEPOT, **kw)
    if variant == "servo-release" and backend.autopilot == "px4":
        # PX4 has no DO_SET_SERVO mission item: refused at upload, not at verify.
        with pytest.raises(MissionUnsupportedError):
            backend.vehicle.upload_mission(mission)
        return
    report = backend.vehicle.upload_mission(mission)
    assert report.verified and report.count == len(mission)
    got = backend.vehicle.download_mission()
    assert same_mission(mission.items, got, autopilot=backend.autopilot) is None


def test_an_insane_mission_never_reaches_the_vehicle(backend):
    """The bridge's outgoing check (uav_bridge.mission_check) stops it before the
    wire: the vehicle keeps the mission it had, on SITL as on the stub."""
    mission = build_mission(_targets(2), autopilot=backend.autopilot, depot=DEPOT)
    backend.vehicle.upload_mission(mission)
    items = list(mission.items)
    last = max(k for k, it in enumerate(items) if has_position(it))
    for change, fragment in [
        ({"x": 2_140_000_000}, r"field x \(latitude\): 214 is outside \[-90, 90\]"),
        ({"x": items[last].x + 30_000_000}, r"field x, y \(position\): .* km from"),  # +3 deg
        ({"z": math.inf}, r"field z \(altitude\): inf is not finite"),
    ]:
        bad = [*items[:last], replace(items[last], **change), *items[last + 1 :]]
        with pytest.raises(MissionCheckError, match=f"mission item {last} .*{fragment}"):
            backend.vehicle.upload_mission(bad)
    got = backend.vehicle.download_mission()
    assert same_mission(items, got, autopilot=backend.autopilot) is None


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_real_mismatch_fails_naming_the_item(request, autopilot):
    vehicle = request.getfixturevalue(f"sitl_{autopilot}").vehicle
    mission = build_mission(
        _targets(2), autopilot=autopilot, depot=DEPOT, profile=FlightProfile(hold_s=3.0)
    )
    vehicle.upload_mission(mission)
    got = vehicle.download_mission()
    items = list(mission.items)
    wp = next(it for it in items if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and it.seq > 0)
    release = next(it for it in items if it.command == mavlink.MAV_CMD_DO_GRIPPER)

    def problem(changed: MissionItem) -> str:
        changed_items = [changed if it.seq == changed.seq else it for it in items]
        text = same_mission(changed_items, got, autopilot=autopilot)
        assert text is not None
        return text

    moved = problem(replace(wp, x=wp.x + 900))  # 10 m north
    assert moved.startswith(f"item {wp.seq} differs (MAV_CMD_NAV_WAYPOINT): x (latitude)")
    grab = problem(replace(release, param2=float(mavlink.GRIPPER_ACTION_GRAB)))
    assert f"item {release.seq} differs (MAV_CMD_DO_GRIPPER): param2 (gripper action)" in grab
    hold = problem(replace(wp, param1=7.0))
    assert f"item {wp.seq} differs (MAV_CMD_NAV_WAYPOINT): param1 (hold s)" in hold
    other = problem(replace(wp, command=mavlink.MAV_CMD_NAV_LOITER_UNLIM))
    assert "command: uploaded 17" in other
    assert "vehicle holds" in same_mission(items[:-1], got, autopilot=autopilot)


def test_set_current_by_command_as_the_autopilot_answers(backend):
    # The stub answers DO_SET_MISSION_CURRENT as each SITL does: ArduCopter takes it
    # (the bridge's take-over in flight uses it), PX4 SIH answers UNSUPPORTED.
    from uav_bridge.vehicle import CommandError

    vehicle = backend.vehicle
    mission = build_mission(_targets(2), autopilot=backend.autopilot, depot=DEPOT)
    vehicle.upload_mission(mission)
    if backend.autopilot == "ardupilot":
        since = vehicle.tracker.current_reports
        vehicle.set_current_item(2)
        assert vehicle.wait_mission_current(2, 5.0, since=since)
    else:
        with pytest.raises(CommandError, match="MAV_RESULT_UNSUPPORTED"):
            vehicle.set_current_item(2)


@pytest.mark.parametrize("kind", ["sitl", "stub"])
def test_arducopter_keeps_its_index_through_a_shorter_upload(kind, request):
    # Seen on ArduCopter SITL: current item 6 of an 8-item mission, then a 3-item
    # mission uploaded: MISSION_CURRENT says seq 6, total 2 (home not counted) until
    # the current item is set, from the upload's MISSION_COUNT on. A real report:
    # never dropped as impossible (one in six SITL runs with agent processes was),
    # and not an item of the new mission (dropped as out of it once it is up).
    vehicle = request.getfixturevalue(f"{kind}_ardupilot").vehicle
    long = build_mission(_targets(3), autopilot="ardupilot", depot=DEPOT)
    vehicle.upload_mission(long)
    since = vehicle.tracker.current_reports
    vehicle.set_current_item(len(long) - 2)
    assert vehicle.wait_mission_current(len(long) - 2, 5.0, since=since)
    insane, out_of_it = vehicle.drops.insane, vehicle.drops.seq
    short = build_mission([], autopilot="ardupilot", depot=DEPOT, on_ground=False)
    vehicle.upload_mission(short, verify=False)
    deadline = time.monotonic() + 5.0
    while vehicle.drops.seq == out_of_it:  # the kept index, from the next report on
        assert time.monotonic() < deadline, vehicle.drops
        time.sleep(0.05)
    assert vehicle.drops.insane == insane
    since = vehicle.tracker.current_reports
    vehicle.set_current_item(1)
    assert vehicle.wait_mission_current(1, 5.0, since=since)
    assert vehicle.drops.insane == insane


def _as_the_bridge(url: str):
    """A pymavlink connection with the bridge's system and component ids: to the
    vehicle, a ground station the bridge's transfers could be talking to."""
    from pymavlink import mavutil

    from uav_bridge.connection import GCS_COMPONENT_ID, GCS_SYSTEM_ID

    return mavutil.mavlink_connection(
        url, source_system=GCS_SYSTEM_ID, source_component=GCS_COMPONENT_ID, dialect="ardupilotmega"
    )


def _abandon_an_upload(url: str, sysid: int, items: list[MissionItem]) -> None:
    """A ground station with the bridge's ids that starts an upload, sends one item
    and dies (an ``mrta agent`` killed mid-upload, on the same link)."""
    gcs = _as_the_bridge(url)
    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        deadline = time.monotonic() + 10.0
        sent: set[int] = set()
        while len(sent) < 2 and time.monotonic() < deadline:
            if not sent:
                gcs.mav.mission_count_send(sysid, 1, len(items), 0)
            msg = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST"], timeout=0.3)
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            if msg.seq == 0:
                gcs.mav.send(items[0].to_message(sysid, 1))
            sent.add(msg.seq)  # the request for item 1: the vehicle holds item 0
        assert sent == {0, 1}, f"the vehicle did not take the first item ({sent})"
    finally:
        gcs.close()


@pytest.mark.parametrize("kind", ["sitl", "stub"])
def test_px4_busy_with_an_upload_left_by_a_dead_ground_station_takes_the_next_one(kind, request):
    # PX4 answers MISSION_COUNT with MAV_MISSION_ERROR ("busy, already receiving")
    # while an upload from the same ids is unfinished, and each COUNT renews its
    # 5 s timeout. Seen in CI: an agent restarted after kill -9 retired its vehicle.
    backend = request.getfixturevalue(f"{kind}_px4")
    vehicle = backend.vehicle
    mission = build_mission(_targets(3), autopilot="px4", depot=DEPOT)
    _abandon_an_upload(backend.cli_url, vehicle.sysid, list(mission.items))
    t0 = time.monotonic()
    vehicle.upload_mission(mission)  # verified by read-back
    assert time.monotonic() - t0 < 4.0  # not by waiting out PX4's 5 s timeout


def _stall_an_upload(url: str, sysid: int, items: list[MissionItem], wait_s: float):
    """Start an upload with the bridge's ids, send item 0, then only listen (an
    uploader whose answers are all lost) until the vehicle gives up; then send
    item 1 as an uploader's re-send would. Returns (requests, acks, texts, the
    ACK of that late item)."""
    gcs = _as_the_bridge(url)
    requests: list[int] = []
    acks: list[int] = []
    texts: list[str] = []
    kinds = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"]
    try:
        deadline = time.monotonic() + wait_s
        given_up, beat = False, 0.0
        while time.monotonic() < deadline and not given_up:
            if time.monotonic() - beat >= 1.0:  # a ground station's 1 Hz, not a mission message
                gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                beat = time.monotonic()
            if not requests:
                gcs.mav.mission_count_send(sysid, 1, len(items), 0)
            msg = gcs.recv_match(type=kinds, blocking=True, timeout=0.3)
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
                given_up = "timeout" in msg.text
            elif msg.get_type() == "MISSION_ACK":
                acks.append(msg.type)
            else:
                if msg.seq == 0 and not requests:
                    gcs.mav.send(items[0].to_message(sysid, 1))
                requests.append(msg.seq)
        # An ACK sent with the text comes within a moment of it (or not at all).
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            msg = gcs.recv_match(type=["MISSION_ACK"], blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcSystem() == sysid:
                acks.append(msg.type)
        gcs.mav.send(items[1].to_message(sysid, 1))
        late = None
        end = time.monotonic() + 3.0
        while late is None and time.monotonic() < end:
            msg = gcs.recv_match(type=["MISSION_ACK"], blocking=True, timeout=0.3)
            if msg is not None and msg.get_srcSystem() == sysid:
                late = msg.type
        return requests, acks, texts, late
    finally:
        gcs.close()


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_an_upload_whose_answers_are_lost_is_given_up_as_the_autopilot_does(request, autopilot):
    # Seen in CI on PX4 SITL under load: an upload stalled, PX4 said "Operation
    # timeout" and nothing else, and answered the next item with MAV_MISSION_ERROR
    # ("IGN MISSION_ITEM: No transfer"). PX4 gives up 5 s of its clock after the
    # last message from the uploader, silently; ArduPilot 8 s after the last item,
    # with OPERATION_CANCELLED (MissionItemProtocol::update). The stub gave PX4
    # ArduPilot's ACK. Either way the vehicle then takes the next upload. The stub
    # is held to the same in tests/test_stub_mission_protocol.py (its give-up is in
    # wall seconds, 5 and 8, which here would be spent on the SITL worker).
    backend = request.getfixturevalue(f"sitl_{autopilot}")
    vehicle = backend.vehicle
    mission = build_mission(_targets(3), autopilot=backend.autopilot, depot=DEPOT)
    requests, acks, texts, late = _stall_an_upload(
        backend.cli_url, vehicle.sysid, list(mission.items), wait_s=20.0
    )
    # Item 0 taken (a request for it repeated by a second MISSION_COUNT aside),
    # then item 1 asked for again and again while it waited.
    assert requests[:1] == [0] and requests[-1] == 1, (requests, acks, texts)
    assert requests.count(1) >= 3 and 0 not in requests[requests.index(1) :], requests
    if backend.autopilot == "px4":
        assert any(t.startswith("Operation timeout") for t in texts), texts
        assert acks == [], acks
    else:
        assert "Mission upload timeout" in texts, texts
        assert acks == [mavlink.MAV_MISSION_OPERATION_CANCELLED], acks
    assert late == mavlink.MAV_MISSION_ERROR
    vehicle.upload_mission(mission)  # verified by read-back


# ------------------------------------------------------------------------ mrta upload / download


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("suffix", [".plan", ".waypoints"])
def test_mrta_upload_and_download_files(backend, capsys, tmp_path, suffix):
    mission = build_mission(
        _targets(2), autopilot="px4", depot=DEPOT, profile=FlightProfile(hold_s=1.5)
    )
    items = list(mission.items)
    if suffix == ".waypoints" and backend.autopilot == "ardupilot":
        # Mission Planner's habit: home at seq 0 of the file.
        home = MissionItem(0, 0, 16, x=_at(0, 0)[0], y=_at(0, 0)[1], z=HOME[2])
        items = [home, *(replace(it, seq=k + 1) for k, it in enumerate(items))]
    path = tmp_path / f"mission{suffix}"
    write_mission_file(path, items, home=(*DEPOT, HOME[2]), autopilot=backend.autopilot)
    common = ("--connect", backend.cli_url, "--sysid", str(backend.sysid), "--timeout", "20")
    code, out, err = _run(capsys, "upload", *common, "--plan", str(path))
    assert code == 0, err
    assert f"to vehicle {backend.sysid} ({backend.autopilot}), verified" in out
    back = tmp_path / f"back{suffix}"
    code, out, err = _run(capsys, "download", *common, "--out", str(back))
    assert code == 0, err
    # What the file holds now is what the vehicle keeps; uploading it again verifies too.
    code, out, err = _run(capsys, "upload", *common, "--plan", str(back))
    assert code == 0 and "verified" in out, err
    sent = items_for_autopilot(read_mission_file(path), backend.autopilot)
    got = backend.vehicle.download_mission()
    assert same_mission(sent, got, autopilot=backend.autopilot) is None
