"""MAVLink links and vehicle discovery: connection URLs, transports, heartbeats.

A :class:`Connection` owns one or more links (UDP in/out, TCP client/server,
serial), decodes MAVLink 2 on one reader thread for all its UDP links
(:mod:`uav_bridge.link_reader`) and one per stream link, finds the vehicles on
them by their HEARTBEAT (system and component id, PX4 or ArduPilot) and hands
every message from a vehicle to its :class:`~uav_bridge.vehicle.Vehicle`
handle. Several vehicles may share one link (a radio or a router), and one
connection may hold several links.

Connection URLs are accepted in the pymavlink and the MAVSDK form
(:mod:`uav_bridge.urls`, re-exported here: :func:`parse_url`, :class:`Endpoint`).

``udpout`` sends from a fixed local port, remote + 6000 by default (18570 ->
24570), as PX4 answers only the first ip:port that talked to a link, for the
whole run. ``udpout:HOST:PORT?bind=LOCAL`` picks it, ``?bind=0`` any free port.
A default port that is taken gives a warning and a free port; a taken ``bind``
is an error. See :mod:`uav_bridge.autopilot_habits`.

Which messages of a vehicle are believed (its autopilot component, on the link
and address of its heartbeats, items of its mission) is
:mod:`uav_bridge.report_filter`'s business; MAVLink 2 signing of a link
(``signing_key``) is :mod:`uav_bridge.signing`'s. The byte transports are in
:mod:`uav_bridge.transports`.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.battery import RangeModel
from uav_bridge.link_reader import SharedReader
from uav_bridge.signing import frame_source, make_codec
from uav_bridge.sysids import DuplicateSystemIdError, HeartbeatSources
from uav_bridge.transports import open_transport
from uav_bridge.urls import Endpoint, parse_url
from uav_bridge.vehicle import Vehicle

__all__ = ["Connection", "DuplicateSystemIdError", "Endpoint", "Link", "decode", "parse_url"]

log = logging.getLogger(__name__)

# A ground station's identity on the wire (MAV_COMP_ID_MISSIONPLANNER).
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

# ----------------------------------------------------------------------------- link


def decode(
    parser: mavlink.MAVLink, data: bytes, *, datagram: bool, rejected: list | None = None
) -> list:
    """The messages in `data` (BAD_DATA left out); raises nothing.

    With `datagram` (UDP) a frame left incomplete at the end is dropped: a
    datagram holds whole frames, and the rest of a truncated one is not in the
    next datagram, whose frames it would swallow instead (seen fuzzing: one
    stray byte cost the next 12 heartbeats). A stream (TCP, serial) keeps it.
    Frames refused for their signature are appended to `rejected`, if given.
    """
    try:
        msgs = parser.parse_buffer(data) or []
    except mavlink.MAVError:
        msgs = []
    if datagram and parser.buf_len():
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    out = []
    for m in msgs:
        if m.get_type() != "BAD_DATA":
            out.append(m)
        elif rejected is not None and m.reason == "Invalid signature":
            rejected.append(bytes(m.data))
    return out


class Link:
    """One transport with a MAVLink 2 codec and a reader thread.

    Messages are decoded on the reader thread and passed, with the peer they
    came from, to `on_message`; it must be quick (protocol replies are sent
    from there to keep round trips short). A UDP link given a `reader`
    (:class:`~uav_bridge.link_reader.SharedReader`) is read by that thread,
    with the connection's other UDP links, instead of one of its own.
    """

    def __init__(
        self,
        url: str,
        on_message: Callable[[Link, object, object], None],
        *,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        signing_key: bytes | None = None,
        link_id: int = 0,
        on_rejected: Callable[[Link, bytes, object], None] | None = None,
        reader: SharedReader | None = None,
    ) -> None:
        self.endpoint = parse_url(url)
        self.url = url
        try:
            self._transport = open_transport(self.endpoint)
        except OSError as exc:
            if str(exc).startswith(("cannot ", "udpout:")):  # already names the link
                raise
            # A bare "[Errno 99] Cannot assign requested address" names nothing.
            why = exc.strerror or str(exc)
            if isinstance(exc, socket.gaierror):
                why = f"cannot resolve host {self.endpoint.host!r} ({why})"
            raise OSError(f"connection {url!r}: {why}") from None
        self._datagrams = self.endpoint.kind in ("udpin", "udpout")
        self._on_message = on_message
        self._on_rejected = on_rejected
        self._source = (source_system, source_component)
        self._key = signing_key
        self._link_id = link_id
        self._encoder = make_codec(signing_key, *self._source, link_id=link_id)
        self._send_lock = threading.Lock()
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self._closed = threading.Event()
        self._reader = reader if self._datagrams else None
        self._thread: threading.Thread | None = None
        if self._reader is not None:
            self._reader.add(self)
        else:
            self._thread = threading.Thread(
                target=self._read_loop, name=f"mavlink {url}", daemon=True
            )
            self._thread.start()

    @property
    def local_address(self) -> object:
        """Where this link is bound: ``(host, port)`` for network links."""
        return self._transport.local_address

    def stale_ids(self) -> set[int]:
        """System ids heard signed with the key but with a timestamp refused."""
        return set().union(*(getattr(p, "stale_ids", ()) for p in list(self._parsers.values())))

    @property
    def signing_timestamp(self) -> int:
        """The signing timestamp of the next message sent (0 when not signing)."""
        return self._encoder.signing.timestamp if self._key else 0

    def send(self, msg, peer: object | None = None) -> None:
        """Encode and send one message to `peer`, or to every known peer."""
        with self._send_lock:
            data = msg.pack(self._encoder)
        self._transport.send(data, peer)

    def _parser(self, peer: object) -> mavlink.MAVLink:
        parser = self._parsers.get(peer)
        if parser is None:
            parser = make_codec(self._key, *self._source, link_id=self._link_id)
            # One signing state per link, as the C library keeps: one timestamp
            # (never behind what was received) and one table of streams seen.
            parser.signing = self._encoder.signing
            parser.robust_parsing = True
            self._parsers[peer] = parser
        return parser

    def _read_loop(self) -> None:
        while not self._closed.is_set():
            try:
                chunks = self._transport.recv(0.2)
            except (OSError, ValueError):
                if self._closed.is_set():
                    return
                time.sleep(0.05)
                continue
            self._handle(chunks)

    def fileno(self) -> int:
        """The socket a shared reader waits on."""
        return self._transport.fileno()

    def on_readable(self) -> None:
        """Called by the shared reader when the socket has datagrams."""
        try:
            chunks = self._transport.drain()
        except (OSError, ValueError):
            return  # closed meanwhile; a live socket's errors are handled in drain
        self._handle(chunks)

    def _handle(self, chunks: list[tuple[bytes, object]]) -> None:
        for data, peer in chunks:
            rejected = [] if self._on_rejected is not None else None
            msgs = decode(self._parser(peer), data, datagram=self._datagrams, rejected=rejected)
            for frame in rejected or ():
                self._on_rejected(self, frame, peer)
            for msg in msgs:
                try:
                    self._on_message(self, msg, peer)
                except Exception:
                    # A failing callback must not silence the link for everyone.
                    log.exception("uav_bridge: error handling %s", msg.get_type())

    def close(self) -> None:
        """Stop reading and close the transport. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        if self._reader is not None:
            self._reader.remove(self)
        else:
            self._thread.join(timeout=1.0)
        self._transport.close()


