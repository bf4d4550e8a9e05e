"""MAVLink links and vehicle discovery: connection URLs, transports, heartbeats.

A :class:`Connection` owns one or more links (UDP in/out, TCP client/server,
serial), decodes MAVLink 2 on a reader thread per link, finds the vehicles on
them by their HEARTBEAT (system and component id, PX4 or ArduPilot) and hands
every message from a vehicle to its :class:`~uav_bridge.vehicle.Vehicle`
handle. Several vehicles may share one link (a radio or a router), and one
connection may hold several links.

Connection URLs are accepted in both usual forms:

========================  =============================  =====================
link                      pymavlink form                 MAVSDK form
========================  =============================  =====================
listen for UDP            ``udpin:HOST:PORT``            ``udpin://HOST:PORT``
send UDP to a peer        ``udpout:HOST:PORT``           ``udpout://HOST:PORT``
TCP client                ``tcp:HOST:PORT``              ``tcpout://HOST:PORT``
TCP server                ``tcpin:HOST:PORT``            ``tcpin://HOST:PORT``
serial port               ``/dev/ttyUSB0,57600``         ``serial:///dev/ttyUSB0:57600``
========================  =============================  =====================

``udp:`` / ``udp://`` mean ``udpin`` (as in both libraries) and ``tcp://``
means a TCP client (MAVSDK 1.x spelling).

``udpout`` sends from a fixed local port, remote + 6000 by default (18570 ->
24570), as PX4 answers only the first ip:port that talked to a link, for the
whole run. ``udpout:HOST:PORT?bind=LOCAL`` picks it, ``?bind=0`` any free port.
A default port that is taken gives a warning and a free port; a taken ``bind``
is an error. See :mod:`uav_bridge.autopilot_habits`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.autopilot_habits import udpout_bind_port
from uav_bridge.battery import RangeModel
from uav_bridge.sysids import DuplicateSystemIdError, HeartbeatSources
from uav_bridge.vehicle import Vehicle

__all__ = ["Connection", "DuplicateSystemIdError", "Endpoint", "Link", "parse_url"]

log = logging.getLogger(__name__)

# A ground station's identity on the wire (MAV_COMP_ID_MISSIONPLANNER).
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER

_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
_DEFAULT_BAUD = 57600


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL.

    Attributes
    ----------
    kind : {"udpin", "udpout", "tcp", "tcpin", "serial"}
        ``udpin`` listens and answers whoever sends; ``udpout`` sends to
        ``host:port``; ``tcp`` connects to a server; ``tcpin`` accepts clients.
    host, port : str, int
        Network address (unused for serial). Port 0 with ``udpin``/``tcpin``
        binds a free port (see :attr:`Link.local_address`).
    device, baud : str, int
        Serial device and baud rate (serial only).
    bind : int or None
        ``udpout`` only: the local port to send from (``?bind=PORT``); 0 any
        free port; None the default, :func:`~uav_bridge.autopilot_habits.udpout_bind_port`.
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    bind: int | None = None

    def pymavlink_url(self) -> str:
        """The same endpoint in pymavlink's ``mavlink_connection`` form (without ``bind``)."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"

    def mavsdk_url(self) -> str:
        """The same endpoint in MAVSDK's ``add_any_connection`` form (without ``bind``)."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        kind = "tcpout" if self.kind == "tcp" else self.kind
        return f"{kind}://{self.host}:{self.port}"

    def __str__(self) -> str:
        bind = "" if self.bind is None else f"?bind={self.bind}"
        return self.pymavlink_url() + bind


def _host_port(text: str, url: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        raise ValueError(f"connection {url!r}: expected HOST:PORT after the scheme")
    host = host.strip("[]") or "0.0.0.0"
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"connection {url!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"connection {url!r}: port {number} is outside 0..65535")
    return host, number


def _baud(text: str, url: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise ValueError(f"connection {url!r}: baud rate {text!r} is not a number") from None
    if baud <= 0:
        raise ValueError(f"connection {url!r}: baud rate must be positive, got {baud}")
    return baud


def _bind_option(query: str, url: str) -> int:
    name, sep, value = query.partition("=")
    if name != "bind" or not sep:
        raise ValueError(f"connection {url!r}: unknown option {query!r} (udpout takes ?bind=PORT)")
    try:
        port = int(value)
    except ValueError:
        raise ValueError(f"connection {url!r}: bind port {value!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"connection {url!r}: bind port {port} is outside 0..65535")
    return port


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL in pymavlink or MAVSDK form (see the module docs).

    Raises
    ------
    ValueError
        Naming the URL and what is wrong with it.
    """
    text, _, query = url.strip().partition("?")
    if not text:
        raise ValueError("connection URL is empty")
    endpoint = _parse_address(text, url)
    if not query:
        return endpoint
    if endpoint.kind != "udpout":
        raise ValueError(f"connection {url!r}: ?{query} is only for udpout links")
    return replace(endpoint, bind=_bind_option(query, url))


