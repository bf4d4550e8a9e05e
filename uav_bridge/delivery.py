"""When a kit counts as delivered: the vehicle's own reports, of the mission it flies now.

A task is delivered when the vehicle reached the victim's waypoint and the
release item ran there. What the autopilots report differs (seen on SITL):

==================================  =========================  ===============================
report                              PX4 (SIH SITL)             ArduCopter SITL
==================================  =========================  ===============================
MISSION_ITEM_REACHED, NAV item      yes (repeated, ~1 Hz)      yes, once ("Reached command #N")
MISSION_ITEM_REACHED, DO item       yes                        never
STATUSTEXT of a DO_GRIPPER release  no                         "Gripper Released" every time;
                                                               "Gripper load released" when the
                                                               servo changes state
MISSION_CURRENT                     the item flown             the NAV item flown (DO items are
                                                               run on the way and never shown)
==================================  =========================  ===============================

So a release is confirmed by, in this order of preference:

- ``item_reached``: MISSION_ITEM_REACHED of the release item (PX4);
- ``gripper``: the vehicle's own gripper report (STATUSTEXT) after the victim's
  waypoint was reached (ArduPilot);
- ``later_item``: MISSION_ITEM_REACHED of a later item (items run in order, so a
  lost report of the release still leaves this one);
- ``progress``: MISSION_CURRENT moving past the release item after it was seen at
  or before it (when allowed: a lost message on a lossy link loses no delivery).

Only reports that arrived after the mission took over (:attr:`ReleaseWatch.since`)
count: an item of a replaced mission never confirms a task of the new one. Nor
does a report of an item the mission does not have (:attr:`ReleaseWatch.count`):
the vehicle filters those already (:mod:`uav_bridge.report_filter`, with where a
report may come from), and the watch does not rely on it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["GRIPPER_RELEASED", "ReleaseWatch"]

#: ArduCopter's STATUSTEXTs for a gripper release (ModeAuto::do_gripper and AP_Gripper).
GRIPPER_RELEASED = re.compile(r"^gripper (load )?released?\b", re.IGNORECASE)


@dataclass
class ReleaseWatch:
    """Evidence of one task's release in the mission flown now.

    Parameters
    ----------
    waypoint, release : int
        Seqs of the victim's waypoint and of the release item after it.
    since : float
        ``time.perf_counter()`` from which reports belong to this mission.
    by_progress : bool
        Whether MISSION_CURRENT moving past the release item confirms it.
    count : int or None
        Items of the mission; a report of seq `count` or beyond confirms nothing.

    Attributes
    ----------
    how : str or None
        How the release was confirmed (see the module docs), once it was.
    reached_at : float or None
        When the victim's waypoint was reported reached.
    """

    waypoint: int
    release: int
    since: float
    by_progress: bool = True
    count: int | None = None
    how: str | None = None
    reached_at: float | None = None
    confirmed_at: float | None = None
    low_seen: bool = False

    def _in_mission(self, seq: int) -> bool:
        return seq >= 0 and (self.count is None or seq < self.count)

    def _confirm(self, how: str, at: float) -> bool:
        self.how, self.confirmed_at = how, at
        return True

    def reached(self, seq: int, at: float) -> bool:
        """MISSION_ITEM_REACHED `seq` arrived at `at`; True if this confirms the release."""
        if self.how is not None or at < self.since or not self._in_mission(seq):
            return False
        if seq == self.waypoint:
            self.reached_at = at if self.reached_at is None else self.reached_at
            return False
        if seq == self.release:
            return self._confirm("item_reached", at)
        if seq > self.release:
            return self._confirm("later_item", at)
        return False

    def text(self, text: str, at: float) -> bool:
        """A STATUSTEXT arrived; a gripper release after the waypoint confirms."""
        if self.how is not None or at < self.since or self.reached_at is None:
            return False
        if GRIPPER_RELEASED.match(text.strip()):
            return self._confirm("gripper", at)
        return False

    def current(self, seq: int | None, at: float, *, fresh: bool = False) -> bool:
        """MISSION_CURRENT is `seq` as of `at`; True if it moved past the release item.

        A streamed report past the release counts only after one at or before it
        was seen (it may be a late report of the mission before). A `fresh` one,
        asked for after the mission stopped and known to be of this mission
        (:func:`uav_bridge.old_progress.read_old_current`), counts by itself: the
        earlier low reports may all have been lost on a lossy link (seen in
        ``mrta demo`` at 20 % loss: the vehicle was sent back to a victim it had
        served, and a second kit dropped there).
        """
        if self.how is not None or seq is None or at < self.since or not self.by_progress:
            return False
        if not self._in_mission(seq):
            return False
        if seq <= self.release:
            self.low_seen = True
            return False
        return (self.low_seen or fresh) and self._confirm("progress", at)
