"""Client (ground) side of the MAVLink mission protocol: upload, download, clear.

Follows https://mavlink.io/en/services/mission.html:

* upload: MISSION_COUNT -> the vehicle requests each item (MISSION_REQUEST_INT,
  or the legacy MISSION_REQUEST that ArduPilot still sends, in any order, again
  if it missed one) -> MISSION_ITEM_INT -> MISSION_ACK;
* download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT per item
  -> MISSION_ITEM_INT (or MISSION_ITEM) -> our MISSION_ACK;
* clear: MISSION_CLEAR_ALL -> MISSION_ACK.

Every message that expects an answer is re-sent after a timeout (the spec's
1500 ms for the handshake, 250 ms while items flow). The retry budget is time,
not a count: the spec's schedule of `retries` re-sends at the spec's timeout
(``(retries + 1) * timeout`` without progress, the clock starting afresh
whenever the transfer makes progress), and at least `retries` re-sends. The
wait itself adapts to the link, as TCP's retransmission timer does (RFC 6298:
smoothed round trip + 4 deviations, Karn's rule), bounded by the spec's timeout
above and :data:`MIN_ITEM_TIMEOUT_S` below, so on loopback a lost packet costs a
few tens of milliseconds instead of 250 and a lossy link gets many more tries
within the same budget. It is not doubled on a timeout: on a radio link a loss
is noise, not congestion, and an answer to any copy moves the transfer on. The
handshake (MISSION_COUNT, MISSION_REQUEST_LIST, MISSION_CLEAR_ALL) adapts the
same way once a round trip has been measured, with a higher floor
(:data:`MIN_HANDSHAKE_TIMEOUT_S`), since a vehicle may take a while to prepare
its storage. When the budget is spent the client cancels, as the spec says
(MISSION_ACK with MAV_MISSION_OPERATION_CANCELLED), so that the vehicle goes
back to idle at once instead of after its own timeout.
Re-sent items and re-requests are duplicates the protocol tells both sides to
tolerate: ArduPilot answers a duplicate item with MISSION_ACK
MAV_MISSION_INVALID_SEQUENCE and goes on (the spec: out-of-sequence messages are
recoverable, not errors), and the last item re-sent after its final ACK was lost
with MAV_MISSION_ERROR ("not receiving"; :attr:`Upload.unconfirmed`: only a
read-back can tell). Another MAV_MISSION_ERROR during an upload may be PX4 busy
with an upload from our ids that nobody finishes (a ground station restarted
mid-upload; its re-requests are not answered before ours for item 0): the
upload cancels it, as its transfer partner, and starts again, once. Any other
MISSION_ACK with an error ends the transfer with the :class:`MissionAckError`
subclass that names it (e.g. :class:`MissionNoSpaceError` for
MAV_MISSION_NO_SPACE).

The state machines below run on the link's reader thread, so the answer to a
request leaves within microseconds of its arrival; the calling thread only
sleeps, re-sends on timeouts and collects the result (:func:`run_transfer`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_errors import (  # re-exported: callers catch them from here
    ACK_ERRORS,
    MissionAckError,
    MissionCancelledError,
    MissionDeniedError,
    MissionError,
    MissionGenericError,
    MissionInvalidError,
    MissionInvalidParamError,
    MissionInvalidSequenceError,
    MissionNoSpaceError,
    MissionTimeoutError,
    MissionUnsupportedError,
    MissionUnsupportedFrameError,
    MissionVerifyError,
    ack_error,
)
from uav_bridge.mission_items import MissionItem

__all__ = [
    "ACK_ERRORS",
    "Clear",
    "Download",
    "MissionAckError",
    "MissionCancelledError",
    "MissionDeniedError",
    "MissionError",
    "MissionGenericError",
    "MissionInvalidError",
    "MissionInvalidParamError",
    "MissionInvalidSequenceError",
    "MissionNoSpaceError",
    "MissionTimeoutError",
    "MissionUnsupportedError",
    "MissionUnsupportedFrameError",
    "MissionVerifyError",
    "RttEstimator",
    "Transfer",
    "Upload",
    "ack_error",
    "run_transfer",
]

# The spec's recommended defaults.
TIMEOUT_S = 1.5
ITEM_TIMEOUT_S = 0.25
# The spec recommends 5. Here the least number of re-sends, and with the timeouts
# above the time budget ((RETRIES + 1) * timeout without progress) within which
# the adaptive wait fits many more: at 30 % loss each way 100 of 100 uploads
# verify (benchmarks/loss.py).
RETRIES = 10
MIN_ITEM_TIMEOUT_S = 0.03
#: How soon a vehicle asks again for an item it did not get (PX4: 250 ms, the
#: spec's item timeout; ArduPilot: 1 s).
VEHICLE_RETRY_S = ITEM_TIMEOUT_S
#: ArduPilot's own re-request period (MissionItemProtocol.cpp: 1 s).
SLOW_VEHICLE_RETRY_S = 1.0
# A vehicle answers MISSION_COUNT / REQUEST_LIST / CLEAR_ALL within a few ms on
# loopback and SITL; a copy too many is harmless (ArduPilot restarts, PX4
# re-requests item 0 before any item came; a second clear clears again).
MIN_HANDSHAKE_TIMEOUT_S = 0.05


class RttEstimator:
    """Smoothed round-trip time of one vehicle's link (RFC 6298 style)."""

    def __init__(self) -> None:
        self.srtt: float | None = None
        self.rttvar = 0.0

    def add(self, sample: float) -> None:
        if self.srtt is None:
            self.srtt, self.rttvar = sample, sample / 2
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - sample)
            self.srtt = 0.875 * self.srtt + 0.125 * sample

    def timeout(self, upper: float, floor: float = MIN_ITEM_TIMEOUT_S) -> float:
        """Retransmission timeout: ``srtt + 4·rttvar`` within [floor, upper]."""
        if self.srtt is None:
            return upper
        return min(upper, max(floor, self.srtt + 4 * self.rttvar))


