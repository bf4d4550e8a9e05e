"""The silent-vehicle policy (uav_bridge.silent) against ArduCopter SITL.

The bridge reaches SITL through a TCP relay the test can mute (both ways, the
connection kept): the vehicle goes silent on its way to the victim. Real
ArduCopter flies its AUTO mission on without the ground station, releases its
kit (seen by an independent observer on serial1) and heads home; when the relay
speaks again the agent reads a fresh MISSION_CURRENT past the release item and
books that one delivery, which nobody else flew.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest

from mission.domain import Fleet
from mission.scenario import load_scenario
from tests.sitl import HOME, sitl
from tests.sitl_observer import Observer, metres
from tests.udp_relays import MutableUdpRelay
from uav_bridge.connection import Connection
from uav_bridge.live import LiveOptions, run_live
from uav_bridge.telemetry import wait_position_ready

pytestmark = pytest.mark.slow

SPEEDUP = 10.0
NORTH_M = 600.0  # the victim: 60 simulated seconds away at 10 m/s


class MutableRelay:
    """TCP relay 127.0.0.1:port -> `target`; while :attr:`muted`, bytes are dropped."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.muted = False
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._stop = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        client, _ = self._server.accept()
        upstream = socket.create_connection(self.target)
        for a, b in ((client, upstream), (upstream, client)):
            threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        src.settimeout(0.2)
        while not self._stop.is_set():
            try:
                data = src.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            if not self.muted:
                try:
                    dst.sendall(data)
                except OSError:
                    return

    def close(self) -> None:
        self._stop.set()
        self._server.close()


def test_arducopter_silent_on_its_way_delivers_and_the_kit_is_booked_once_when_back(tmp_path):
    lat = HOME[0] + NORTH_M / 111_320.0
    tasks = tmp_path / "victim.csv"
    tasks.write_text(f"id,lat,lon,deadline_min\n1,{lat:.7f},{HOME[1]:.7f},90\n")
    fleet = Fleet(size=1, speed=0.6, full_range=3.0, capacity=2)
    sc = load_scenario(tasks_file=tasks, depot_latlon=HOME[:2], fleet=fleet)
    with sitl("ardupilot", 1, speedup=SPEEDUP) as [v]:
        host, port = v.url.removeprefix("tcp:").rsplit(":", 1)
        relay = MutableRelay((host, int(port)))
        observer = Observer(v.observer_url, v.sysid)
        spans: dict[str, float] = {}

        def script():
            def away():
                p = observer.position
                return p is not None and metres(HOME[0], HOME[1], p[0], p[1]) > 100.0

            def released_and_heading_home():
                p = observer.position
                return bool(observer.releases) and p is not None and p[0] < lat - 100 / 111_320

            for cond, key in ((away, "muted"), (released_and_heading_home, "unmuted")):
                end = time.monotonic() + 120
                while not cond() and time.monotonic() < end:
                    time.sleep(0.05)
                relay.muted = key == "muted"
                spans[key] = time.monotonic()

        try:
            with Connection([f"tcp:127.0.0.1:{relay.port}"], lost_timeout=2.0) as conn:
                vehicles = conn.wait_vehicles(1, timeout=30)
                wait_position_ready(vehicles, 60)
                th = threading.Thread(target=script, daemon=True)
                th.start()
                r = run_live(
                    vehicles,
                    sc,
                    LiveOptions(speedup=SPEEDUP, reserve_km=0.5, timeout_s=150),
                )
                th.join(timeout=1)
        finally:
            observer.close()
            relay.close()
        logs = v.log_tail(10)
    lv = r.live
    events = " | ".join(lv["vehicles"][0]["events"])
    assert "muted" in spans and "unmuted" in spans, (spans, events, logs)
    assert lv["lost"] == [v.sysid] and lv["returned"] == [v.sysid], events
    assert "holds task 1 until" in events and "task 1 released while silent" in events
    # One kit, really released at the victim while the bridge heard nothing ...
    [rel] = observer.releases
    assert metres(rel.lat, rel.lon, lat, HOME[1]) < 25.0
    assert spans["muted"] < rel.wall < spans["unmuted"]
    # ... booked once, from MISSION_CURRENT, at the expected arrival.
    assert r.result.tasks_done == 1 and lv["confirmed"]["after_silence"] == 1
    assert lv["duplicates"] == [] and r.result.conflicts == 0
    sil = lv["silences"][0]
    assert sil["lost_min"] <= r.result.done_time[0] <= sil["back_min"]
    assert lv["ended"] == "complete" and not math.isnan(r.result.done_time[0])


def test_px4_silent_on_its_way_flies_on_and_the_victim_is_booked_once_when_back(tmp_path):
    # PX4 SIH at PX4_SIM_SPEED_FACTOR 5 (4.7x): it keeps flying its mission without
    # the GCS link (no data-link-loss action by default), as ArduCopter does.
    speedup, north_m = 5.0, 300.0
    lat = HOME[0] + north_m / 111_320.0
    tasks = tmp_path / "victim.csv"
    tasks.write_text(f"id,lat,lon,deadline_min\n1,{lat:.7f},{HOME[1]:.7f},90\n")
    fleet = Fleet(size=1, speed=0.6, full_range=3.0, capacity=2)
    sc = load_scenario(tasks_file=tasks, depot_latlon=HOME[:2], fleet=fleet)
    with sitl("px4", 1, speedup=speedup) as [v]:
        host, port = v.url.removeprefix("udpout:").rsplit(":", 1)
        relay = MutableUdpRelay((host, int(port)), int(port) + 6000)
        observer = Observer(v.observer_url, v.sysid)
        spans: dict[str, float] = {}

        def script():
            def away():
                p = observer.position
                return p is not None and metres(HOME[0], HOME[1], p[0], p[1]) > 60.0

            def past_the_victim_and_heading_home():
                return observer.closest(lat, HOME[1], below_m=15.0) <= 25.0 and (
                    observer.position[0] < lat - 60 / 111_320
                )

            for cond, key in ((away, "muted"), (past_the_victim_and_heading_home, "unmuted")):
                end = time.monotonic() + 120
                while not cond() and time.monotonic() < end:
                    time.sleep(0.05)
                relay.muted = key == "muted"
                spans[key] = time.monotonic()

        try:
            with Connection([f"udpout:127.0.0.1:{relay.port}?bind=0"], lost_timeout=2.0) as conn:
                vehicles = conn.wait_vehicles(1, timeout=60)
                wait_position_ready(vehicles, 90)
                th = threading.Thread(target=script, daemon=True)
                th.start()
                r = run_live(vehicles, sc, LiveOptions(speedup=4.7, reserve_km=0.5, timeout_s=180))
                th.join(timeout=1)
        finally:
            observer.close()
            relay.close()
    lv = r.live
    events = " | ".join(lv["vehicles"][0]["events"])
    assert "muted" in spans and "unmuted" in spans, (spans, events)
    assert lv["lost"] == [v.sysid] and lv["returned"] == [v.sysid], events
    assert "holds task 1 until" in events and "task 1 released while silent" in events
    assert r.result.tasks_done == 1 and lv["confirmed"]["after_silence"] == 1, events
    assert lv["duplicates"] == [] and lv["ended"] == "complete"
