"""ArduPilot answers an item it did not ask for with MISSION_ACK INVALID_SEQUENCE and
asks again for a lost one only after 1 s (MissionItemProtocol.cpp). The upload reads
the answer to a re-sent item as "taken, its next request lost" and sends the next
item at once (uav_bridge.mission_protocol.Upload), never more than two beyond the
item last asked for."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.mission_items import MissionItem
from uav_bridge.mission_protocol import Upload

INVALID = mavlink.MAV_MISSION_INVALID_SEQUENCE


class Peer:
    sysid, compid = 1, 1

    def __init__(self) -> None:
        self.sent: list = []

    def send(self, msg) -> None:
        self.sent.append(msg)


def _items(n: int) -> list[MissionItem]:
    return [MissionItem(k, 3, 16, x=473977000 + k, y=85456000, z=10.0) for k in range(n)]


def _ack(result: int):
    return mavlink.MAVLink_mission_ack_message(255, 190, result, 0)


def _request(seq: int):
    return mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0)


def _seqs(peer: Peer) -> list:
    return [getattr(m, "seq", "count") for m in peer.sent]


def test_an_item_called_out_of_sequence_after_a_resend_sends_the_next_one():
    peer = Peer()
    up = Upload(peer, _items(5))
    up.begin()
    up.handle(_request(0))
    up.on_timeout()  # the request for item 1 was lost: item 0 again
    assert _seqs(peer) == ["count", 0, 0]
    up.handle(_ack(INVALID))  # ArduPilot has item 0 already
    assert _seqs(peer)[-1] == 1  # sent unasked, at once
    up.on_timeout()
    assert _seqs(peer)[-1] == 1  # a re-send re-sends the guess
    up.handle(_ack(INVALID))  # item 1 taken too, the request for 2 lost again
    assert _seqs(peer)[-1] == 2
    up.handle(_ack(INVALID))  # a late answer: no guess beyond two past the last asked
    assert _seqs(peer)[-1] == 2 and _seqs(peer).count(3) == 0
    for seq in (3, 4):
        up.handle(_request(seq))
    up.handle(_ack(mavlink.MAV_MISSION_ACCEPTED))
    assert up.done.is_set() and up.error is None and up.all_sent


def test_no_guess_before_the_first_request_nor_past_the_last_item():
    peer = Peer()
    up = Upload(peer, _items(2))
    up.begin()
    up.handle(_ack(INVALID))  # nothing asked for yet: no item sent on a guess
    assert _seqs(peer) == ["count"]
    up.handle(_request(0))
    up.handle(_request(1))
    up.handle(_ack(INVALID))
    assert _seqs(peer) == ["count", 0, 1]  # item 1 is the last: nothing beyond it
    assert not up.done.is_set()


def test_a_vehicle_that_answers_out_of_sequence_gets_its_own_retry_period_before_giving_up():
    import time

    from uav_bridge.mission_errors import MissionInvalidSequenceError
    from uav_bridge.mission_protocol import ITEM_TIMEOUT_S, SLOW_VEHICLE_RETRY_S

    def stalled(answered: bool, spent_s: float) -> Upload:
        up = Upload(Peer(), _items(3), retries=2)
        up.begin()
        up.handle(_request(0))
        if answered:
            up.handle(_ack(INVALID))  # alive: it has item 0 and waits for its own re-request
        up.retries_left = 0
        up._progress_at = time.perf_counter() - spent_s
        up.on_timeout()
        return up

    spec = 3 * ITEM_TIMEOUT_S  # (retries + 1) item timeouts without progress
    # Silent vehicle: the spec's budget.
    assert stalled(False, spec + 0.05).done.is_set()
    # A vehicle that answers: its 1 s re-requests, (retries + 1) of them.
    assert not stalled(True, spec + 0.05).done.is_set()
    up = stalled(True, 3 * SLOW_VEHICLE_RETRY_S + 0.05)
    assert up.done.is_set() and isinstance(up.error, MissionInvalidSequenceError)
