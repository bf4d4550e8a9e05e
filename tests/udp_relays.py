"""A UDP relay in front of one vehicle (PX4 SITL or a stub) that a test can mute
or make drop chosen messages: the link faults the bridge must live through,
made on a real socket between the bridge and a real autopilot.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["MutableUdpRelay", "StallFirstUpload"]


class MutableUdpRelay:
    """UDP relay for a vehicle's GCS link: the bridge talks to 127.0.0.1:port; the
    relay talks to `target` from `local_port` (the fixed port PX4 locks to); while
    :attr:`muted`, datagrams are dropped both ways, and any datagram holding a
    message for which ``drop(msg, from_client)`` is true is dropped too."""

    def __init__(
        self,
        target: tuple[str, int],
        local_port: int = 0,
        drop: Callable[[object, bool], bool] | None = None,
    ) -> None:
        self.target, self.muted, self.drop = target, False, drop
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        self.port = self._front.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", local_port))
        self._client = None
        self._stop = threading.Event()
        threading.Thread(target=self._pipe, args=(self._front, True), daemon=True).start()
        threading.Thread(target=self._pipe, args=(self._back, False), daemon=True).start()

    def _pipe(self, sock: socket.socket, from_client: bool) -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if from_client:
                self._client = addr
            if self.muted:
                continue
            if self.drop is not None:
                msgs = parser.parse_buffer(data) or []
                if any(self.drop(m, from_client) for m in msgs):
                    continue
            with contextlib.suppress(OSError):
                if from_client:
                    self._back.sendto(data, self.target)
                elif self._client is not None:
                    self._front.sendto(data, self._client)

    def close(self) -> None:
        self._stop.set()
        self._front.close()
        self._back.close()


class StallFirstUpload:
    """A drop rule for :class:`MutableUdpRelay`: every mission item after the first
    that the ground station sends within `window_s` of its first MISSION_COUNT is
    lost (its answers to the vehicle's requests, all of them, as on a link too busy
    to carry them), so that the first upload fails whoever gives up first; later
    uploads pass. Counts what it dropped."""

    def __init__(self, window_s: float = 4.0) -> None:
        self.window_s = window_s
        self.started: float | None = None
        self.dropped = 0

    def __call__(self, msg, from_client: bool) -> bool:
        if not from_client:
            return False
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and self.started is None:
            self.started = time.monotonic()
        if self.started is None or time.monotonic() - self.started > self.window_s:
            return False
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and msg.seq >= 1:
            self.dropped += 1
            return True
        return False
