"""The live map's server (uav_bridge.web_server) over real loopback sockets, no browser."""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import socket
import threading
import time

import pytest

from uav_bridge.cli import main
from uav_bridge.web_server import WebServer, is_loopback, parse_web_address


class Counter:
    """A source whose state changes at every call (as a run's clock does)."""

    def __init__(self) -> None:
        self.calls = 0
        self.lock = threading.Lock()

    def __call__(self) -> dict:
        with self.lock:
            self.calls += 1
            return {"n": self.calls, "vehicles": []}


def _get(server: WebServer, path: str) -> tuple[int, str, bytes]:
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    c.request("GET", path)
    r = c.getresponse()
    out = r.status, r.getheader("Content-Type"), r.read()
    c.close()
    return out


def _events(server: WebServer, seconds: float) -> list[dict]:
    """The states one SSE client received over `seconds`."""
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    c.request("GET", "/api/events")
    r = c.getresponse()
    assert r.getheader("Content-Type") == "text/event-stream"
    got, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        line = r.fp.readline()
        if line.startswith(b"data: "):
            got.append(json.loads(line[6:]))
    c.close()
    return got


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("8765", ("127.0.0.1", 8765)),
        ("0.0.0.0:80", ("0.0.0.0", 80)),
        ("[::1]:9000", ("::1", 9000)),
        (":8000", ("127.0.0.1", 8000)),
    ],
)
def test_parse_web_address(text, want):
    assert parse_web_address(text) == want


@pytest.mark.parametrize("text", ["http", "127.0.0.1:x", "70000", "-1"])
def test_parse_web_address_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match="PORT"):
        parse_web_address(text)


def test_loopback_hosts():
    assert all(map(is_loopback, ["127.0.0.1", "127.1.2.3", "::1", "localhost"]))
    assert not any(map(is_loopback, ["0.0.0.0", "10.0.0.1", "example.org", "::"]))


def test_page_state_and_stream():
    with WebServer(tick_s=0.1) as server:
        assert server.url == f"http://127.0.0.1:{server.port}/"
        code, kind, body = _get(server, "/")
        assert code == 200 and kind.startswith("text/html") and b"app.js" in body
        for path in ("/app.js", "/style.css"):
            assert _get(server, path)[0] == 200  # shipped as package data
        assert _get(server, "/nothing")[0] == 404
        assert json.loads(_get(server, "/api/state")[2]) == {"waiting": True}
        server.attach(Counter())
        # A stream opened before the push thread's first build of the attached
        # source begins with the idle state (seen once in CI, on a loaded machine).
        got = [g for g in _events(server, 0.8) if "waiting" not in g]
        # >= 2 updates a second (a tick of 0.1 s: about 8 here), each a newer state.
        assert len(got) >= 4
        assert [g["n"] for g in got] == sorted({g["n"] for g in got})
        assert json.loads(_get(server, "/api/state")[2])["n"] >= got[-1]["n"]


def test_clients_do_not_drive_the_source():
    """Pushes follow the ticks, not the clients: ten pollers and three streams cost
    the run no more states than none."""
    source = Counter()
    with WebServer(tick_s=0.25) as server:
        server.attach(source)
        time.sleep(0.3)
        start, t0 = source.calls, time.monotonic()
        streams = [threading.Thread(target=_events, args=(server, 1.0)) for _ in range(3)]
        for t in streams:
            t.start()
        for _ in range(10):
            for _ in range(10):
                _get(server, "/api/state")
            time.sleep(0.09)
        for t in streams:
            t.join()
        calls, elapsed = source.calls - start, time.monotonic() - t0
    assert calls <= elapsed / 0.25 + 2


def test_a_page_that_goes_away_or_stalls_disturbs_nothing():
    source = Counter()
    with WebServer(tick_s=0.05) as server:
        server.attach(source)
        # A browser that reads a little then vanishes (reset), and one that never reads.
        gone = socket.create_connection(("127.0.0.1", server.port))
        gone.sendall(b"GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n")
        assert gone.recv(100).startswith(b"HTTP/1.")
        gone.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        gone.close()
        stalled = socket.create_connection(("127.0.0.1", server.port))
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        stalled.sendall(b"GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n")
        before = source.calls
        # The wake of an agent returns at once, whatever the clients do.
        t0 = time.perf_counter()
        for _ in range(1000):
            server.wake()
        assert time.perf_counter() - t0 < 0.1
        # the pushes went on: 5 ticks of 0.05 s, given up to 2 s (a clean-clone CI
        # beside the SITL tests made 4 in a fixed 0.5 s)
        deadline = time.monotonic() + 2.0
        while source.calls - before < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert source.calls - before >= 5
        assert _events(server, 0.4)  # and a new page is served
        deadline = time.monotonic() + 3.0
        while server.clients > 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.clients == 1  # the reset one is gone; the stalled one waits
        assert server.errors == []
        stalled.close()


