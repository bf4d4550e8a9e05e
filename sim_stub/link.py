"""A vehicle's UDP link, with the faults a radio link has.

Like PX4 SITL, a vehicle sends to a fixed address (127.0.0.1:base+k, where the
client listens with ``udpin``). With `lock_first_peer` (PX4) the first address
that talks to it becomes the only one it sends to, for the whole run, as on
PX4 SITL; otherwise it also answers every address that talks to it. What
arrives from any address is handled either way.
Faults, each settable at run time: packet loss per direction (independent per
datagram, from a seeded generator), added one-way latency, corrupted outgoing
frames (one byte flipped, so that a client's CRC check rejects them),
silence (a lost link: nothing goes out, nothing comes in), and, for tests that
need one particular report lost, outgoing messages of chosen ids dropped.
"""

from __future__ import annotations

import math
import random
import socket
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Link", "LinkFaults"]

_PEER_TTL_S = 30.0
_MAX_PEERS = 8


@dataclass
class LinkFaults:
    """Faults of one link (mutable: change them while the vehicle runs).

    Parameters
    ----------
    loss_in, loss_out : float
        Probability in [0, 1] that a datagram to / from the vehicle is lost.
    latency_ms : float
        Added one-way delay in each direction, in wall-clock milliseconds.
    garbage : float
        Probability in [0, 1] that an outgoing datagram is corrupted.
    silent : bool
        Lost link: the vehicle neither sends nor hears anything.
    drop_out : frozenset of int
        MAVLink message ids never sent (a loss aimed at one kind of report).
    """

    loss_in: float = 0.0
    loss_out: float = 0.0
    latency_ms: float = 0.0
    garbage: float = 0.0
    silent: bool = False
    drop_out: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("loss_in", "loss_out", "garbage"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"link: {name} must be a probability in [0, 1], got {p!r}")
        if not (math.isfinite(self.latency_ms) and 0.0 <= self.latency_ms <= 60_000.0):
            raise ValueError(f"link: latency_ms must be in [0, 60000], got {self.latency_ms!r}")
        for msg_id in self.drop_out:
            if not (isinstance(msg_id, int) and 0 <= msg_id < 1 << 24):
                raise ValueError(f"link: drop_out holds {msg_id!r}, not a MAVLink message id")


class Link:
    """UDP socket of one vehicle with fault injection.

    Parameters
    ----------
    sock : socket.socket
        Non-blocking UDP socket bound to 127.0.0.1.
    target : (str, int)
        The address the vehicle always sends to.
    rng : random.Random
        Seeded generator for loss and corruption.
    schedule : callable(due, fn)
        Runs ``fn(now)`` at wall-clock time ``due`` (the swarm's timer queue).
    deliver : callable(bytes, addr, now)
        Hands a received datagram to the vehicle.
    lock_first_peer : bool
        Send only to the first address heard (PX4's peer lock).
    """

    def __init__(
        self,
        sock: socket.socket,
        target: tuple[str, int],
        rng: random.Random,
        schedule: Callable[[float, Callable[[float], None]], None],
        deliver: Callable[[bytes, tuple, float], None],
        faults: LinkFaults | None = None,
        *,
        lock_first_peer: bool = False,
    ) -> None:
        self.sock = sock
        self.target = target
        self.rng = rng
        self.schedule = schedule
        self.deliver = deliver
        self.faults = faults or LinkFaults()
        self.peers: dict[tuple, float] = {}
        self.lock_first_peer = lock_first_peer
        self.locked_peer: tuple | None = None
        self.sent = self.lost_out = self.received = self.lost_in = self.corrupted = 0

    # Outgoing ----------------------------------------------------------------------

    def send(self, buf: bytes, now: float) -> None:
        f = self.faults
        if f.silent or (f.drop_out and _msg_id(buf) in f.drop_out):
            return
        for addr in self._destinations(now):
            if f.loss_out and self.rng.random() < f.loss_out:
                self.lost_out += 1
                continue
            data = buf
            if f.garbage and self.rng.random() < f.garbage:
                data = self._corrupt(buf)
            if f.latency_ms > 0:
                self.schedule(now + f.latency_ms / 1000.0, _Send(self, data, addr))
            else:
                self._sendto(data, addr)

    def _destinations(self, now: float) -> list[tuple]:
        if self.lock_first_peer:
            return [self.locked_peer or self.target]
        stale = [a for a, seen in self.peers.items() if now - seen > _PEER_TTL_S]
        for a in stale:
            del self.peers[a]
        out = [self.target]
        out.extend(a for a in self.peers if a != self.target)
        return out

    def _corrupt(self, buf: bytes) -> bytes:
        self.corrupted += 1
        data = bytearray(buf)
        if len(data) > 1:
            i = self.rng.randrange(1, len(data))
            data[i] ^= 1 << self.rng.randrange(8)
        return bytes(data)

    def _sendto(self, data: bytes, addr: tuple) -> None:
        if self.faults.silent:
            return
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except OSError:
            # Nobody listening yet (ICMP port unreachable) or buffer full: a lost datagram.
            self.lost_out += 1

    # Incoming ----------------------------------------------------------------------

    def drain(self, now: float) -> None:
        """Read every datagram waiting on the socket."""
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # e.g. ECONNREFUSED reported for an earlier send
            self._incoming(data, addr, now)

    def _incoming(self, data: bytes, addr: tuple, now: float) -> None:
        f = self.faults
        if f.silent:
            return
        if f.loss_in and self.rng.random() < f.loss_in:
            self.lost_in += 1
            return
        self.received += 1
        if self.lock_first_peer and self.locked_peer is None:
            self.locked_peer = addr
        if addr not in self.peers and len(self.peers) >= _MAX_PEERS:
            oldest = min(self.peers, key=self.peers.get)
            del self.peers[oldest]
        self.peers[addr] = now
        if f.latency_ms > 0:
            self.schedule(now + f.latency_ms / 1000.0, _Deliver(self, data, addr))
        else:
            self.deliver(data, addr, now)


def _msg_id(buf: bytes) -> int | None:
    """The message id of one MAVLink frame (v2: 3 bytes at 7, v1: 1 byte at 5)."""
    if len(buf) >= 10 and buf[0] == 0xFD:
        return buf[7] | buf[8] << 8 | buf[9] << 16
    if len(buf) >= 6 and buf[0] == 0xFE:
        return buf[5]
    return None


class _Send:
    __slots__ = ("addr", "data", "link")

    def __init__(self, link: Link, data: bytes, addr: tuple) -> None:
        self.link, self.data, self.addr = link, data, addr

    def __call__(self, now: float) -> None:
        self.link._sendto(self.data, self.addr)


class _Deliver:
    __slots__ = ("addr", "data", "link")

    def __init__(self, link: Link, data: bytes, addr: tuple) -> None:
        self.link, self.data, self.addr = link, data, addr

    def __call__(self, now: float) -> None:
        if not self.link.faults.silent:
            self.link.deliver(self.data, self.addr, now)
