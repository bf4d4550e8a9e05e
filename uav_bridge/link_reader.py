"""One reader thread for all the UDP links of a connection.

A fleet of 100 vehicles is 100 UDP links; with a reader thread each, 100
threads wait on the interpreter lock after every datagram, next to the agents'
threads (issue 15: a decision that computes in 3 ms took 24 ms of wall time,
and an upload's round trips 0.6 ms of CPU in 26 ms). A single thread waiting
on all their sockets at once (:mod:`selectors`: epoll on Linux) reads what
arrived on any of them and hands it to its link, in the order it came.

Streams (TCP, serial) keep a thread each: a few of them, and their reads may
block.
"""

from __future__ import annotations

import logging
import selectors
import threading
from typing import Protocol

__all__ = ["SharedReader"]

log = logging.getLogger("uav_bridge.connection")

# Seconds the thread waits on the sockets before it looks whether it was closed.
POLL_S = 0.2


class _Readable(Protocol):
    def fileno(self) -> int: ...

    def on_readable(self) -> None: ...


class SharedReader:
    """A thread that waits on many sockets and calls ``on_readable()`` of the
    one that is readable, on that thread (it must drain its socket, and it must
    be quick: every other link waits meanwhile).

    Sockets are added and removed from any thread (the selector's own
    registration calls are safe against a wait in progress); the thread starts
    with the first one.
    """

    def __init__(self, name: str = "mavlink links") -> None:
        self._name = name
        self._selector = selectors.DefaultSelector()
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None

    def add(self, source: _Readable) -> None:
        """Watch `source`'s socket from now on."""
        with self._lock:
            if self._closed.is_set():
                raise RuntimeError("the link reader is closed")
            self._selector.register(source.fileno(), selectors.EVENT_READ, source)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
                self._thread.start()

    def remove(self, source: _Readable) -> None:
        """Stop watching `source` (before its socket is closed); idempotent."""
        with self._lock:
            try:
                self._selector.unregister(source.fileno())
            except (KeyError, ValueError, OSError):
                pass

    def __len__(self) -> int:
        return len(self._selector.get_map() or {})

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                events = self._selector.select(POLL_S)
            except (OSError, ValueError):
                if self._closed.is_set():
                    return
                continue
            for key, _ in events:
                try:
                    key.data.on_readable()
                except Exception:
                    # One link's failure must not silence every other one.
                    log.exception("uav_bridge: error reading a link")

    def close(self) -> None:
        """Stop the thread (the sockets are their links' to close). Idempotent."""
        with self._lock:
            if self._closed.is_set():
                return
            self._closed.set()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)
        self._selector.close()
