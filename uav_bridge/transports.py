"""Transports of a MAVLink link: bytes in and out over UDP, TCP or a serial line.

A transport moves bytes; a peer is whatever it needs to address one remote end
(a UDP address, a TCP socket, None for a serial line). The codec and the reader
thread are :class:`uav_bridge.connection.Link`'s.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import time

from uav_bridge.autopilot_habits import udpout_bind_port

__all__ = ["open_transport"]

log = logging.getLogger("uav_bridge.connection")


class _UdpTransport:
    def __init__(self, endpoint) -> None:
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

    def _bind_udpout(self, host: str, endpoint) -> None:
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

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self, timeout: float) -> list[tuple[bytes, object]]:
        ready, _, _ = select.select([self.sock], [], [], timeout)
        return self.drain() if ready else []

    def drain(self) -> list[tuple[bytes, object]]:
        """Every datagram waiting, without blocking."""
        out = []
        while True:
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
    def __init__(self, endpoint, timeout: float = 5.0) -> None:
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

    def __init__(self, endpoint) -> None:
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


def open_transport(endpoint):
    if endpoint.kind in ("udpin", "udpout"):
        return _UdpTransport(endpoint)
    if endpoint.kind in ("tcp", "tcpin"):
        return _TcpTransport(endpoint)
    return _SerialTransport(endpoint)