# ----------------------------------------------------------------------------- errors


# ----------------------------------------------------------------------------- transfers


class Peer(Protocol):
    """What a transfer needs of a vehicle: its ids and a way to send to it."""

    sysid: int
    compid: int

    def send(self, msg) -> None: ...


class Transfer:
    """Base of the mission transfers: a small state machine with timeouts.

    Subclasses implement :meth:`begin` and :meth:`handle`; both run under
    :attr:`lock` and end the transfer with :meth:`finish` or :meth:`fail`.
    """

    operation = "transfer"
    #: The message types this transfer listens to.
    accepts: frozenset[str] = frozenset()

    def __init__(
        self,
        peer: Peer,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout: float = TIMEOUT_S,
        item_timeout: float = ITEM_TIMEOUT_S,
        retries: int = RETRIES,
        own_ids: tuple[int, int] = (255, 190),
        rtt: RttEstimator | None = None,
    ) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if timeout <= 0 or item_timeout <= 0:
            raise ValueError("timeouts must be positive")
        self.peer = peer
        self.mission_type = mission_type
        self.timeout = timeout
        self.item_timeout = item_timeout
        self.retries = retries
        self.own_ids = own_ids
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.result: object = None
        self.wait_s = timeout
        self.retries_left = retries
        self._last: object = None
        self._sent_at = time.perf_counter()
        self._clean = False
        self._upper = timeout
        self._adaptive = False
        self._floor = MIN_ITEM_TIMEOUT_S
        self._progress_at = time.perf_counter()
        self.rtt = rtt
        self.resends = 0

    # -- helpers for subclasses
    def send(
        self, msg, wait_s: float, *, adaptive: bool = False, floor: float = MIN_ITEM_TIMEOUT_S
    ) -> None:
        """Send `msg`, remember it for re-sending, and wait up to `wait_s` for the answer
        (less with `adaptive`, from the link's measured round trip)."""
        self._last = msg
        self._upper = wait_s
        self._adaptive, self._floor = adaptive, floor
        self.wait_s = self._wait()
        self._sent_at = time.perf_counter()
        self._clean = True
        self.peer.send(msg)

    def _wait(self) -> float:
        if self._adaptive and self.rtt is not None:
            return self.rtt.timeout(self._upper, self._floor)
        return self._upper

    @property
    def budget_s(self) -> float:
        """Seconds without progress before giving up: the spec's schedule of
        `retries` re-sends at the full timeout of the message now awaited."""
        return (self.retries + 1) * self._upper

    def answered(self, below: float | None = None) -> None:
        """The answer to the last message sent arrived: a round-trip sample
        (only if that message was not re-sent: Karn's rule; and, with `below`,
        only a sample shorter than that)."""
        if self._clean and self.rtt is not None:
            sample = time.perf_counter() - self._sent_at
            if below is None or sample < below:
                self.rtt.add(sample)
        self._clean = False

    def progressed(self) -> None:
        """The transfer moved on: the retry counter and budget start afresh."""
        self.retries_left = self.retries
        self._progress_at = time.perf_counter()

    def finish(self, result: object = None) -> None:
        self.result = result
        self.done.set()

    def fail(self, error: BaseException) -> None:
        self.error = error
        self.done.set()

    # -- to override
    def begin(self) -> None:
        raise NotImplementedError

    def handle(self, msg) -> None:
        raise NotImplementedError

    def timeout_error(self) -> BaseException:
        return MissionTimeoutError(
            f"vehicle {self.peer.sysid}: mission {self.operation} timed out "
            f"(no answer after {self.resends} re-sends)"
        )

    def cancel(self) -> None:
        """Tell the vehicle the transfer is given up (nothing to tell by default)."""

    def _cancel_ack(self) -> None:
        self.peer.send(
            mavlink.MAVLink_mission_ack_message(
                self.peer.sysid,
                self.peer.compid,
                mavlink.MAV_MISSION_OPERATION_CANCELLED,
                self.mission_type,
            )
        )

    # -- called by the reader thread and by run_transfer
    def on_message(self, msg) -> None:
        """Feed one message from the vehicle (reader thread)."""
        if msg.get_type() not in self.accepts or self.done.is_set():
            return
        target = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        if target[0] not in (0, self.own_ids[0]) or target[1] not in (0, self.own_ids[1]):
            return
        if getattr(msg, "mission_type", 0) != self.mission_type:
            return
        with self.lock:
            if not self.done.is_set():
                self.handle(msg)

    def on_timeout(self) -> None:
        """Nothing came within :attr:`wait_s`: re-send, or give up once both the
        re-sends and the time budget (:attr:`budget_s`) are spent."""
        spent = self.quiet_s
        if self.retries_left <= 0 and (self.retries == 0 or spent >= self.budget_s - 1e-3):
            self.fail(self.timeout_error())
            self.cancel()
            return
        self.retries_left = max(0, self.retries_left - 1)
        self.resends += 1
        self._clean = False
        self.wait_s = self._wait()
        self._sent_at = time.perf_counter()
        self.peer.send(self._last)

    @property
    def quiet_s(self) -> float:
        """Seconds since the transfer last made progress (an answer that moved it on)."""
        return time.perf_counter() - self._progress_at

    @property
    def due(self) -> float:
        """When the answer to the message last sent is late (``time.perf_counter()``)."""
        return self._sent_at + self.wait_s


