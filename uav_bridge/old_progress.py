"""Where the old mission really is when a new one takes over: a fresh MISSION_CURRENT.

At a lead point the agent replaces the mission [A, release, ...] by [A, release,
B, release, ...] and must choose the item the new one starts at: A's waypoint,
or B's if the old mission has released A meanwhile. The reports of that release
(MISSION_ITEM_REACHED, the gripper's STATUSTEXT) are single messages, and on a
lossy link each can be lost; the streamed MISSION_CURRENT may be seconds old.
Started at A's waypoint after A was released, the vehicle flies back and drops a
second kit there (seen at 20 % loss in ``mrta demo``: 4 in 300 tasks).

So once the divert has stopped the old mission (no item of it runs any more),
:func:`read_old_current` asks the vehicle for its MISSION_CURRENT now
(MAV_CMD_REQUEST_MESSAGE, re-sent while none comes, as the request or the answer
may be lost; the stream's next report counts as well) and keeps the first one
that arrives after the divert's ACK. Read before the upload, it is the old
mission's item on both autopilots (PX4 swaps the mission at the upload's final
ACK; ArduPilot writes items in place and keeps its index). The agent asks
:func:`old_current` when it chooses the start item: past A's release, A is done.
"""

from __future__ import annotations

import time
import weakref

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["FRESH_CURRENT_TIMEOUT_S", "ask_mission_current", "old_current", "read_old_current"]

#: Wall seconds to wait for a MISSION_CURRENT after the divert.
FRESH_CURRENT_TIMEOUT_S = 2.0

_MIN_PERIOD_S, _MAX_PERIOD_S = 0.05, 0.5

# vehicle -> the old mission's current item after its last divert (None: no report).
_after_divert: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def ask_mission_current(vehicle, period_s: float, timeout_s: float) -> int | None:
    """Ask `vehicle` for its MISSION_CURRENT until one arrives; its item, or None.

    MAV_CMD_REQUEST_MESSAGE is re-sent every `period_s` (within 50..500 ms) while
    no report comes, as the request or the answer may be lost; the stream's next
    report counts as well. None when nothing came within `timeout_s`, or the
    vehicle cannot be asked.
    """
    request = getattr(vehicle, "request_message", None)
    tracker = getattr(vehicle, "tracker", None)
    if request is None or not hasattr(tracker, "snapshot"):
        return None
    since = tracker.current_reports
    period = min(max(period_s, _MIN_PERIOD_S), _MAX_PERIOD_S)
    deadline = time.monotonic() + timeout_s
    next_request = 0.0
    while time.monotonic() < deadline:
        if tracker.current_reports > since:
            return tracker.snapshot().mission_current
        if time.monotonic() >= next_request:
            request(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)
            next_request = time.monotonic() + period
        time.sleep(0.005)
    return None


def read_old_current(vehicle, round_trip_s: float) -> int | None:
    """Ask for MISSION_CURRENT until one arrives (:func:`ask_mission_current`);
    remember and return its item.

    Parameters
    ----------
    vehicle : uav_bridge.Vehicle
        Just diverted (its old mission stopped).
    round_trip_s : float
        How long the divert's command took: the request is re-sent at that
        period (within 50..500 ms).

    Returns
    -------
    int or None
        The item, or None when no report came within
        :data:`FRESH_CURRENT_TIMEOUT_S` (or the vehicle cannot be asked).
    """
    seq = ask_mission_current(vehicle, round_trip_s, FRESH_CURRENT_TIMEOUT_S)
    _remember(vehicle, seq)
    return seq


def old_current(vehicle) -> int | None:
    """The old mission's item read after the last divert of `vehicle`, if any."""
    try:
        return _after_divert.get(vehicle)
    except TypeError:  # not weakly referenceable: never remembered
        return None


def _remember(vehicle, seq: int | None) -> None:
    try:
        _after_divert[vehicle] = seq
    except TypeError:
        pass