def _parse_address(text: str, url: str) -> Endpoint:
    mavsdk_form = re.match(r"^([a-z]+)://(.*)$", text)
    if mavsdk_form:
        scheme, rest = mavsdk_form.groups()
        if scheme == "serial":
            device, sep, baud = rest.rpartition(":")
            if not sep or not device:
                raise ValueError(f"connection {url!r}: expected serial://DEVICE:BAUD")
            return Endpoint("serial", device=device, baud=_baud(baud, url))
        kind = {"udp": "udpin", "tcpout": "tcp"}.get(scheme, scheme)
        if kind not in _KINDS:
            raise ValueError(
                f"connection {url!r}: unknown scheme {scheme!r} "
                "(udpin, udpout, tcpout, tcpin, serial)"
            )
        host, port = _host_port(rest, url)
        return Endpoint(kind, host=host, port=port)
    scheme, sep, rest = text.partition(":")
    if sep and scheme in ("udp", "udpin", "udpout", "tcp", "tcpin"):
        host, port = _host_port(rest, url)
        return Endpoint("udpin" if scheme == "udp" else scheme, host=host, port=port)
    if text.startswith(("/", "COM", "com")):
        device, sep, baud = text.partition(",")
        return Endpoint("serial", device=device, baud=_baud(baud, url) if sep else _DEFAULT_BAUD)
    raise ValueError(
        f"connection {url!r}: not a connection URL (try udpin:127.0.0.1:14550, "
        "udpout://127.0.0.1:14550, tcp:127.0.0.1:5760 or /dev/ttyUSB0,57600)"
    )


# ----------------------------------------------------------------------------- transports
# A transport moves bytes; a peer is whatever it needs to address one remote end
# (a UDP address, a TCP socket, None for a serial line).


class _UdpTransport:
    def __init__(self, endpoint: Endpoint) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.peers: list[tuple[str, int]] = []
        if endpoint.kind == "udpin":
            self.sock.bind((endpoint.host, endpoint.port))
        else:
            dest = (socket.gethostbyname(endpoint.host), endpoint.port)
            # Bind to the interface the peer is reached on, never wider.
            self._bind_udpout("127.0.0.1" if dest[0].startswith("127.") else "", endpoint)
            self.peers.append(dest)
        self.local_address = self.sock.getsockname()
        self.sock.setblocking(False)

    def _bind_udpout(self, host: str, endpoint: Endpoint) -> None:
        # A fixed port, so that PX4's peer lock still matches after a reconnect.
        # No SO_REUSEADDR: a closed UDP port is free again at once, and with it a
        # second ground station would silently take the first one's datagrams.
        port = udpout_bind_port(endpoint.port) if endpoint.bind is None else endpoint.bind
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            where = f"udpout:{endpoint.host}:{endpoint.port}: local port {port}"
            if endpoint.bind is not None:
                self.sock.close()
                raise OSError(f"{where}: {exc.strerror} (?bind=0 picks a free one)") from None
            log.warning(f"{where} is taken; from a free one a locked PX4 will not answer")
            self.sock.bind((host, 0))

    def recv(self, timeout: float) -> list[tuple[bytes, object]]:
        ready, _, _ = select.select([self.sock], [], [], timeout)
        out = []
        while ready:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError):
                # Drained, or an ICMP port-unreachable from a peer not up yet.
                break
            if addr not in self.peers:
                self.peers.append(addr)
            out.append((data, addr))
        return out

    def send(self, data: bytes, peer: object | None) -> None:
        targets = [peer] if peer is not None else self.peers
        for addr in targets:
            with contextlib.suppress(OSError):
                self.sock.sendto(data, addr)

    def close(self) -> None:
        self.sock.close()


class _TcpTransport:
    def __init__(self, endpoint: Endpoint, timeout: float = 5.0) -> None:
        self.server: socket.socket | None = None
        self.clients: list[socket.socket] = []
        if endpoint.kind == "tcpin":
            self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind((endpoint.host, endpoint.port))
            self.server.listen(8)
            self.local_address = self.server.getsockname()
        else:
            try:
                sock = socket.create_connection((endpoint.host, endpoint.port), timeout=timeout)
            except OSError as exc:
                raise OSError(
                    f"cannot connect to tcp:{endpoint.host}:{endpoint.port}: {exc}"
                ) from None
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(sock)
            self.local_address = sock.getsockname()

    def recv(self, timeout: float) -> list[tuple[bytes, object]]:
        watch = [*self.clients, *([self.server] if self.server else [])]
        if not watch:
            time.sleep(timeout)
            return []
        ready, _, _ = select.select(watch, [], [], timeout)
        out = []
        for sock in ready:
            if sock is self.server:
                client, _ = sock.accept()
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.clients.append(client)
                continue
            try:
                data = sock.recv(65535)
            except OSError:
                data = b""
            if not data:
                self.clients.remove(sock)
                sock.close()
                continue
            out.append((data, sock))
        return out

    def send(self, data: bytes, peer: object | None) -> None:
        for sock in [peer] if peer is not None else list(self.clients):
            with contextlib.suppress(OSError):
                sock.sendall(data)  # type: ignore[union-attr]

    def close(self) -> None:
        for sock in [*self.clients, *([self.server] if self.server else [])]:
            sock.close()


