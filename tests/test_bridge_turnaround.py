"""Depot turn-around: the battery swap by command, by waiting, and on the operator's word."""

from __future__ import annotations

import io
import os
import threading
import time

from mission.domain import Fleet
from mission.scenario import load_scenario
from sim_stub import Swarm, VehicleConfig
from uav_bridge import Connection
from uav_bridge.live import LiveOptions, run_live
from uav_bridge.turnaround import OperatorConfirmations

DEPOT = (47.3977, 8.5456)


def _wait(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_operator_confirms_one_vehicle_or_all_and_bad_words_are_answered():
    r, w = os.pipe()
    out = io.StringIO()
    with os.fdopen(r) as stream, os.fdopen(w, "w") as feed:
        ops = OperatorConfirmations(stream, out)
        assert not ops.confirmed(1) and not ops.confirmed(2)
        assert out.getvalue().count("is at the depot") == 2  # one prompt per vehicle
        assert not ops.confirmed(1)
        assert out.getvalue().count("is at the depot") == 2
        feed.write("7\n1\n")
        feed.flush()
        assert _wait(lambda: ops.confirmed(1))
        assert "'7' is not a vehicle waiting (1, 2)" in out.getvalue()
        assert not ops.confirmed(1)  # one confirmation is one swap: asked again
        feed.write("all\n")
        feed.flush()
        assert _wait(lambda: ops.confirmed(2))
        assert _wait(lambda: ops.confirmed(1))


def test_run_waits_at_the_depot_for_the_operator_then_flies_on(tmp_path):
    # One kit per sortie, two victims: the second sortie waits for the swap.
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.401,8.5456,200\n2,47.3977,8.550,200\n")
    sc = load_scenario(tasks_file=tasks, depot_latlon=DEPOT, fleet=Fleet(size=1, capacity=1))
    r, w = os.pipe()
    out = io.StringIO()
    with (
        os.fdopen(r) as stream,
        os.fdopen(w, "w") as feed,
        Swarm(1, speedup=60, home=DEPOT, config=VehicleConfig(position_delay_s=0.2)) as swarm,
        Connection([url for _, url in swarm.endpoints]) as conn,
    ):
        ops = OperatorConfirmations(stream, out)
        vehicles = conn.wait_vehicles(1, timeout=10)
        result = {}

        def fly():
            result["r"] = run_live(
                vehicles,
                sc,
                LiveOptions(
                    speedup=60, timeout_s=60, battery_swap="confirm", swap_confirmed=ops.confirmed
                ),
            )

        t = threading.Thread(target=fly)
        t.start()
        assert _wait(lambda: "vehicle 1 is at the depot" in out.getvalue(), 30)
        time.sleep(1.0)  # it waits: nothing more is delivered without the word
        assert swarm.states()[0].landed and len(swarm.states()[0].releases) == 1
        feed.write("1\n")
        feed.flush()
        t.join(60)
    r = result["r"]
    assert r.live["ended"] == "complete" and r.result.tasks_done == 2
    assert any("refilled at the depot" in e for e in r.live["vehicles"][0]["events"])