def test_a_failing_source_is_kept_out_of_the_stream():
    calls = []

    def source() -> dict:
        calls.append(1)
        if len(calls) % 2:
            raise RuntimeError("agent list changed")
        return {"n": len(calls), "vehicles": []}

    with WebServer(tick_s=0.05) as server:
        server.attach(source)
        got = [g for g in _events(server, 0.5) if "waiting" not in g]
    assert got and all(g["n"] % 2 == 0 for g in got)
    assert server.errors and "agent list changed" in server.errors[0]


def test_stop_ends_the_stream_with_the_last_state():
    source = Counter()
    server = WebServer(tick_s=10.0).start()  # no tick within the test: only wakes
    server.attach(source)
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    c.request("GET", "/api/events")
    r = c.getresponse()
    assert r.fp.readline().startswith(b"data: ")
    threading.Timer(0.2, server.stop).start()
    rest = r.read().decode()  # until the server closes the stream
    assert "event: end" in rest
    data, _ = rest.split("event: end")
    last = [json.loads(x[6:]) for x in data.splitlines() if x.startswith("data: ")]
    assert last and last[-1]["n"] == source.calls  # the state as the run ended


def test_cli_web_port_taken_and_tiles_checked(capsys):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        code = main(["demo", "--vehicles", "1", "--tasks", "1", "--web", str(port), "--quiet"])
    finally:
        taken.close()
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith(f"mrta demo: error: --web 127.0.0.1:{port}: cannot listen there")
    code = main(["demo", "--tiles", "https://t/{z}/{x}/{y}.png", "--quiet"])
    assert code == 2 and "--tiles needs --web" in capsys.readouterr().err
    code = main(["demo", "--web", "0", "--tiles", "https://t/tile.png", "--quiet"])
    assert code == 2 and "needs {z}, {x} and {y}" in capsys.readouterr().err


def test_cli_warns_about_a_host_beyond_this_machine(monkeypatch, capsys):
    from uav_bridge import web_cli

    made = []

    class Fake:  # nothing is bound: the test only listens on loopback
        def __init__(self, host, port):
            made.append((host, port))
            self.url = f"http://{host}:{port}/"

        def start(self):
            return self

    monkeypatch.setattr(web_cli, "WebServer", Fake)
    for host, warned in (("0.0.0.0", True), ("127.0.0.1", False)):
        args = argparse.Namespace(web=(host, 8765), tiles=None, command="demo")
        assert isinstance(web_cli.open_web(args), Fake)
        err = capsys.readouterr().err
        assert ("warning" in err) is warned
        assert f"live map: http://{host}:8765/" in err
    assert made == [("0.0.0.0", 8765), ("127.0.0.1", 8765)]


def test_mrta_run_serves_its_map(tmp_path, monkeypatch, capsys):
    """``mrta run --web``: the state of the vehicles it flies, served while it flies."""
    from mission.geodesy import LocalFrame
    from sim_stub import Swarm, VehicleConfig
    from uav_bridge import live_cli

    depot = (47.3977, 8.5456)
    frame = LocalFrame(*depot)
    rows = ["id,lat,lon,deadline_min"]
    for tid, (x, y) in enumerate([(1.0, 0.5), (-0.8, 1.0)], start=1):
        lat, lon = frame.to_wgs84(x, y)
        rows.append(f"{tid},{float(lat):.7f},{float(lon):.7f},90")
    (tmp_path / "v.csv").write_text("\n".join(rows) + "\n")
    servers = []
    real = live_cli.web_hook
    monkeypatch.setattr(live_cli, "web_hook", lambda s, a: servers.append(s) or real(s, a))
    states = []
    fast = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)
    with Swarm(2, speedup=300, home=depot, config=fast) as swarm:
        argv = ["run", "--tasks", str(tmp_path / "v.csv"), "--depot", f"{depot[0]},{depot[1]}"]
        for _, url in swarm.endpoints:
            argv += ["--connect", url]
        argv += ["--speedup", "300", "--quiet", "--timeout", "60", "--no-journal"]
        argv += ["--web", "127.0.0.1:0"]
        out: dict = {}
        runner = threading.Thread(target=lambda: out.setdefault("code", main(argv)))
        runner.start()
        while runner.is_alive():
            if servers:
                with contextlib.suppress(OSError):
                    states.append(json.loads(_get(servers[0], "/api/state")[2]))
            time.sleep(0.1)
    assert out["code"] == 0
    assert "live map: http://127.0.0.1:" in capsys.readouterr().err
    flying = [s for s in states if s.get("vehicles")]
    assert flying and {v["id"] for v in flying[-1]["vehicles"]} == {1, 2}
    assert any(v["route_km"] for s in flying for v in s["vehicles"])  # seen on its way
    served = [s for s in flying if s["counts"]["served"]]
    assert served and served[0]["ended"] is None  # a delivery shown while it flew
