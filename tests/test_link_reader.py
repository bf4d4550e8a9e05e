"""One reader thread for a connection's UDP links (uav_bridge.link_reader), over real
sockets on 127.0.0.1."""

from __future__ import annotations

import logging
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uav_bridge.connection import Connection
from uav_bridge.link_reader import SharedReader


def _heartbeat(sysid: int) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    msg = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_STANDBY, 3
    )
    return msg.pack(enc)


def _wait(cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


@pytest.fixture
def senders():
    socks = []

    def make() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        return s

    yield make
    for s in socks:
        s.close()


def test_twenty_udp_links_are_read_by_one_thread(senders):
    before = threading.active_count()
    urls = ["udpin:127.0.0.1:0"] * 20
    with Connection(urls, stream_rates={}, heartbeat_interval=0.5) as conn:
        # the reader and the heartbeat sender, not one thread per link
        assert threading.active_count() - before <= 2
        assert all(link._thread is None for link in conn.links)
        for k, link in enumerate(conn.links):
            senders().sendto(_heartbeat(k + 1), link.local_address)
        vehicles = conn.wait_vehicles(20, timeout=5)
        assert sorted(v.sysid for v in vehicles) == list(range(1, 21))
        # each vehicle is bound to the link it was heard on
        assert all(v.filter.link is conn.links[v.sysid - 1] for v in vehicles)
    assert _wait(lambda: threading.active_count() <= before)


def test_a_closed_link_leaves_the_others_read(senders):
    with Connection(["udpin:127.0.0.1:0"] * 3, stream_rates={}) as conn:
        out = [senders() for _ in conn.links]
        for k, (s, link) in enumerate(zip(out, conn.links, strict=True)):
            s.sendto(_heartbeat(k + 1), link.local_address)
        vehicles = {v.sysid: v for v in conn.wait_vehicles(3, timeout=5)}
        gone = conn.links[1]
        gone.close()
        assert len(conn._reader) == 2
        beats = {k: vehicles[k].telemetry.last_heartbeat for k in (1, 3)}
        time.sleep(0.02)
        for k in (1, 3):
            out[k - 1].sendto(_heartbeat(k), conn.links[k - 1].local_address)
        assert _wait(lambda: all(vehicles[k].telemetry.last_heartbeat != beats[k] for k in beats))


def test_a_link_that_fails_to_read_does_not_stop_the_others(senders, caplog):
    caplog.set_level(logging.ERROR, logger="uav_bridge")
    reader = SharedReader()
    got: list[str] = []

    class Source:
        def __init__(self, name: str, fail: bool) -> None:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
            self.sock.setblocking(False)
            self.name, self.fail = name, fail

        def fileno(self) -> int:
            return self.sock.fileno()

        def on_readable(self) -> None:
            data = self.sock.recv(100)
            if self.fail:
                raise RuntimeError("broken handler")
            got.append(f"{self.name}:{data.decode()}")

    bad, good = Source("bad", True), Source("good", False)
    try:
        reader.add(bad)
        reader.add(good)
        s = senders()
        for k in range(3):
            s.sendto(b"x", bad.sock.getsockname())
            s.sendto(str(k).encode(), good.sock.getsockname())
        assert _wait(lambda: len(got) == 3), got
        assert got == ["good:0", "good:1", "good:2"]
        assert any("error reading a link" in r.getMessage() for r in caplog.records)
    finally:
        reader.close()
        bad.sock.close()
        good.sock.close()
    with pytest.raises(RuntimeError, match="closed"):
        reader.add(good)


def test_a_tcp_link_keeps_its_own_reader_thread():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    try:
        with Connection(f"tcp:127.0.0.1:{port}", stream_rates={}) as conn:
            peer, _ = server.accept()
            try:
                link = conn.links[0]
                assert link._thread is not None and link._thread.is_alive()
                assert len(conn._reader) == 0
                peer.sendall(_heartbeat(7))
                assert conn.wait_vehicle(7, timeout=5).sysid == 7
            finally:
                peer.close()
    finally:
        server.close()