class _SerialTransport:
    """A raw serial line through termios (stdlib only; POSIX)."""

    def __init__(self, endpoint: Endpoint) -> None:
        import termios
        import tty

        try:
            self.fd = os.open(endpoint.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(f"cannot open serial port {endpoint.device}: {exc.strerror}") from None
        speed = getattr(termios, f"B{endpoint.baud}", None)
        if speed is None:
            os.close(self.fd)
            raise ValueError(f"serial port {endpoint.device}: unsupported baud {endpoint.baud}")
        with contextlib.suppress(termios.error):  # a pty accepts, a file does not
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        self.local_address = endpoint.device

    def recv(self, timeout: float) -> list[tuple[bytes, object]]:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return []
        try:
            data = os.read(self.fd, 65535)
        except (BlockingIOError, OSError):
            return []
        return [(data, None)] if data else []

    def send(self, data: bytes, peer: object | None) -> None:
        with contextlib.suppress(OSError):
            os.write(self.fd, data)

    def close(self) -> None:
        os.close(self.fd)


def _open_transport(endpoint: Endpoint):
    if endpoint.kind in ("udpin", "udpout"):
        return _UdpTransport(endpoint)
    if endpoint.kind in ("tcp", "tcpin"):
        return _TcpTransport(endpoint)
    return _SerialTransport(endpoint)


# ----------------------------------------------------------------------------- link


def decode(parser: mavlink.MAVLink, data: bytes, *, datagram: bool) -> list:
    """The messages in `data` (BAD_DATA left out); raises nothing.

    With `datagram` (UDP) a frame left incomplete at the end is dropped: a
    datagram holds whole frames, and the rest of a truncated one is not in the
    next datagram, whose frames it would swallow instead (seen fuzzing: one
    stray byte cost the next 12 heartbeats). A stream (TCP, serial) keeps it.
    """
    try:
        msgs = parser.parse_buffer(data) or []
    except mavlink.MAVError:
        msgs = []
    if datagram and parser.buf_len():
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


class Link:
    """One transport with a MAVLink 2 codec and a reader thread.

    Messages are decoded on the reader thread and passed, with the peer they
    came from, to `on_message`; it must be quick (protocol replies are sent
    from there to keep round trips short).
    """

    def __init__(
        self,
        url: str,
        on_message: Callable[[Link, object, object], None],
        *,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
    ) -> None:
        self.endpoint = parse_url(url)
        self.url = url
        self._transport = _open_transport(self.endpoint)
        self._datagrams = isinstance(self._transport, _UdpTransport)
        self._on_message = on_message
        self._source = (source_system, source_component)
        self._encoder = mavlink.MAVLink(None, source_system, source_component)
        self._send_lock = threading.Lock()
        self._parsers: dict[object, mavlink.MAVLink] = {}
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name=f"mavlink {url}", daemon=True)
        self._thread.start()

    @property
    def local_address(self) -> object:
        """Where this link is bound: ``(host, port)`` for network links."""
        return self._transport.local_address

    def send(self, msg, peer: object | None = None) -> None:
        """Encode and send one message to `peer`, or to every known peer."""
        with self._send_lock:
            data = msg.pack(self._encoder)
        self._transport.send(data, peer)

    def _parser(self, peer: object) -> mavlink.MAVLink:
        parser = self._parsers.get(peer)
        if parser is None:
            parser = mavlink.MAVLink(None, *self._source)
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
            for data, peer in chunks:
                for msg in decode(self._parser(peer), data, datagram=self._datagrams):
                    try:
                        self._on_message(self, msg, peer)
                    except Exception:
                        # A failing callback must not silence the link for everyone.
                        log.exception("uav_bridge: error handling %s", msg.get_type())

    def close(self) -> None:
        """Stop the reader thread and close the transport. Idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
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
    ) -> None:
        if not 1 <= source_system <= 255:
            raise ValueError(f"source_system must be in 1..255, got {source_system}")
        if lost_timeout <= 0:
            raise ValueError(f"lost_timeout must be positive, got {lost_timeout}")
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
        self._vehicles_changed = threading.Condition()
        self._new_vehicle_callbacks: list[Callable[[Vehicle], None]] = []
        self._closed = threading.Event()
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
            vehicle._on_discovered()
        if (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == vehicle.compid
            and _is_vehicle_heartbeat(msg)
        ):
            self._heard(sysid, link, peer)
        vehicle._on_message(link, msg, peer)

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
                        f"within {timeout:g} s (no HEARTBEAT)"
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

    def __enter__(self) -> Connection:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