def run_transfer(
    transfer: Transfer,
    attach: Callable[[Transfer | None], None],
    gone: Callable[[], str | None] | None = None,
):
    """Run `transfer` to its end on the calling thread; return its result.

    `attach` installs the transfer as the receiver of the vehicle's mission
    messages (and removes it with ``None`` at the end). `gone`, asked at each
    timeout, says why the vehicle is gone (its link lost), or None: a transfer to a
    vehicle gone silent then ends at once instead of after its whole re-send
    budget (a MISSION_COUNT's is 16.5 s), in which its caller could not see it lost.

    Raises
    ------
    MissionAckError, MissionTimeoutError, MissionError
    """
    attach(transfer)
    try:
        with transfer.lock:
            transfer.begin()
        # The wait runs from the message last sent, not from when this thread began
        # to wait: the reader thread sends each next message as the answers come.
        # Timed from the wait, an item sent a moment before it ended was re-sent at
        # once (in `mrta demo` with 100 vehicles, 3 or more re-sends in 543 of 919
        # uploads on a link that lost nothing, and each drew answers of its own).
        while not transfer.done.wait(max(0.0, transfer.due - time.perf_counter())):
            with transfer.lock:
                if not transfer.done.is_set() and time.perf_counter() >= transfer.due:
                    # given up only when the vehicle is gone (Vehicle._gone: nothing
                    # heard from it) and this transfer has had no answer for a
                    # handshake's timeout either
                    quiet = transfer.quiet_s >= transfer.timeout
                    why = gone() if gone is not None and quiet else None
                    if why is not None:
                        transfer.fail(
                            MissionTimeoutError(
                                f"vehicle {transfer.peer.sysid}: mission {transfer.operation} "
                                f"given up after {transfer.resends} re-sends: {why}"
                            )
                        )
                        transfer.cancel()
                    else:
                        transfer.on_timeout()
    finally:
        attach(None)
    if transfer.error is not None:
        raise transfer.error
    return transfer.result


