"""Vehicle side of the MAVLink mission protocol (upload, download, clear).

Follows https://mavlink.io/en/services/mission.html as an autopilot does:

- Upload: MISSION_COUNT starts a transfer; the vehicle requests every item with
  MISSION_REQUEST_INT (the legacy MISSION_REQUEST for ArduPilot, or for PX4 once
  the client answered with a legacy MISSION_ITEM), re-requests after
  ``item_timeout_s`` and gives up after ``give_up_s`` without an item (PX4:
  250 ms and 5 s; ArduPilot: 1 s and 8 s) or, without it, ``retries``
  re-requests. ArduPilot then sends MAV_MISSION_OPERATION_CANCELLED and says
  "Mission upload timeout" (MissionItemProtocol::update); PX4 sends no ACK, only
  "Operation timeout" (MavlinkMissionManager::check_active_mission), so that the
  uploader learns of it from the answer to its next item. Items are taken in order only, as both
  autopilots do (ArduPilot MissionItemProtocol.cpp, PX4 mavlink_mission.cpp):
  a duplicate or an item out of order (beyond the count too) gets MISSION_ACK
  MAV_MISSION_INVALID_SEQUENCE from ArduPilot, which goes on with the upload,
  and is ignored by PX4. PX4 (an atomic upload):
  the new mission replaces the old one only when the last item has arrived and
  every item was accepted, so a failed or abandoned upload leaves the old
  mission as it was. ArduPilot: MISSION_COUNT truncates the mission to the new
  length and each item is written in place as it arrives (in order), so the
  vehicle flies a mix of old and new items until the upload is over, and a
  failed upload leaves what was written (home at seq 0 is never overwritten).
- Repeats: a MISSION_COUNT again from the uploader restarts the upload on
  ArduPilot; PX4 asks for item 0 again if it has none yet, else answers
  MAV_MISSION_ERROR (busy) and goes on. A MISSION_COUNT from another client
  during an upload gets DENIED (ArduPilot) or ERROR (PX4). An item when no
  upload runs: PX4 answers the last item of the upload just finished with
  ACCEPTED again (its final ACK was lost), anything else with ERROR; ArduPilot
  always with ERROR ("not receiving").
- Errors end the transfer with one MISSION_ACK: NO_SPACE for a count above the
  vehicle's capacity, UNSUPPORTED_FRAME / UNSUPPORTED / INVALID_PARAMx from
  :func:`sim_stub.mission_store.check_item`, UNSUPPORTED for fence and rally
  transfers (only missions are supported), DENIED while uploads are refused
  (fault injection).
- Download: MISSION_REQUEST_LIST is answered with MISSION_COUNT, each request
  with the item in the form asked for (MISSION_ITEM_INT or MISSION_ITEM); a
  request beyond the count gets INVALID_SEQUENCE. Serving a download needs no
  state, so a client may re-request any item at any time.
- During an upload the vehicle serves no download and no clear: ArduPilot
  answers MISSION_REQUEST_LIST and MISSION_REQUEST_INT with DENIED and
  MISSION_CLEAR_ALL with ERROR, PX4 ignores them; the upload goes on. A
  MISSION_ACK with MAV_MISSION_OPERATION_CANCELLED from the client ends it (on
  PX4 from the uploader only). This is how an uploader that restarted ends the
  upload it left (PX4 answers its MISSION_COUNT with ERROR meanwhile).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import Flavour
from sim_stub.mission_store import MissionItem, check_item, home_item, stored_form

__all__ = ["MissionServer"]

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
_MISSION_ONLY = frozenset({MISSION})
_CLEARABLE = frozenset({MISSION, mavlink.MAV_MISSION_TYPE_ALL})

ERROR = mavlink.MAV_MISSION_ERROR
DENIED = mavlink.MAV_MISSION_DENIED

_HANDLED = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST",
        "MISSION_REQUEST_INT",
        "MISSION_CLEAR_ALL",
        "MISSION_ACK",
    }
)


@dataclass
class _Upload:
    client: tuple[int, int]
    count: int
    legacy: bool
    items: dict[int, MissionItem] = field(default_factory=dict)
    last_request: float = 0.0
    last_heard: float = 0.0
    retries: int = 0
    written: int = 0  # items before this seq are in the mission (non-atomic uploads)

    def lowest_missing(self) -> int:
        for seq in range(self.count):
            if seq not in self.items:
                return seq
        return self.count


class MissionServer:
    """Mission transfers of one vehicle.

    Parameters
    ----------
    flavour : Flavour
        PX4 or ArduPilot habits (home at seq 0, legacy requests, plain frames).
    mav : pymavlink MAVLink
        Encoder of the vehicle (its system and component ids).
    send : callable(message)
        Sends an encoded message to the vehicle's peers.
    home : callable() -> (lat, lon, alt_amsl)
        The vehicle's home, for ArduPilot's item 0.
    on_mission : callable(list of MissionItem)
        Called with the new mission after a complete upload or a clear.
    on_write : callable(list of MissionItem, int or None), optional
        For a flavour without atomic uploads: called with the mission each time
        an upload changes it in place, with the sequence number of the item
        written (None for the truncation at MISSION_COUNT).
    max_items : int
        Capacity; a larger MISSION_COUNT gets MAV_MISSION_NO_SPACE.
    item_timeout_s, retries : float, int
        Re-request period and how many re-requests without an answer end the
        upload (wall-clock: they face a real client on a real link).
    give_up_s : float, optional
        Instead of `retries`: the upload ends after this long without an item
        (as PX4 and ArduPilot do; see ``Flavour.mission_give_up_s``).
    say : callable(severity, text), optional
        Sends a STATUSTEXT (the vehicle's, so that it is also kept in its log).
    """

    def __init__(
        self,
        flavour: Flavour,
        mav: mavlink.MAVLink,
        send: Callable[[object], None],
        home: Callable[[], tuple[float, float, float]],
        on_mission: Callable[[list[MissionItem]], None],
        *,
        on_write: Callable[[list[MissionItem], int | None], None] | None = None,
        max_items: int = 500,
        item_timeout_s: float = 0.25,
        retries: int = 5,
        give_up_s: float | None = None,
        say: Callable[[int, str], None] | None = None,
    ) -> None:
        self.flavour = flavour
        self.mav = mav
        self.send = send
        self.home = home
        self.on_mission = on_mission
        self.on_write = on_write
        self.max_items = max_items
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.give_up_s = give_up_s
        self.say = say if say is not None else self._say
        self.items: list[MissionItem] = []  # the committed mission (no home item)
        self.refuse_uploads = False
        self.uploads_completed = 0
        self.uploads_failed = 0
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, float] | None = None

    def _say(self, severity: int, text: str) -> None:
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # What a client sees ------------------------------------------------------------

    def wire_items(self) -> list[MissionItem]:
        """The mission as a download returns it (with ArduPilot's home at seq 0)."""
        if not self.flavour.home_in_mission:
            return list(self.items)
        return [home_item(*self.home()), *self.items]

    @property
    def count(self) -> int:
        """Length of :meth:`wire_items`, without building the home item."""
        return self.flavour.first_item + len(self.items)

    # Dispatch -----------------------------------------------------------------------

    def handles(self, msg_type: str) -> bool:
        return msg_type in _HANDLED

    def handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self._on_count(msg, client, now)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(msg, client, now)
        elif kind == "MISSION_REQUEST_LIST":
            self._on_request_list(msg, client)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(msg, client)
        elif kind == "MISSION_CLEAR_ALL":
            self._on_clear(msg, client)
        elif kind == "MISSION_ACK":
            up = self._upload
            if up and msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
                # PX4 takes a cancel from its transfer partner only (handle_mission_ack).
                if self._ardupilot or client == up.client:
                    self._fail()

    def tick(self, now: float) -> None:
        up = self._upload
        if up is None or now - up.last_request < self.item_timeout_s:
            return
        silent_too_long = (
            up.retries >= self.retries
            if self.give_up_s is None
            else now - up.last_heard >= self.give_up_s
        )
        if silent_too_long:
            if self._ardupilot:
                self._ack(up.client, mavlink.MAV_MISSION_OPERATION_CANCELLED)
                self.say(mavlink.MAV_SEVERITY_WARNING, "Mission upload timeout")
            else:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Operation timeout\t")
            self._fail()
            return
        up.retries += 1
        self._request(up, now)

    # Upload ------------------------------------------------------------------------

    def _on_count(self, msg, client, now: float) -> None:
        if self._mission_type(msg, client, _MISSION_ONLY) is None:
            return
        up = self._upload
        if up is not None:
            if client != up.client:  # someone else is uploading
                self._ack(client, DENIED if self._ardupilot else ERROR)
                return
            if not self._ardupilot:
                if not up.items:
                    self._request(up, now)  # PX4: its first request was lost; again
                else:
                    self._ack(client, ERROR)  # PX4: busy, already receiving
                return
            self._fail()  # ArduPilot: the uploader restarts
        if self.refuse_uploads:
            self._ack(client, mavlink.MAV_MISSION_DENIED)
            self.uploads_failed += 1
            return
        count = int(msg.count)
        if count > self.max_items:
            self._ack(client, mavlink.MAV_MISSION_NO_SPACE)
            self.uploads_failed += 1
            return
        if count == 0:
            self._commit([], client)
            return
        up = _Upload(
            client=client, count=count, legacy=self.flavour.legacy_item_request, last_heard=now
        )
        self._upload = up
        if not self.flavour.atomic_upload:
            del self.items[max(0, count - self.flavour.first_item) :]
            self._edited(None)
        self._request(up, now)

    def _on_item(self, msg, client, now: float) -> None:
        if int(getattr(msg, "mission_type", MISSION)) != MISSION:
            return
        up = self._upload
        seq = int(msg.seq)
        if up is None:
            done = self._last_done
            if not self._ardupilot and done and done[0] == client and done[1] == seq:
                # PX4: the client missed our final ACK and sent the last item again.
                self._ack(client, mavlink.MAV_MISSION_ACCEPTED)
            else:
                self._ack(client, ERROR)  # no upload running ("not receiving")
            return
        if client != up.client:
            if self._ardupilot:
                self._ack(client, DENIED)
            return
        if msg.get_type() == "MISSION_ITEM":
            up.legacy = True  # PX4 answers a legacy client in kind
        if seq != up.lowest_missing():
            # Items are taken in order only. A duplicate or one out of order:
            # ArduPilot says so and goes on; PX4 ignores it (its timer asks again).
            if self._ardupilot:
                self._ack(up.client, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = MissionItem.from_message(msg)
        skip_check = self.flavour.home_in_mission and seq == 0  # replaced by home
        result = mavlink.MAV_MISSION_ACCEPTED if skip_check else check_item(item, self.flavour)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._ack(up.client, result)
            self._fail()
            return
        up.items[seq] = item
        up.retries = 0
        up.last_heard = now
        if len(up.items) == up.count:
            first = self.flavour.first_item
            self._last_done = (up.client, up.count - 1, now)
            self._upload = None
            if self.flavour.atomic_upload:
                items = [stored_form(up.items[s], self.flavour) for s in range(first, up.count)]
                self._commit(items, up.client)
            else:
                self.uploads_completed += 1
                self._ack(up.client, mavlink.MAV_MISSION_ACCEPTED)
                self._write(up)  # after the ACK, as ArduCopter SITL reports it
        else:
            self._request(up, now)
            if not self.flavour.atomic_upload:
                self._write(up)

    def _write(self, up: _Upload) -> None:
        """Write the items that arrived, in order, into the mission (ArduPilot)."""
        first = self.flavour.first_item
        while up.written in up.items:
            seq = up.written
            up.written += 1
            if seq < first:
                continue  # home: the vehicle keeps its own
            item = stored_form(up.items[seq], self.flavour)
            k = seq - first
            if k < len(self.items):
                self.items[k] = item
            else:
                self.items.append(item)
            self._edited(seq)

    def _edited(self, seq: int | None) -> None:
        if self.on_write is not None:
            self.on_write(list(self.items), seq)

    def _request(self, up: _Upload, now: float) -> None:
        seq = up.lowest_missing()
        sysid, compid = up.client
        if up.legacy:
            msg = self.mav.mission_request_encode(sysid, compid, seq, MISSION)
        else:
            msg = self.mav.mission_request_int_encode(sysid, compid, seq, MISSION)
        up.last_request = now
        self.send(msg)

    def _commit(self, items: list[MissionItem], client) -> None:
        self.items = items
        self.uploads_completed += 1
        self._ack(client, mavlink.MAV_MISSION_ACCEPTED)
        self.on_mission(list(items))

    def _fail(self) -> None:
        self._upload = None
        self.uploads_failed += 1

    # Download and clear --------------------------------------------------------------

    def _on_request_list(self, msg, client) -> None:
        if self._mission_type(msg, client, _MISSION_ONLY) is None:
            return
        if self._busy(client):
            return
        self.send(self.mav.mission_count_encode(*client, self.count, MISSION))

    def _on_request(self, msg, client) -> None:
        if self._mission_type(msg, client, _MISSION_ONLY) is None:
            return
        if self._busy(client):
            return
        items = self.wire_items()
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._ack(client, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = items[seq]
        if msg.get_type() == "MISSION_REQUEST":
            encode, (x, y) = self.mav.mission_item_encode, it.legacy_xy()
        else:
            encode, (x, y) = self.mav.mission_item_int_encode, (it.x, it.y)
        out = encode(
            *client,
            seq,
            it.frame,
            it.command,
            it.current,
            it.autocontinue,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            x,
            y,
            it.z,
            MISSION,
        )
        self.send(out)

    def _on_clear(self, msg, client) -> None:
        mission_type = self._mission_type(msg, client, _CLEARABLE)
        if mission_type is None:
            return
        if self._upload is not None:
            # Not while receiving: ArduPilot answers MAV_MISSION_ERROR, PX4 nothing.
            if self._ardupilot:
                self._ack(client, ERROR, mission_type)
            return
        if self.refuse_uploads:
            self._ack(client, mavlink.MAV_MISSION_DENIED, mission_type)
            return
        self.items = []
        self._ack(client, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        self.on_mission([])

    @property
    def _ardupilot(self) -> bool:
        return self.flavour.name == "ardupilot"

    def _busy(self, client) -> bool:
        """A download asked for during an upload: ArduPilot refuses it (DENIED),
        PX4 ignores it ("already active"); the upload goes on."""
        if self._upload is None:
            return False
        if self._ardupilot:
            self._ack(client, DENIED)
        return True

    def _mission_type(self, msg, client, allowed: frozenset[int]) -> int | None:
        """The message's mission type, or None once one outside `allowed` is refused."""
        mission_type = int(getattr(msg, "mission_type", MISSION))
        if mission_type in allowed:
            return mission_type
        self._ack(client, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        return None

    def _ack(self, client, result: int, mission_type: int = MISSION) -> None:
        self.send(self.mav.mission_ack_encode(client[0], client[1], result, mission_type))
