"""A vehicle found landed at the end of its mission: its index says nothing of releases.

Whoever reconnects to a vehicle that flew on alone (``mrta run --resume``, a
restarted ``mrta agent``, a vehicle back from silence) reads ``MISSION_CURRENT``
to know which releases it is past. ArduCopter resets its mission on every
disarm (``AP_Arming_Copter::disarm`` calls ``mission.reset()``): after the
mission's NAV_LAND its land detector disarms it and, still in AUTO,
``MISSION_CURRENT`` says item 1 again ("Mission: 1 Takeoff") with the mission
state still ACTIVE. Seen on ArduCopter SITL (master of July 2025): items 0-5,
the release at 3, then ``seq 1, total 5, mission_state 3`` on the ground. Read
as progress, each release looks still ahead: the resumed run adopted the
flight, the vehicle flew it again, and the victim got a second kit (seen once
in ``tests/test_sitl_resume.py``, in a full test run, when the resumed run
came up after a landing; it passed in six runs alone).

So on ArduPilot a vehicle in AUTO, disarmed on the ground within
:data:`END_M` of its mission's landing point, has flown that mission to its
end if it was started (the caller says whether it knows that). PX4 keeps its
index at the landing item, and it is read as it is.

Limit: a started mission whose take-off failed, the vehicle disarmed where it
stood at the depot, looks the same; its releases are then counted made. That
needs the take-off to fail while no ground station listened; the vehicle's
own index cannot tell the two apart.
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink

from mission.geodesy import metres_between

__all__ = ["END_M", "ran_to_its_end"]

#: Metres between the vehicle and its mission's landing point for it to be there.
END_M = 30.0


def _landing_point(items: Sequence) -> tuple[float, float] | None:
    """(lat, lon) of the mission's last item if it is a NAV_LAND with a position."""
    if not items:
        return None
    last = items[-1]
    if last.command != mavlink.MAV_CMD_NAV_LAND or (last.x, last.y) == (0, 0):
        return None
    return last.x / 1e7, last.y / 1e7


def ran_to_its_end(vehicle, items: Sequence) -> bool:
    """Is `vehicle` on the ground at the end of the started mission `items`,
    its index reset by the disarm that ended it?

    Parameters
    ----------
    vehicle : Vehicle
        The reconnected vehicle (its ``autopilot`` and ``telemetry``).
    items : sequence of MissionItem
        The mission on board, known to have been started.

    Returns
    -------
    bool
        True for an ArduPilot vehicle in AUTO, disarmed, on the ground within
        :data:`END_M` of the mission's landing point: every item of the mission
        has run, whatever ``MISSION_CURRENT`` says. False otherwise (then the
        index is the mission's progress, as on PX4).
    """
    if getattr(vehicle, "autopilot", "px4") != "ardupilot":
        return False
    t = vehicle.telemetry
    if t.mode != "AUTO" or t.armed or t.airborne or t.lat is None or t.lon is None:
        return False
    end = _landing_point(items)
    return end is not None and metres_between(end[0], end[1], t.lat, t.lon) <= END_M