class Upload(Transfer):
    """Upload `items` (seq 0..n-1). Result: the number of re-sent messages.

    `progress(sent, total)` is called on the reader thread whenever the
    vehicle asks for a new highest item.
    """

    operation = "upload"
    accepts = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})

    def __init__(
        self,
        peer: Peer,
        items: Sequence[MissionItem],
        *,
        progress: Callable[[int, int], None] | None = None,
        **kw,
    ) -> None:
        super().__init__(peer, **kw)
        for k, item in enumerate(items):
            if item.seq != k:
                raise ValueError(f"mission item {k} has seq {item.seq}; items must be numbered 0..")
            if item.mission_type != self.mission_type:
                raise ValueError(
                    f"mission item {k} has mission_type {item.mission_type}, "
                    f"expected {self.mission_type}"
                )
        self.items = list(items)
        self.progress = progress
        self._encoded: dict[int, object] = {}
        self.highest = -1
        self.all_sent = False
        self._sent_seqs: set[int] = set()
        self._resent_last = False
        self._nack: MissionAckError | None = None
        self._guess: int | None = None  # item sent unasked after INVALID_SEQUENCE
        self._cancelled_busy = False
        #: The MISSION_ACK error that ended an upload whose final ACK was lost:
        #: the vehicle may hold the mission or not (read it back to know).
        self.unconfirmed: MissionAckError | None = None

    def _item_message(self, seq: int):
        msg = self._encoded.get(seq)
        if msg is None:
            msg = self.items[seq].to_message(self.peer.sysid, self.peer.compid)
            self._encoded[seq] = msg
        return msg

    def begin(self) -> None:
        self.send(
            mavlink.MAVLink_mission_count_message(
                self.peer.sysid, self.peer.compid, len(self.items), self.mission_type
            ),
            self.timeout,
            adaptive=True,
            floor=MIN_HANDSHAKE_TIMEOUT_S,
        )

    def handle(self, msg) -> None:
        if msg.get_type() == "MISSION_ACK":
            self._on_ack(msg.type)
            return
        seq = msg.seq
        if not 0 <= seq < len(self.items):
            return
        if self.highest < 0 and seq != 0:
            # Not ours: our items are asked for from 0, and item 1 only once item 0
            # is in. PX4 re-asks every 250 ms for an upload that a killed ground
            # station with our ids left; answered, it took our item 1 for that one.
            return
        if seq > self.highest:
            # The vehicle drives an upload: when its request for the next item
            # was lost it asks again after its own timeout (250 ms on PX4 and the
            # stub), and that request would pass for a slow answer to our item.
            # Taken as a sample it lengthens our wait past the vehicle's, so that
            # every later sample is one too: seen at 30 % loss, 250 ms round trips
            # on loopback. A sample that long is no sample.
            self.answered(below=VEHICLE_RETRY_S / 2)
        self._guess = None
        # Legacy MISSION_REQUEST gets MISSION_ITEM_INT too: ArduPilot and PX4
        # take it, and the float MISSION_ITEM would round positions to ~1 m.
        self._send_item(seq)
        if seq > self.highest:
            self.highest = seq
            self._nack = None
            self.progressed()
            if self.progress is not None:
                self.progress(seq + 1, len(self.items))

    def _send_item(self, seq: int) -> None:
        self.send(self._item_message(seq), self.item_timeout, adaptive=True)
        # Every item out at least once, not just the last (fuzzing: a vehicle asking
        # for the last item only, then ACCEPTED, passed for a whole upload).
        self._sent_seqs.add(seq)
        if len(self._sent_seqs) == len(self.items):
            self.all_sent = True

    def _guess_next(self) -> None:
        """Send the item after the one ArduPilot just called a duplicate.

        ArduPilot (MissionItemProtocol.cpp) takes only the item it waits for and
        answers any other with INVALID_SEQUENCE; it asks again for a lost one
        only after 1 s. An item re-sent on our timeout that draws that answer
        was taken already: its request for the next one was lost. Sending that
        one now saves the second; a wrong guess is refused the same way, and
        the vehicle's own request puts things right. At most two items beyond
        the one last asked for (a guess taken whose next request was lost is
        one more), so that a late answer cannot run the guesses ahead.
        """
        nxt = (self.highest if self._guess is None else self._guess) + 1
        if nxt >= len(self.items) or nxt > self.highest + 2:
            return
        self._guess = nxt
        self._send_item(nxt)

    @property
    def budget_s(self) -> float:
        """The spec's budget, or, once the vehicle has answered an item with
        INVALID_SEQUENCE (ArduPilot, alive and waiting for an item whose request
        was lost), as many of its 1 s re-requests as we have re-sends: the spec's
        2.75 s without progress is under three of them, and at 30 % loss each way
        that gave up 1 upload in 100 on a vehicle that was still asking
        (``benchmarks/loss.py --autopilot ardupilot --uploads 100``)."""
        base = super().budget_s
        if self._nack is None:
            return base
        return max(base, (self.retries + 1) * SLOW_VEHICLE_RETRY_S)

    def _on_ack(self, result: int) -> None:
        if result == mavlink.MAV_MISSION_ACCEPTED:
            if self.all_sent or not self.items:
                self.finish(self.resends)
            # An ACCEPTED before the last item is a late answer to an earlier
            # transfer; the vehicle will ask for our items again.
        elif result == mavlink.MAV_MISSION_INVALID_SEQUENCE and self.items:
            # ArduPilot's answer to a duplicate item (ours re-sent, or its
            # request repeated); it goes on asking for the one it needs. If it
            # stops instead, this is the error to report.
            self._nack = ack_error(result, self.operation, self.peer.sysid)
            if self.highest >= 0:
                self._guess_next()
        elif result == mavlink.MAV_MISSION_ERROR and self.all_sent and self._resent_last:
            # ArduPilot's answer to an item when no upload runs: the last item
            # re-sent after the vehicle had finished and its final ACK was lost.
            self.unconfirmed = ack_error(result, self.operation, self.peer.sysid)
            self.finish(self.resends)
        elif (
            result == mavlink.MAV_MISSION_ERROR
            and not self._cancelled_busy
            and getattr(self.peer, "autopilot", None) != "ardupilot"
        ):
            # PX4's "busy, already receiving": an upload from our ids that nobody
            # finishes (a ground station or agent killed mid-upload and restarted).
            # Each MISSION_COUNT renews its 5 s timeout, so waiting and re-sending
            # never gets through; the transfer partner's OPERATION_CANCELLED ends
            # it at once (mavlink_mission.cpp, handle_mission_ack). Its re-requests
            # may have drawn some of our items into it meanwhile: start afresh.
            # Once: another ground station's upload is not ours to cancel. Not on
            # ArduPilot, which restarts an upload on a new MISSION_COUNT and writes
            # items in place: a restart in AUTO re-runs the current command.
            self._cancelled_busy = True
            self._cancel_ack()
            self.highest, self.all_sent, self._guess, self._nack = -1, False, None, None
            self._sent_seqs.clear()
            self.progressed()
            self.begin()
        else:
            self.fail(ack_error(result, self.operation, self.peer.sysid))

    def on_timeout(self) -> None:
        if self.all_sent:
            self._resent_last = True
        super().on_timeout()

    def cancel(self) -> None:
        self._cancel_ack()

    def timeout_error(self) -> BaseException:
        if self._nack is not None:
            return self._nack
        if self.highest < 0:
            what = "no MISSION_REQUEST after MISSION_COUNT"
        elif self.all_sent:
            what = "no MISSION_ACK after the last item"
        else:
            what = f"no request for item {self.highest + 1} of {len(self.items)}"
        return MissionTimeoutError(
            f"vehicle {self.peer.sysid}: mission upload timed out ({what}, "
            f"{self.resends} re-sends in all)"
        )


