"""Fuzzing the MAVLink side with hypothesis: the parser and read loop, the mission
transfer state machines of the bridge, and the stub's mission protocol.

What may come off a radio link is anything: random bytes, truncated frames,
frames out of order, valid frames with any field values, mission messages in any
order, duplicated, with any sequence number and any ACK type. None of it may
raise anything but the documented errors, and the state must stay consistent:

- the bridge's decoder raises nothing but ``MAVError`` (its read loop catches
  that only), and the read loop survives anything sent to it over UDP;
- a transfer only ever sends the items it was given (never a wrong one), and
  ends, if it ends, with the right result or a :class:`MissionError`;
- the stub (PX4: atomic uploads) holds either its old mission or a complete
  new one made of items sent for it, never a mix.
"""

from __future__ import annotations

import logging
import socket
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub.flavour import PX4
from sim_stub.mission_protocol import MissionServer
from sim_stub.mission_store import MissionItem as StubItem
from sim_stub.mission_store import stored_form
from uav_bridge.connection import Connection, decode
from uav_bridge.mission_items import MissionItem
from uav_bridge.mission_protocol import Clear, Download, MissionError, Upload

FAST = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
ME, VEHICLE = (255, 190), (1, 1)

_encoder = mavlink.MAVLink(None, *VEHICLE)


def _frame(msg) -> bytes:
    return msg.pack(_encoder)


def _heartbeat():
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY, 3
    )


# Valid messages of the kinds a vehicle sends, with any field values.
_u8, _u16 = st.integers(0, 255), st.integers(0, 65535)
_i32 = st.integers(-(2**31), 2**31 - 1)
_f = st.floats(width=32, allow_nan=True, allow_infinity=True)
_any_msg = st.one_of(
    st.builds(lambda s, t: mavlink.MAVLink_mission_current_message(s, t, 0, 0), _u16, _u16),
    st.builds(mavlink.MAVLink_mission_item_reached_message, _u16),
    st.builds(lambda c, r: mavlink.MAVLink_command_ack_message(c, r, 0, 0, 255, 190), _u16, _u8),
    st.builds(
        lambda s, t: mavlink.MAVLink_statustext_message(s, t.encode("utf-8")[:50]), _u8, st.text()
    ),
    st.builds(
        lambda a, b, c, d: mavlink.MAVLink_global_position_int_message(0, a, b, c, d, 0, 0, 0, 0),
        _i32,
        _i32,
        _i32,
        _i32,
    ),
    st.builds(
        lambda v, p: mavlink.MAVLink_sys_status_message(0, 0, 0, 0, v, -1, p, 0, 0, 0, 0, 0, 0),
        _u16,
        st.integers(-128, 127),
    ),
    st.builds(
        lambda t, m: mavlink.MAVLink_heartbeat_message(t, 12, 0, m, 4, 3),
        _u8,
        st.integers(0, 2**32 - 1),
    ),
    st.builds(lambda s, c: mavlink.MAVLink_mission_count_message(*ME, c, 0), _u8, _u16),
    st.builds(lambda s: mavlink.MAVLink_mission_request_int_message(*ME, s, 0), _u16),
    st.builds(lambda t: mavlink.MAVLink_mission_ack_message(*ME, t, 0), _u8),
)


def _mutations(frames: list[bytes], data) -> list[bytes]:
    """Truncate, cut, reorder, duplicate and flip bytes of `frames`."""
    out = list(frames)
    for _ in range(data.draw(st.integers(0, 6))):
        if not out:
            break
        k = data.draw(st.integers(0, len(out) - 1))
        how = data.draw(st.sampled_from(["truncate", "flip", "swap", "dup", "join", "noise"]))
        b = bytearray(out[k])
        if how == "truncate" and b:
            out[k] = bytes(b[: data.draw(st.integers(0, len(b) - 1))])
        elif how == "flip" and b:
            i = data.draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << data.draw(st.integers(0, 7))
            out[k] = bytes(b)
        elif how == "swap":
            j = data.draw(st.integers(0, len(out) - 1))
            out[k], out[j] = out[j], out[k]
        elif how == "dup":
            out.insert(k, out[k])
        elif how == "join" and k + 1 < len(out):
            out[k : k + 2] = [out[k] + out[k + 1]]
        else:
            out.insert(k, data.draw(st.binary(max_size=300)))
    return out


# ----------------------------------------------------------------------------- the decoder


