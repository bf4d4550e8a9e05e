"""A vehicle gone silent (no heartbeat) and back: what its agent does.

A vehicle whose heartbeat stops is *lost*: its agent hands its task back
(publishes no claim, status lost) and its peers plan without it; if it comes
back it is sent home (RTL) and rejoins after a refill.
"""

from __future__ import annotations

import contextlib

from uav_bridge.peers import ACTIVE, LOST

__all__ = ["SilentMixin"]


class SilentMixin:
    """Lost and back (a part of :class:`~uav_bridge.agent.Agent`)."""

    def _lose(self, now: float) -> None:
        self._log(
            "lost (no heartbeat)"
            + (f"; task {self.task} handed back" if self.task is not None else "")
            + (f"; next task {self.next_task} handed back" if self.next_task is not None else "")
        )
        self.state, self.status = "lost", LOST
        self.task = self.next_task = None
        self.flight = None
        self._publish()

    def _recover(self, t, now: float) -> None:
        self.status = ACTIVE
        if self._landed_at_depot(t):
            self.state = "idle"
            self._ground_since = now
            self._log("link back, at the depot")
        else:
            self.state = "returning"
            self._log("link back; sent home (RTL) to rejoin after a refill")
            with contextlib.suppress(Exception):
                self.vehicle.return_to_launch()
        self._next_free = (self.depot.copy(), now, 0.0, self.payload)
        self._publish()
