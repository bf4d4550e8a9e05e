"""Connection URLs: the pymavlink and the MAVSDK forms, parsed or refused in one line.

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
means a TCP client (MAVSDK 1.x spelling); ``udpout:HOST:PORT?bind=LOCAL``
picks the local port (see :mod:`uav_bridge.connection`).

What ``int()`` or a socket would take but a user did not mean is refused
here, naming the URL: a port of other than ASCII digits (" 14550",
"+14550", "1_4550"), a host that is neither a dotted-quad IPv4 address nor
an RFC 1123 name ("256.1.1.1", "host name"; IPv6 is not supported), port 0
where a vehicle's port is needed (udpout, tcp).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

__all__ = ["Endpoint", "parse_url"]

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


_HOST_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def _check_host(host: str, url: str) -> None:
    """A dotted-quad IPv4 address or a host name (RFC 1123); nothing else opens."""
    if ":" in host or host.startswith("["):
        raise ValueError(
            f"connection {url!r}: host {host!r} is not a host name or IPv4 address "
            "(IPv6 links are not supported)"
        )
    labels = host.split(".")
    if all(label.isascii() and label.isdigit() for label in labels):
        if len(labels) != 4 or any(int(label) > 255 for label in labels):
            raise ValueError(f"connection {url!r}: {host!r} is not an IPv4 address")
        return
    if len(host) > 253 or not all(_HOST_LABEL.match(label) for label in labels):
        raise ValueError(f"connection {url!r}: {host!r} is not a host name")


def _port(text: str, url: str, what: str = "port") -> int:
    # int() would take " 14550", "+14550", "1_4550" and other scripts' digits.
    if not (text.isascii() and text.isdigit()):
        raise ValueError(f"connection {url!r}: {what} {text!r} is not a number")
    number = int(text)
    if not 0 <= number <= 65535:
        raise ValueError(f"connection {url!r}: {what} {number} is outside 0..65535")
    return number


def _host_port(text: str, url: str, kind: str = "udpin") -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        raise ValueError(f"connection {url!r}: expected HOST:PORT after the scheme")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    host = host or "0.0.0.0"
    _check_host(host, url)
    number = _port(port, url)
    if number == 0 and kind in ("udpout", "tcp"):
        raise ValueError(
            f"connection {url!r}: port 0 is only for udpin/tcpin (a free local port); "
            f"{kind} needs the vehicle's port"
        )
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
    return _port(value, url, "bind port")


def parse_url(url: str) -> Endpoint:
    """Parse a connection URL in pymavlink or MAVSDK form (see the module docs).

    Raises
    ------
    ValueError
        Naming the URL and what is wrong with it.
    """
    text, _, query = url.strip().partition("?")
    if not text:
        if url.strip():
            raise ValueError(f"connection URL {url!r} has no address before its '?'")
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
        host, port = _host_port(rest, url, kind)
        return Endpoint(kind, host=host, port=port)
    scheme, sep, rest = text.partition(":")
    if sep and scheme in ("udp", "udpin", "udpout", "tcp", "tcpin"):
        kind = "udpin" if scheme == "udp" else scheme
        host, port = _host_port(rest, url, kind)
        return Endpoint(kind, host=host, port=port)
    if text.startswith(("/", "COM", "com")):
        device, sep, baud = text.partition(",")
        return Endpoint("serial", device=device, baud=_baud(baud, url) if sep else _DEFAULT_BAUD)
    raise ValueError(
        f"connection {url!r}: not a connection URL (try udpin:127.0.0.1:14550, "
        "udpout://127.0.0.1:14550, tcp:127.0.0.1:5760 or /dev/ttyUSB0,57600)"
    )
