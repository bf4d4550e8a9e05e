"""`mrta watch --web`: the live map of a swarm this process does not fly, from what its
agents share over Zenoh (loopback only)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import urllib.request

from tests.test_zenoh_bus import free_port, until
from uav_bridge.peers import ACTIVE, PeerState, TaskNotice
from uav_bridge.zenoh_bus import ZenohBus

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEPOT = "47.3977,8.5456"


def _get(url: str):
    try:
        with urllib.request.urlopen(url, timeout=2) as r:
            return json.loads(r.read())
    except OSError:
        return None


def test_watch_serves_the_live_map_of_a_swarm_it_does_not_fly():
    port, web = free_port(), free_port()
    env = {**os.environ, "PYTHONPATH": ROOT}
    with ZenohBus(listen=[f"tcp/127.0.0.1:{port}"], agent=3, swarm="map") as bus:
        bus.publish([TaskNotice(7, 2.0, 1.0, 120.0), TaskNotice(8, -1.0, 3.0, 200.0)])
        bus.publish(PeerState(3, 1, ACTIVE, 2.0, 1.0, 5.0, 90.0, 4, claim=7, claim_stamp=1))
        proc = subprocess.Popen(
            [sys.executable, "-m", "uav_bridge.cli", "watch", "--peer",
             f"tcp/127.0.0.1:{port}", "--swarm", "map", "--web", f"127.0.0.1:{web}",
             "--depot", DEPOT, "--duration", "20", "--interval", "0.5"],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            url = f"http://127.0.0.1:{web}/api/state"

            def seen():
                s = _get(url)
                return s is not None and {v["id"] for v in s.get("vehicles", [])} == {3} and s

            assert until(seen, 15.0), proc.stderr.read() if proc.poll() is not None else ""
            state = seen()
            assert {v["id"] for v in state["victims"]} == {7, 8}
            assert state["depot"]["lat"] == 47.3977
            # A delivery by the agent shows on the watcher's map.
            bus.publish(PeerState(3, 2, ACTIVE, 2.0, 1.0, 9.0, 80.0, 3, delivered=((7, 9.0),)))
            assert until(
                lambda: (s := _get(url)) is not None
                and {v["id"]: v["status"] for v in s["victims"]}[7] == "served",
                5.0,
            )
            page = urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).read()
            assert b"data-" in page or b"<svg" in page or b"app.js" in page
        finally:
            proc.terminate()
            proc.wait(timeout=10)


def test_watch_web_without_a_depot_is_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "uav_bridge.cli", "watch", "--peer", "tcp/127.0.0.1:1",
         "--web", "127.0.0.1:0", "--duration", "0"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT}, capture_output=True, text=True,
        timeout=30,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--depot" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