@FAST
@given(data=st.data(), msgs=st.lists(_any_msg, max_size=8))
def test_decoder_raises_nothing_and_the_next_datagram_is_read(data, msgs):
    """Property: the read loop's decoder raises nothing, whatever the datagrams,
    and a datagram with a valid frame after any garbage is decoded."""
    parser = mavlink.MAVLink(None, *ME)
    parser.robust_parsing = True
    for chunk in _mutations([_frame(m) for m in msgs], data):
        decode(parser, chunk, datagram=True)
    got = decode(parser, _frame(_heartbeat()), datagram=True)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]


def test_read_loop_survives_anything_over_udp(caplog):
    """Property, over real sockets: garbage, truncated, reordered frames and
    valid frames with any values reach the bridge; its reader thread keeps
    going, no handler raises, and the vehicle is still heard afterwards."""
    caplog.set_level(logging.ERROR, logger="uav_bridge")
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    try:
        with Connection("udpin:127.0.0.1:0", stream_rates={}, heartbeat_interval=0.5) as conn:
            addr = conn.links[0].local_address
            sender.sendto(_frame(_heartbeat()), addr)
            vehicle = conn.wait_vehicle(1, timeout=5)

            @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
            @given(data=st.data(), msgs=st.lists(_any_msg, max_size=6))
            def throw(data, msgs):
                for chunk in _mutations([_frame(m) for m in msgs], data):
                    sender.sendto(chunk, addr)

            throw()
            before = vehicle.telemetry.last_heartbeat
            time.sleep(0.05)
            sender.sendto(_frame(_heartbeat()), addr)
            deadline = time.monotonic() + 5
            while vehicle.telemetry.last_heartbeat == before and time.monotonic() < deadline:
                time.sleep(0.01)
            assert vehicle.telemetry.last_heartbeat != before, "the reader thread stopped"
            # a UDP link is read by the connection's shared reader thread
            assert conn.links[0]._thread is None and conn._reader._thread.is_alive()
    finally:
        sender.close()
    errors = [r for r in caplog.records if "error " in r.getMessage()]
    assert not errors, errors[0].getMessage()


# ----------------------------------------------------------------------------- transfers


class _Sink:
    sysid, compid = VEHICLE

    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def _items(n: int) -> list[MissionItem]:
    return [MissionItem(k, 6, 16, x=470000000 + k, y=80000000 - k, z=float(k)) for k in range(n)]


_ack_types = st.integers(0, 20)
_upload_events = st.lists(
    st.one_of(
        st.tuples(st.just("request"), st.integers(-2, 12)),
        st.tuples(st.just("legacy"), st.integers(-2, 12)),
        st.tuples(st.just("ack"), _ack_types),
        st.tuples(st.just("timeout"), st.just(0)),
    ),
    max_size=40,
)


@FAST
@given(n=st.integers(0, 8), events=_upload_events)
def test_upload_sends_only_its_own_items_and_ends_right(n, events):
    items = _items(n)
    sink = _Sink()
    up = Upload(sink, items, retries=3)
    up.begin()
    for kind, value in events:
        if up.done.is_set():
            break
        if kind == "timeout":
            up.on_timeout()
            continue
        if kind == "ack":
            msg = mavlink.MAVLink_mission_ack_message(*ME, value, 0)
        elif kind == "request":
            msg = mavlink.MAVLink_mission_request_int_message(*ME, value % 65536, 0)
        else:
            msg = mavlink.MAVLink_mission_request_message(*ME, value % 65536, 0)
        up.on_message(msg)
    for msg in sink.sent:
        if msg.get_type() == "MISSION_ITEM_INT":
            assert MissionItem.from_message(msg) == items[msg.seq]  # never a wrong item
    if up.done.is_set():
        if up.error is not None:
            assert isinstance(up.error, MissionError)
        else:
            assert isinstance(up.result, int)
            assert up.all_sent or not items  # ACCEPTED only counts once all went out
            sent = {m.seq for m in sink.sent if m.get_type() == "MISSION_ITEM_INT"}
            assert sent == set(range(n)) or up.unconfirmed is not None or not items


_download_events = st.lists(
    st.one_of(
        st.tuples(st.just("count"), st.integers(0, 6)),
        st.tuples(st.just("item"), st.integers(-1, 7)),
        st.tuples(st.just("ack"), _ack_types),
        st.tuples(st.just("timeout"), st.just(0)),
    ),
    max_size=40,
)