# ----------------------------------------------------------------------------- connection


def _is_vehicle_heartbeat(msg) -> bool:
    return msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_CAMERA,
        mavlink.MAV_TYPE_ADSB,
    )


class Connection:
    """Links to one or more vehicles, and the vehicles found on them.

    Parameters
    ----------
    urls : str or iterable of str
        Connection URLs (see :func:`parse_url`); more can be added with
        :meth:`add_link`.
    source_system, source_component : int
        This ground station's ids (defaults 255 / 190, as QGroundControl).
    lost_timeout : float, default 3.0
        Seconds without a HEARTBEAT after which a vehicle reports itself lost.
    heartbeat_interval : float, default 1.0
        Seconds between our own HEARTBEATs (autopilots use them for their
        link-loss failsafes; ``udpout`` peers learn our address from them).
    stream_rates : dict or None
        Message name -> Hz requested from every new vehicle with
        MAV_CMD_SET_MESSAGE_INTERVAL (ArduPilot streams nothing until asked).
        ``None`` uses :data:`uav_bridge.vehicle.DEFAULT_STREAMS`; ``{}`` asks
        for nothing.
    range_model : RangeModel, optional
        Battery -> range model given to each new vehicle (change one vehicle's
        with ``vehicle.range_model = ...``).
    signing_key : bytes, optional
        The fleet's 32-byte MAVLink 2 signing key (:mod:`uav_bridge.signing`):
        everything sent is signed, only what is signed with it is believed, and
        vehicles found unsigned are given it with SETUP_SIGNING.

    Examples
    --------
    >>> with Connection("udpin:127.0.0.1:14550") as conn:  # doctest: +SKIP
    ...     vehicle = conn.wait_vehicle(timeout=5)
    ...     vehicle.upload_mission(items)
    """

    def __init__(
        self,
        urls: str | Iterable[str] = (),
        *,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        lost_timeout: float = 3.0,
        heartbeat_interval: float = 1.0,
        stream_rates: dict[str, float] | None = None,
        range_model: RangeModel | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        if not 1 <= source_system <= 255:
            raise ValueError(f"source_system must be in 1..255, got {source_system}")
        if lost_timeout <= 0:
            raise ValueError(f"lost_timeout must be positive, got {lost_timeout}")
        if signing_key is not None and (len(signing_key) != 32 or not any(signing_key)):
            raise ValueError("signing_key must be 32 bytes, not all zero")
        self.signing_key = signing_key
        self.source_system = source_system
        self.source_component = source_component
        self.lost_timeout = lost_timeout
        self.stream_rates = stream_rates
        self.range_model = range_model or RangeModel()
        self.links: list[Link] = []
        self._vehicles: dict[int, Vehicle] = {}
        self._sources = HeartbeatSources(lost_timeout)
        self._duplicates: dict[int, DuplicateSystemIdError] = {}
        self._found_at: dict[int, float] = {}  # sysid -> time.monotonic() of discovery
        self._refused_ids: set[int] = set()  # bad signatures from ids not found
        self._vehicles_changed = threading.Condition()
        self._new_vehicle_callbacks: list[Callable[[Vehicle], None]] = []
        self._closed = threading.Event()
        self._reader = SharedReader()
        try:
            for url in [urls] if isinstance(urls, str) else list(urls):
                self.add_link(url)
        except BaseException:
            self.close()
            raise
        self._heartbeat_interval = heartbeat_interval
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, daemon=True)
        self._heartbeat.start()

    # -- links
    def add_link(self, url: str) -> Link:
        """Open one more link; vehicles on it are discovered like the others."""
        link = Link(
            url,
            self._dispatch,
            source_system=self.source_system,
            source_component=self.source_component,
            signing_key=self.signing_key,
            link_id=len(self.links),
            on_rejected=self._rejected,
            reader=self._reader,
        )
        self.links.append(link)
        self._send_heartbeat(link)
        return link

    def _send_heartbeat(self, link: Link) -> None:
        link.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )

    def _heartbeat_loop(self) -> None:
        while not self._closed.wait(self._heartbeat_interval):
            for link in list(self.links):
                self._send_heartbeat(link)

    # -- vehicles
    def _dispatch(self, link: Link, msg, peer: object) -> None:
        sysid = msg.get_srcSystem()
        vehicle = self._vehicles.get(sysid)
        if vehicle is None:
            if msg.get_type() != "HEARTBEAT" or not _is_vehicle_heartbeat(msg):
                return
            vehicle = Vehicle(self, link, peer, msg)
            with self._vehicles_changed:
                self._vehicles[sysid] = vehicle
                self._found_at[sysid] = time.monotonic()
                self._vehicles_changed.notify_all()
            for callback in list(self._new_vehicle_callbacks):
                callback(vehicle)
            vehicle._on_discovered(msg)
        if (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == vehicle.compid
            and _is_vehicle_heartbeat(msg)
            # Once it signs, an unsigned copy of its id is no second vehicle.
            and not (vehicle.filter.signs and not getattr(msg, "_signed", False))
        ):
            self._heard(sysid, link, peer)
        vehicle._on_message(link, msg, peer)

    def _rejected(self, link: Link, frame: bytes, peer: object) -> None:
        source = frame_source(frame)
        vehicle = self._vehicles.get(source[0]) if source else None
        if vehicle is not None:
            vehicle.filter.rejected(signed=source[2])
        elif source is not None and source[2]:
            self._refused_ids.add(source[0])

    def _refused_note(self) -> str:
        # A vehicle signing with another key is never found: say why.
        found = set(self._vehicles)
        stale = set().union(*(link.stale_ids() for link in self.links)) - found
        ids = sorted(self._refused_ids - found - stale)
        note = ""
        if stale:
            note += (
                f"; system id(s) {', '.join(map(str, sorted(stale)))} signed with the key, but "
                "with timestamps over a minute old (a vehicle rebooted without GPS time yet?)"
            )
        if ids:
            note += (
                f"; frames signed with another key came from system id(s) "
                f"{', '.join(map(str, ids))}: check --signing-key"
            )
        return note

    def _heard(self, sysid: int, link: Link, peer: object) -> None:
        if sysid in self._duplicates:
            return
        error = self._sources.heard(sysid, link, peer)
        if error is not None:
            with self._vehicles_changed:
                self._duplicates[sysid] = error
                self._vehicles_changed.notify_all()
            log.info("uav_bridge: %s", error)  # raised by check_system_ids

    def check_system_ids(self, settle_s: float = 0.0) -> None:
        """Raise :class:`DuplicateSystemIdError` if a system id is heard from two sources.

        A second source shows once each has sent a HEARTBEAT after the other's
        first, about one heartbeat period after the discovery: `settle_s` waits
        until that long after the last vehicle was found (1.5 s for 1 Hz).
        """
        with self._vehicles_changed:
            until = max(self._found_at.values(), default=0.0) + settle_s
            while not self._duplicates and (left := until - time.monotonic()) > 0:
                self._vehicles_changed.wait(left)
            if self._duplicates:
                raise self._duplicates[min(self._duplicates)]

    @property
    def vehicles(self) -> list[Vehicle]:
        """The vehicles heard so far (lost ones included), by system id."""
        with self._vehicles_changed:
            return [self._vehicles[k] for k in sorted(self._vehicles)]

    def on_new_vehicle(self, callback: Callable[[Vehicle], None]) -> None:
        """Call `callback(vehicle)` (on a reader thread) for each vehicle discovered."""
        self._new_vehicle_callbacks.append(callback)

    def wait_vehicles(self, count: int = 1, timeout: float = 5.0) -> list[Vehicle]:
        """Wait until `count` vehicles have been heard; return all of them.

        Raises
        ------
        TimeoutError
            If fewer were heard within `timeout` seconds, naming the links.
        DuplicateSystemIdError
            If a system id is heard on two links (see :meth:`check_system_ids`).
        """
        deadline = time.monotonic() + timeout
        with self._vehicles_changed:
            while len(self._vehicles) < count:
                self.check_system_ids()
                left = deadline - time.monotonic()
                if left <= 0:
                    links = ", ".join(link.url for link in self.links) or "no links"
                    raise TimeoutError(
                        f"heard {len(self._vehicles)} of {count} vehicle(s) on {links} "
                        f"within {timeout:g} s (no HEARTBEAT){self._refused_note()}"
                    )
                self._vehicles_changed.wait(left)
            self.check_system_ids()
        return self.vehicles

    def wait_vehicle(self, sysid: int | None = None, timeout: float = 5.0) -> Vehicle:
        """Wait for the vehicle with system id `sysid` (or the first one heard).

        Raises :class:`DuplicateSystemIdError` as :meth:`wait_vehicles` does.
        """
        deadline = time.monotonic() + timeout
        with self._vehicles_changed:
            while True:
                self.check_system_ids()
                if sysid is None and self._vehicles:
                    return self._vehicles[min(self._vehicles)]
                if sysid is not None and sysid in self._vehicles:
                    return self._vehicles[sysid]
                left = deadline - time.monotonic()
                if left <= 0:
                    links = ", ".join(link.url for link in self.links) or "no links"
                    which = "any vehicle" if sysid is None else f"vehicle {sysid}"
                    heard = sorted(self._vehicles)
                    raise TimeoutError(
                        f"no HEARTBEAT from {which} on {links} within {timeout:g} s"
                        + (f" (heard system ids {heard})" if heard else "")
                        + self._refused_note()
                    )
                self._vehicles_changed.wait(left)

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def close(self) -> None:
        """Close every link. Idempotent."""
        self._closed.set()
        for link in self.links:
            link.close()
        self._reader.close()

    def __enter__(self) -> Connection:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
