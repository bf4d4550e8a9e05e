"""Which messages of a vehicle's system id the bridge believes: the rules, and the drop counts.

A MAVLink system id is a number anyone can put in a frame. On a UDP link
(``udpin`` answers whoever sends) another process that writes
MISSION_ITEM_REACHED with the vehicle's id would otherwise make the agent book
deliveries that never happened. So a message of a known vehicle's system id is
taken only when all of these hold:

=============  ==================================================================
rule           a message is dropped (and counted under that name) when
=============  ==================================================================
``component``  it comes from a component other than the one whose HEARTBEAT made
               the vehicle (the autopilot, MAV_COMP_ID_AUTOPILOT1 = 1 normally).
               Other components' own HEARTBEATs (a camera, a gimbal) are ignored
               without being counted: they are normal on PX4 and ArduPilot.
``address``    it arrives on another link, or from another peer address (UDP
               ip:port, TCP connection), than the vehicle's autopilot HEARTBEATs.
``seq``        it is MISSION_ITEM_REACHED or MISSION_CURRENT for an item the
               mission the bridge uploaded last does not have (seq >= its count).
``unsigned``   signing is on (:mod:`uav_bridge.signing`) and the vehicle signs,
               but the message carries no signature.
``bad_signature``  signing is on and the signature, or its timestamp, is wrong.
``insane``     a field of a telemetry message is outside its valid range (a
               latitude of 214 degrees, a battery at 250 %:
               :mod:`uav_bridge.telemetry_check`).
=============  ==================================================================

The vehicle's address moves only with its autopilot HEARTBEAT, and only once the
old address has been silent for the connection's ``lost_timeout`` (a reconnect: a
restarted SITL, a new TCP connection); while both send, the newcomer is dropped and
:class:`~uav_bridge.sysids.HeartbeatSources` reports the clash.

PX4 SITL (seen, see :mod:`uav_bridge.autopilot_habits`): every message of one
MAVLink instance leaves from that instance's own UDP port (18570+N for the GCS
link), and its other components' traffic on that link carries component ids of
their own, so the address and component rules hold for all of the autopilot's
own reports. The seq rule knows the count only of a mission this bridge
uploaded; before that (``mrta download`` of a mission already on board) no seq
is dropped.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

from uav_bridge.signing import UNSIGNED_ALLOWED

__all__ = ["REPORTS", "DropCounts", "ReportFilter"]

#: Messages that say how far the vehicle is in its mission.
REPORTS = frozenset({"MISSION_ITEM_REACHED", "MISSION_CURRENT"})


@dataclass
class DropCounts:
    """Messages of one vehicle's system id dropped, per reason (see the module docs)."""

    component: int = 0
    address: int = 0
    seq: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    insane: int = 0

    @property
    def total(self) -> int:
        return sum(asdict(self).values())

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def add(self, other: DropCounts) -> None:
        for name, value in asdict(other).items():
            setattr(self, name, getattr(self, name) + value)


class ReportFilter:
    """The accept rules for one vehicle (see the module docs).

    Parameters
    ----------
    link, peer
        Where the vehicle's first HEARTBEAT came from.
    compid : int
        The component that sent it.
    silent_s : float
        How long the vehicle's address must be silent before a HEARTBEAT from
        another one moves it there.
    signing : bool
        Whether the connection signs (:mod:`uav_bridge.signing`).

    Attributes
    ----------
    signs : bool
        A message signed with the fleet key came from the vehicle: from then on
        its unsigned messages are dropped, HEARTBEATs included.
    """

    def __init__(self, link, peer, compid: int, silent_s: float, signing: bool = False) -> None:
        self.signing = signing
        self.signs = False
        self.link = link
        self.peer = peer
        self.compid = compid
        self.silent_s = silent_s
        self.drops = DropCounts()
        #: Items of the mission the bridge uploaded last (None: none uploaded).
        self.mission_count: int | None = None
        self._last_heartbeat = time.monotonic()

    def from_vehicle(self, link, msg, peer, now: float | None = None) -> bool:
        """Whether `msg` (of the vehicle's system id) comes from its autopilot, where it is.

        An autopilot HEARTBEAT from a new address moves the vehicle there once the
        old address has been silent for `silent_s`.
        """
        heartbeat = msg.get_type() == "HEARTBEAT"
        if msg.get_srcComponent() != self.compid:
            if not heartbeat:
                self.drops.component += 1
            return False
        now = time.monotonic() if now is None else now
        if link is not self.link or peer != self.peer:
            if not (heartbeat and now - self._last_heartbeat > self.silent_s):
                self.drops.address += 1
                return False
            self.link, self.peer = link, peer  # a reconnect
        if heartbeat:
            self._last_heartbeat = now
        return True

    def signed_enough(self, msg) -> bool:
        """With signing on: whether `msg` (from the vehicle) is signed, or may be unsigned."""
        if not self.signing:
            return True
        if getattr(msg, "_signed", False):
            self.signs = True
            return True
        if msg.get_msgId() in UNSIGNED_ALLOWED:
            return True
        if msg.get_type() == "HEARTBEAT" and not self.signs:
            return True  # not keyed yet: found, then keyed (uav_bridge.signing)
        self.drops.unsigned += 1
        return False

    def rejected(self, *, signed: bool) -> None:
        """The link's parser refused a frame of this vehicle's id for its signature."""
        if signed:
            self.drops.bad_signature += 1
        else:
            self.drops.unsigned += 1

    def uploading(self, count: int) -> None:
        """A mission of `count` items is going up: until it is verified, the vehicle
        may report from either (PX4 flies the new one from its ACK on, ArduPilot
        holds a mix while the upload runs), so the larger count holds meanwhile."""
        if self.mission_count is not None:
            self.mission_count = max(self.mission_count, count)

    def in_mission(self, msg) -> bool:
        """Whether a mission report names an item of the mission uploaded last."""
        count = self.mission_count
        if count is None or msg.get_type() not in REPORTS:
            return True
        if 0 <= msg.seq < count:
            return True
        self.drops.seq += 1
        return False