@FAST
@given(events=_download_events, salt=st.integers(0, 1000))
def test_download_yields_the_items_sent_in_order_or_an_error(events, salt):
    sink = _Sink()
    down = Download(sink, retries=3)
    down.begin()
    sent: dict[int, list[MissionItem]] = {}
    for kind, value in events:
        if down.done.is_set():
            break
        if kind == "timeout":
            down.on_timeout()
            continue
        if kind == "count":
            msg = mavlink.MAVLink_mission_count_message(*ME, value, 0)
        elif kind == "ack":
            msg = mavlink.MAVLink_mission_ack_message(*ME, value, 0)
        else:
            seq = value % 65536
            item = MissionItem(seq, 6, 16, x=salt + len(sent.get(seq, [])), y=seq)
            sent.setdefault(seq, []).append(item)
            msg = item.to_message(*ME)
        down.on_message(msg)
    if down.done.is_set() and down.error is None:
        got = down.result
        assert [i.seq for i in got] == list(range(len(got)))
        for i in got:  # each one of those the vehicle sent for its seq
            assert any(i == s for s in sent.get(i.seq, []))
    elif down.error is not None:
        assert isinstance(down.error, MissionError)


@FAST
@given(events=st.lists(st.one_of(_ack_types, st.none()), max_size=10))
def test_clear_ends_with_the_ack_or_a_mission_error(events):
    clear = Clear(_Sink(), retries=2)
    clear.begin()
    first_ack = None
    for e in events:
        if clear.done.is_set():
            break
        if e is None:
            clear.on_timeout()
        else:
            first_ack = e if first_ack is None else first_ack
            clear.on_message(mavlink.MAVLink_mission_ack_message(*ME, e, 0))
    if clear.done.is_set():
        assert clear.error is None or isinstance(clear.error, MissionError)
        if first_ack is not None:  # the vehicle's verdict, whatever came after
            assert (clear.error is None) == (first_ack == mavlink.MAV_MISSION_ACCEPTED)


# ----------------------------------------------------------------------------- the stub


_stub_events = st.lists(
    st.one_of(
        st.tuples(st.just("count"), st.integers(0, 5)),
        st.tuples(st.just("item"), st.integers(0, 6), st.booleans()),
        st.tuples(st.just("request_list")),
        st.tuples(st.just("request"), st.integers(-1, 6)),
        st.tuples(st.just("clear")),
        st.tuples(st.just("ack"), _ack_types),
        st.tuples(st.just("tick"), st.floats(0.0, 0.6)),
    ),
    max_size=50,
)


def _stub_item(seq: int, valid: bool, salt: int):
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if valid else mavlink.MAV_FRAME_BODY_FRD
    return mavlink.MAVLink_mission_item_int_message(
        *VEHICLE, seq, frame, 16, 0, 1, 0, 0, 0, 0, 473977420 + salt, 85455940 + seq, 20.0, 0
    )


@FAST
@given(events=_stub_events)
def test_stub_px4_holds_the_old_mission_or_a_complete_new_one(events):
    out: list = []
    committed: list[list] = [[]]
    mav = mavlink.MAVLink(None, *VEHICLE)
    server = MissionServer(
        PX4, mav, out.append, lambda: (47.39, 8.54, 500.0), lambda items: committed.append(items)
    )
    sent: dict[int, list] = {}  # seq -> the items sent for it
    counts = {0}
    now = 0.0
    for k, event in enumerate(events):
        kind = event[0]
        if kind == "tick":
            now += event[1]
            server.tick(now)
            continue
        if kind == "count":
            counts.add(event[1])
            msg = mavlink.MAVLink_mission_count_message(*VEHICLE, event[1], 0)
        elif kind == "item":
            msg = _stub_item(event[1], event[2], k)
            if event[2]:
                sent.setdefault(event[1], []).append(stored_form(StubItem.from_message(msg), PX4))
        elif kind == "request_list":
            msg = mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0)
        elif kind == "request":
            msg = mavlink.MAVLink_mission_request_int_message(*VEHICLE, event[1] % 65536, 0)
        elif kind == "clear":
            msg = mavlink.MAVLink_mission_clear_all_message(*VEHICLE, 0)
        else:
            msg = mavlink.MAVLink_mission_ack_message(*VEHICLE, event[1], 0)
        msg.pack(_encoder)  # sets the source ids the server reads
        server.handle(msg, now)
        # Either the old mission or a complete new one, committed as a whole.
        assert server.items == committed[-1]
        assert len(server.items) in counts
        for seq, item in enumerate(server.items):
            assert any(item == s for s in sent.get(seq, [])), "an item never sent for its seq"
    for msg in out:  # what the vehicle said decodes, and no request is out of range
        if msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            assert 0 <= msg.seq < max(counts)