class Download(Transfer):
    """Download the vehicle's mission. Result: ``list[MissionItem]``."""

    operation = "download"
    accepts = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"})

    def __init__(self, peer: Peer, *, progress: Callable[[int, int], None] | None = None, **kw):
        super().__init__(peer, **kw)
        self.progress = progress
        self.count: int | None = None
        self.items: list[MissionItem] = []

    def begin(self) -> None:
        self.send(
            mavlink.MAVLink_mission_request_list_message(
                self.peer.sysid, self.peer.compid, self.mission_type
            ),
            self.timeout,
            adaptive=True,
            floor=MIN_HANDSHAKE_TIMEOUT_S,
        )

    def _request(self, seq: int) -> None:
        self.send(
            mavlink.MAVLink_mission_request_int_message(
                self.peer.sysid, self.peer.compid, seq, self.mission_type
            ),
            self.item_timeout,
            adaptive=True,
        )

    def _ack(self) -> None:
        self.peer.send(
            mavlink.MAVLink_mission_ack_message(
                self.peer.sysid, self.peer.compid, mavlink.MAV_MISSION_ACCEPTED, self.mission_type
            )
        )

    def handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                self.fail(ack_error(msg.type, self.operation, self.peer.sysid))
            return
        if kind == "MISSION_COUNT":
            if self.count is not None:
                return  # a duplicate answer to a re-sent MISSION_REQUEST_LIST
            self.count = msg.count
            self.answered()
            self.progressed()
            if self.count == 0:
                self._ack()
                self.finish([])
            else:
                self._request(0)
            return
        if self.count is None or msg.seq != len(self.items):
            return  # a duplicate, or an item before the count: wait for ours
        self.items.append(MissionItem.from_message(msg))
        self.answered()
        self.progressed()
        if self.progress is not None:
            self.progress(len(self.items), self.count)
        if len(self.items) == self.count:
            self._ack()
            self.finish(list(self.items))
        else:
            self._request(len(self.items))

    def timeout_error(self) -> BaseException:
        what = (
            "no MISSION_COUNT after MISSION_REQUEST_LIST"
            if self.count is None
            else f"no item {len(self.items)} of {self.count}"
        )
        return MissionTimeoutError(
            f"vehicle {self.peer.sysid}: mission download timed out ({what}, "
            f"{self.resends} re-sends in all)"
        )

    def cancel(self) -> None:
        if self.count is not None:
            self._cancel_ack()  # PX4 leaves its sending state at once


class Clear(Transfer):
    """Clear the vehicle's mission (MISSION_CLEAR_ALL)."""

    operation = "clear"
    accepts = frozenset({"MISSION_ACK"})

    def begin(self) -> None:
        self.send(
            mavlink.MAVLink_mission_clear_all_message(
                self.peer.sysid, self.peer.compid, self.mission_type
            ),
            self.timeout,
            adaptive=True,
            floor=MIN_HANDSHAKE_TIMEOUT_S,
        )

    def handle(self, msg) -> None:
        if msg.type != mavlink.MAV_MISSION_ACCEPTED:
            self.fail(ack_error(msg.type, self.operation, self.peer.sysid))
        else:
            self.finish(None)
