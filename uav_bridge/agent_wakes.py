"""When an agent steps: on news, on its vehicle's turning points, at the times it knows of.

An agent's step (:meth:`~uav_bridge.agent.Agent._step`) reads its vehicle's
telemetry and its view of the swarm, and acts. It used to run every 50 ms
whatever happened: 100 agents in one process made 2000 wake-ups a second, each
taking the interpreter lock, and the one thread that reads every vehicle's link
waited behind them. In ``mrta demo --vehicles 100 --tasks 1000`` (issue 15) a
datagram waited 4 ms for it at the median, 62 ms at the 90th percentile and
183 ms at the 99th (kernel receive timestamps against the time it was read),
and the decision -> upload ACK median was 57-345 ms from run to run: an upload
is a dozen round trips, each through that thread.

An agent now steps when

- a peer's news may concern it (:meth:`~uav_bridge.agent.Agent._nudge`);
- its vehicle reports a release (MISSION_ITEM_REACHED, the gripper's STATUSTEXT);
- its vehicle arms or disarms, takes off or lands, moves to another mission item,
  or is heard again after it counted as lost (:meth:`uav_bridge.Vehicle.on_change`);
- a time it knows of comes (:meth:`WakesMixin._soon`): its lead point (the
  distance to its task, flown at cruise speed, down to the lead time), the end
  of a turn-around, the release of the next task announced, a retry, a grace
  period running out, the end of a silent vehicle's hold;
- and at least every :data:`FALLBACK_S`, for what comes with no event: the first
  position at the start, a link going quiet, a peer's hold running out, an
  operator's confirmation of a battery swap.
"""

from __future__ import annotations

import math
import time

__all__ = ["FALLBACK_S", "FIRST_STEP_S", "MIN_WAIT_S", "WakesMixin"]

#: Wall seconds between two steps when nothing is due sooner.
FALLBACK_S = 0.25
#: Wall seconds from the loop's start to its first step (sooner on news), as
#: the 20 Hz loop had them: agents started together decide first in the same
#: order as before, each with the states its peers published meanwhile.
FIRST_STEP_S = 0.05
#: The shortest wait for a time that is due: a lead point approached while the
#: vehicle hovers would otherwise be stepped for as fast as the loop can go.
MIN_WAIT_S = 0.02
#: A lead point is stepped for after this share of the time the vehicle needs
#: at cruise speed to come within the lead time: it may fly faster than cruise
#: for a while (a stub at full speed, wind), never slower for long.
APPROACH = 0.7


class WakesMixin:
    """The times of an agent's next step (a part of :class:`~uav_bridge.agent.Agent`)."""

    _due: float = math.inf

    def _first_step(self) -> None:
        """The loop starts: its first step comes :data:`FIRST_STEP_S` later."""
        self._due = time.perf_counter() + FIRST_STEP_S

    def _wait_s(self) -> float:
        """Wall seconds the loop may wait for news before the next step is due."""
        return min(FALLBACK_S, max(0.0, self._due - time.perf_counter()))

    def _soon(self, seconds: float) -> None:
        """Step again within `seconds` of wall time (at least :data:`MIN_WAIT_S`)."""
        due = time.perf_counter() + max(seconds, MIN_WAIT_S)
        if due < self._due:
            self._due = due

    def _soon_min(self, minutes: float) -> None:
        """Step again within `minutes` of mission time."""
        self._soon(minutes * 60.0 / self.clock.speedup)

    def _lead_due(self, eta_min: float, lead_min: float) -> None:
        """The lead point lies ahead: step again as the vehicle nears it."""
        self._soon_min(APPROACH * (eta_min - lead_min))

    def _on_vehicle_change(self) -> None:
        # Reader thread: only wake the loop.
        self._wake.set()
