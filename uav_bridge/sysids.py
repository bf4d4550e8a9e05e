"""One system id, one vehicle: telling when two vehicles share a MAVLink system id.

A :class:`~uav_bridge.connection.Connection` finds vehicles by system id, so two
vehicles with the same id (two SITL instances both started with ``--sysid 1``,
two PX4s with the same MAV_SYS_ID) would merge into one handle and the second
would look like a missing HEARTBEAT. :class:`HeartbeatSources` notes where each
id's autopilot HEARTBEAT comes from (link and peer) and says when it comes
from two at once.
"""

from __future__ import annotations

import contextlib
import socket
import time

__all__ = ["DuplicateSystemIdError", "HeartbeatSources"]

_HINT = "give each vehicle its own system id (ArduPilot SYSID_THISMAV / --sysid, PX4 MAV_SYS_ID)"


class DuplicateSystemIdError(ValueError):
    """Two vehicles use one MAVLink system id (heard on two links, or from two peers)."""


def _peer_name(peer: object) -> str:
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"{peer[0]}:{peer[1]}"
    if isinstance(peer, socket.socket):
        with contextlib.suppress(OSError):
            return _peer_name(peer.getpeername())
    return str(peer)


class HeartbeatSources:
    """Where each system id's HEARTBEATs come from.

    Two sources clash only while both send: a vehicle that comes back on a new
    port (a reconnect) stopped sending on the old one first. One vehicle on two
    links (a redundant radio) looks the same as two vehicles with one id, and
    is reported too: their messages could not be told apart.

    Parameters
    ----------
    alive_s : float
        A source that sent no HEARTBEAT for this long no longer counts.
    """

    def __init__(self, alive_s: float) -> None:
        self.alive_s = alive_s
        # sysid -> {(link, peer): (first, last) HEARTBEAT time}
        self._sources: dict[int, dict[tuple[object, object], tuple[float, float]]] = {}

    def heard(
        self, sysid: int, link, peer: object, now: float | None = None
    ) -> DuplicateSystemIdError | None:
        """Note a HEARTBEAT of `sysid` from `peer` on `link` (a Link with ``url``).

        Returns
        -------
        DuplicateSystemIdError or None
            The clash, naming both sources, when another one is sending too.
        """
        now = time.monotonic() if now is None else now
        sources = self._sources.setdefault(sysid, {})
        key = (link, peer)
        first, _ = sources.get(key, (now, now))
        sources[key] = (first, now)
        for (other_link, other_peer), (_, last) in sources.items():
            if (other_link, other_peer) == key or last < first or now - last > self.alive_s:
                continue
            if other_link is link:
                where = (
                    f"from two peers on {link.url} "
                    f"({_peer_name(other_peer)} and {_peer_name(peer)})"
                )
            else:
                where = f"on two links ({other_link.url} and {link.url})"
            return DuplicateSystemIdError(f"vehicle {sysid} is heard {where}: {_HINT}")
        return None
