"""Wire habits of the autopilots, and how the bridge handles each on purpose.

Each row names what was seen on a real autopilot (PX4 SIH SITL, build of
2026-03, "PX4 version 0.0.0"; ArduCopter SITL of 2025-07) and where the bridge
deals with it. The stub's PX4 flavour (:mod:`sim_stub`) copies the PX4 column,
so the stub tests catch regressions; ``tests/test_px4_habits.py`` checks both.

PX4
---
=========================  ===========================================  ==========================
habit                      seen on SITL                                 bridge
=========================  ===========================================  ==========================
UDP peer lock              each UDP link answers only the first         ``udpout`` sends from a
                           ip:port that talked to it, for the whole     fixed local port
                           run ("partner IP" in its log); a second      (:func:`udpout_bind_port`,
                           ``mrta status`` from a new ephemeral port    ``?bind=PORT``), so a new
                           heard nothing. Commands from other ports     Connection is heard again.
                           are still executed, answers go to the
                           locked peer only.
MISSION_ITEM_REACHED x11   once on reaching, then 10 repeats at 1 Hz    ``Vehicle.reached`` and the
                           (simulated time); per PX4's source it stops  callbacks drop a repeat of
                           at the next item reached or a new mission.   the last seq (see below);
                                                                        ``items_reached`` is a set.
COMMAND_ACK x2             DO_GRIPPER that moves the gripper:           ``Vehicle.command`` waits
                           IN_PROGRESS (progress 255), then ACCEPTED    on after IN_PROGRESS, up to
                           1.05 s later; one that finds it already in   `progress_timeout`, with no
                           place: one ACCEPTED at once; a re-send in    re-send; the final ACK is
                           between: TEMPORARILY_REJECTED.               the result.
battery rounding           BATTERY_STATUS.battery_remaining is          range from BATTERY_STATUS
                           rounded, SYS_STATUS's ceil'd: 50 vs 51.      once it reported a percent;
                           SITL drains 100 %/SIM_BAT_DRAIN (60 s)       SYS_STATUS only without it
                           armed, clamps at SIM_BAT_MIN_PCT (50 %).     (no flipping 50/51).
current_battery = -100     SITL's battery reports -1 A, not the         unused by the bridge.
                           -1 "unknown" sentinel.
no mission                 MISSION_CURRENT total 65535, mission_state   :data:`NO_MISSION_TOTAL`
                           1 (NO_MISSION) before any upload.            -> ``mission_total`` 0 and
                                                                        ``mission_current`` None.
version 0.0.0              AUTOPILOT_VERSION.flight_sw_version 0xff     unused by the bridge.
                           (0.0.0, official) from an untagged build.
arm starts the mission     arming in AUTO.MISSION takes off at once,    ``start_mission`` sends
                           from the current item, which an upload       one MISSION_START(first)
                           keeps (a landed sortie: its LAND item);      and no arm: a start
                           after a last waypoint it hovers, armed, in   after the arm came late
                           AUTO.LOITER ("Mission finished,              on a lossy link and sent
                           loitering"). MISSION_START disarmed arms     the vehicle back to item
                           it, in any mode, and flies from `first`.     0 (a kit twice).
=========================  ===========================================  ==========================

MISSION_ITEM_REACHED is sent when the item reached *changes*, and that survives a
new mission: in flight, a vehicle whose last report was seq 0 (the take-off) was
given a new mission and never reported that mission's seq 0 (its first waypoint),
only seq 1, 2, 3 after it (``tests/test_takeover.py``, PX4 SITL). So a delivery
never waits for the waypoint's report on PX4: the release item's report (or a
later item's, or MISSION_CURRENT past it) confirms it (:mod:`uav_bridge.delivery`).

PX4_SIM_SPEED_FACTOR=K runs SIH K times faster (4.7x measured at 5) and scales
all of the above: the repeats come K per wall second, the gripper's final ACK
1/K s later.

ArduPilot SITL (TCP in the tests, so no peer lock): MISSION_ITEM_REACHED for
navigation items only, item 0 is home (``shared/sitl/README.md``); mission
readback is ``uav_bridge.readback``'s business.

Signing (``tests/test_sitl_signing.py``): ArduCopter SITL takes SETUP_SIGNING on
any port and signs on every port at once; it ignores unsigned messages except on
serial0 (channel 0, taken as a secure USB link: an unsigned DO_SET_MODE there was
obeyed with the key set), and the all-zero key switches signing off. PX4 SITL
(this build) ignores SETUP_SIGNING and never signs; ``--signing-key`` is refused
for PX4 vehicles (:mod:`uav_bridge.signing`). On PX4 SITL's GCS link every message
of system 1 came from component 1 and from the link's one UDP port (18570+N), so
:mod:`uav_bridge.report_filter` drops none of them; a few frames of system 0
(unknown message ids) come along and are ignored.

ArduCopter SITL's signing timestamp starts 60 s past the SETUP_SIGNING one and then
follows its GPS time, which runs at the simulation's speed: at speedup 5 it was
240 s ahead of the wall clock after 70 s. A link takes the larger of its own and
the received timestamps (pymavlink), so the bridge keeps up; a new ground station
is still heard, as ArduPilot knows its stream (link id, system, component) from
before. A vehicle whose timestamps are over a minute *behind* (rebooted, no GPS
time yet) is refused as a replay until it hears a signed message from the bridge,
which moves its timestamp up (the C library, and the stub, take the larger one
too); if it never does, :class:`~uav_bridge.connection.Connection`'s timeout says so.

Repeated MISSION_ITEM_REACHED
-----------------------------
A report is dropped when its seq equals the last one reported since the last
upload or clear. PX4 repeats only its latest item and stops at the next one, so
this drops every copy and nothing else. What it cannot tell from a copy is the
same item reached twice in a row with no other item between (a DO_JUMP onto
the item just reached, a restarted one-item mission): that is reported once.
The bridge's missions have no DO_JUMP, and a restart of a longer mission
reaches another seq first. MISSION_START does not reset it, on purpose: copies
of the previous mission's last item are still arriving then.
"""

from __future__ import annotations

__all__ = [
    "COMMAND_PROGRESS_TIMEOUT_S",
    "NO_MISSION_TOTAL",
    "UDPOUT_BIND_OFFSET",
    "udpout_bind_port",
]

#: MISSION_CURRENT.total of a vehicle without a mission (PX4 sends UINT16_MAX).
NO_MISSION_TOTAL = 65535

#: A ``udpout`` link sends from local port remote + this (remote - this above
#: 65535 - this): PX4 SITL's GCS link 18570+N gets 24570+N, its API link
#: 14580+N gets 20580+N.
UDPOUT_BIND_OFFSET = 6000

#: Seconds a command may stay IN_PROGRESS before its final COMMAND_ACK
#: (PX4's gripper takes about 1 s).
COMMAND_PROGRESS_TIMEOUT_S = 10.0


def udpout_bind_port(remote_port: int) -> int:
    """The default local port of a ``udpout`` link to `remote_port`.

    Deterministic, so that a reconnect (a new Connection, the same ``mrta``
    command run again) sends from the address PX4 locked onto.

    Examples
    --------
    >>> udpout_bind_port(18570), udpout_bind_port(14581), udpout_bind_port(60000)
    (24570, 20581, 54000)
    """
    if not 0 < remote_port <= 65535:
        raise ValueError(f"remote port must be in 1..65535, got {remote_port}")
    up = remote_port + UDPOUT_BIND_OFFSET
    return up if up <= 65535 else remote_port - UDPOUT_BIND_OFFSET
