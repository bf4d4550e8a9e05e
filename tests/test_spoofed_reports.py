"""Mission reports from anyone but the vehicle's autopilot, or of items its mission does
not have, book no delivery (uav_bridge.report_filter); the vehicle's own still do."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission.geodesy import LocalFrame
from mission.scenario import load_scenario
from sim_stub import DEFAULT_HOME, Swarm, VehicleConfig
from tests.bridge_peer import ScriptedVehicle, free_udp_port
from uav_bridge.connection import Connection, parse_url
from uav_bridge.live import LiveOptions, run_live
from uav_bridge.mission_items import build_mission

DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)


def _csv(path, rows) -> None:
    frame = LocalFrame(*DEPOT)
    lines = ["id,lat,lon,deadline_min"]
    for tid, x, y, deadline in rows:
        lat, lon = frame.to_wgs84(x, y)
        lines.append(f"{tid},{float(lat):.7f},{float(lon):.7f},{deadline}")
    path.write_text("\n".join(lines) + "\n")


class Spoofer:
    """Another process on the machine: sends, to the bridge's port, what the vehicle
    would send when it delivers, with the vehicle's system id and (by default) its
    autopilot's component id, every 20 ms."""

    def __init__(self, bridge_port: int, *, sysid: int = 1, compids=(1, 100)) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", bridge_port)
        self.codecs = [mavlink.MAVLink(None, sysid, c) for c in compids]
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _messages(self, k: int):
        seq = k % 40
        return [
            mavlink.MAVLink_mission_item_reached_message(seq),
            mavlink.MAVLink_mission_item_reached_message(200 + seq),
            mavlink.MAVLink_mission_current_message(seq, 40, 3, 0),
            mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"Gripper Released"),
        ]

    def _run(self) -> None:
        k = 0
        while not self._stop.wait(0.02):
            for codec in self.codecs:
                for msg in self._messages(k):
                    self.sock.sendto(msg.pack(codec), self.dest)
                    self.sent += 1
            k += 1

    def __enter__(self) -> Spoofer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def _bridge_port(url: str) -> int:
    return parse_url(url).port


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_spoofed_reports_book_no_delivery(tmp_path, autopilot):
    # Victims far enough that the vehicles cannot reach one before the run is stopped.
    path = tmp_path / "far.csv"
    _csv(path, [(1, 7.0, 7.0, 300), (2, -7.0, 7.0, 300)])
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    stop = threading.Event()
    out: dict = {}
    with Swarm(1, autopilot=autopilot, speedup=50, home=DEPOT, config=FAST) as swarm:
        url = swarm.endpoints[0][1]
        with Connection([url]) as conn:
            (vehicle,) = conn.wait_vehicles(1, timeout=10)
            runner = threading.Thread(
                target=lambda: out.setdefault(
                    "r",
                    run_live([vehicle], sc, LiveOptions(speedup=50, timeout_s=30), stop_event=stop),
                )
            )
            runner.start()
            # On its way to the first victim: the spoofer joins in.
            assert swarm.wait_until(lambda s: s.state(1).alt_m > 5, timeout=15)
            with Spoofer(_bridge_port(url)) as spoofer:
                time.sleep(2.0)
            stop.set()
            runner.join(30)
            assert spoofer.sent > 500
            state = swarm.state(1)
    r = out["r"]
    assert r.live["ended"] == "stopped"
    assert r.result.tasks_done == 0
    assert sum(r.live["confirmed"].values()) == 0
    assert not state.landed and state.payload == FAST.payload_capacity  # flying, nothing released
    drops = vehicle.drops
    assert drops.address > 100 and drops.component > 100
    assert r.live["dropped"]["address"] == drops.address
    assert r.live["vehicles"][0]["dropped"] == drops.as_dict()
    assert f"messages not believed (uav_bridge.report_filter): component {drops.component}" in (
        r.summary()
    )


def test_reports_beyond_the_mission_are_dropped_from_the_vehicle_itself():
    port = free_udp_port()
    with Connection(f"udpin:127.0.0.1:{port}") as conn, ScriptedVehicle(port) as peer:
        vehicle = conn.wait_vehicle(1, timeout=5)
        got: list[int] = []
        vehicle.on_item_reached(got.append)
        mission = build_mission(
            [(DEFAULT_HOME[0] + 0.001, DEFAULT_HOME[1])], depot=DEFAULT_HOME, autopilot="px4"
        )
        vehicle.upload_mission(mission, verify=False)
        count = len(mission.items)
        for seq in (count, 1, count + 5, 2, 65535):
            peer.reach(seq)
        peer.send(mavlink.MAVLink_mission_current_message(count + 3, count + 4, 3, 0))
        deadline = time.monotonic() + 3
        while (len(got) < 2 or vehicle.drops.seq < 4) and time.monotonic() < deadline:
            time.sleep(0.02)
    assert got == [1, 2]
    assert vehicle.drops.seq == 4 and vehicle.drops.address == 0
    assert vehicle.telemetry.mission_current != count + 3


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_genuine_reports_still_deliver_everything(tmp_path, autopilot):
    path = tmp_path / "near.csv"
    _csv(path, [(1, 1.0, 0.5, 60), (2, -0.8, 1.0, 60), (3, 0.5, -1.0, 60)])
    sc = load_scenario(tasks_file=path, depot_latlon=DEPOT)
    with Swarm(2, autopilot=autopilot, speedup=200, home=DEPOT, config=FAST) as swarm:
        with Connection([url for _, url in swarm.endpoints]) as conn:
            vehicles = conn.wait_vehicles(2, timeout=10)
            r = run_live(vehicles, sc, LiveOptions(speedup=200, timeout_s=60))
    assert r.result.tasks_done == 3
    assert r.live["dropped"] == {k: 0 for k in r.live["dropped"]}
    assert all(v.drops.total == 0 for v in vehicles)
