"""sim_stub.process.SwarmProcess: the stub swarm in a child process, over real UDP."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from sim_stub import DEFAULT_HOME
from sim_stub.process import SwarmProcess
from uav_bridge.connection import Connection
from uav_bridge.mission_items import build_mission, same_mission
from uav_bridge.mission_protocol import MissionDeniedError


def _children() -> set[int]:
    return {p.pid for p in mp.active_children()}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_vehicles_of_a_child_process_take_a_mission_from_the_bridge(autopilot):
    lat, lon = DEFAULT_HOME
    targets = [(lat + 4e-4, lon), (lat, lon + 5e-4)]
    with SwarmProcess(2, autopilot=autopilot, speedup=50) as swarm:
        urls = [url for _, url in swarm.endpoints]
        assert [sysid for sysid, _ in swarm.endpoints] == [1, 2]
        assert all(u.startswith("udpin:127.0.0.1:") for u in urls)
        assert all(u.startswith("udpin://127.0.0.1:") for _, u in swarm.mavsdk_endpoints)
        assert swarm.pid != os.getpid() and swarm.pid in _children()
        with Connection(urls) as conn:
            v2 = conn.wait_vehicle(2, timeout=10)
            assert v2.autopilot == autopilot
            mission = build_mission(targets, autopilot=autopilot, depot=DEFAULT_HOME)
            assert v2.upload_mission(mission).verified
            # The child's own record of what vehicle 2 holds, and vehicle 1's still empty.
            states = {s.sysid: s for s in swarm.states()}
            assert same_mission(mission.items, list(states[2].mission), autopilot=autopilot) is None
            assert states[2].uploads_completed == 1 and states[1].uploads_completed == 0
        pid = swarm.pid
    assert pid not in _children()  # the child ends with the with block


def test_a_refusing_vehicle_in_the_child_denies_the_upload():
    with SwarmProcess(2, speedup=50) as swarm:
        swarm.refuse_uploads(2)
        with Connection([url for _, url in swarm.endpoints]) as conn:
            mission = build_mission(
                [(DEFAULT_HOME[0] + 4e-4, DEFAULT_HOME[1])], autopilot="px4", depot=DEFAULT_HOME
            )
            with pytest.raises(MissionDeniedError, match="MAV_MISSION_DENIED"):
                conn.wait_vehicle(2, timeout=10).upload_mission(mission)
            assert conn.wait_vehicle(1, timeout=10).upload_mission(mission).verified


def test_bad_arguments_are_the_swarms_own_error_and_leave_no_child():
    before = _children()
    with pytest.raises(ValueError, match=r"n \(vehicles\) must be an integer in \[1, 250\]"):
        with SwarmProcess(0):
            pass
    with pytest.raises(ValueError, match="speedup must be in"):
        with SwarmProcess(1, speedup=5000):
            pass
    assert _children() <= before


def test_calls_outside_the_with_block_say_so():
    swarm = SwarmProcess(1)
    with pytest.raises(RuntimeError, match="not running"):
        swarm.states()


_AFFINITY = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2
needs_two_cores = pytest.mark.skipif(not _AFFINITY, reason="needs CPU affinity and 2 cores")


def _thread_affinities(pid: int) -> dict[int, set[int]]:
    return {int(t): os.sched_getaffinity(int(t)) for t in os.listdir(f"/proc/{pid}/task")}


@needs_two_cores
def test_the_child_and_all_its_threads_run_on_the_core_asked_for():
    from uav_bridge.cpu_pinning import two_cores

    mine, theirs = two_cores()
    assert mine != theirs and {mine, theirs} <= os.sched_getaffinity(0)
    with SwarmProcess(3, speedup=50, cpu=theirs) as swarm:
        threads = _thread_affinities(swarm.pid)
        assert len(threads) >= 2  # the pipe's and the swarm's own
        assert all(a == {theirs} for a in threads.values())
    with SwarmProcess(1, speedup=50) as free:
        assert all(len(a) >= 2 for a in _thread_affinities(free.pid).values())


@needs_two_cores
def test_threads_started_while_pinned_stay_there_and_the_caller_gets_its_cores_back():
    import threading

    from uav_bridge.cpu_pinning import pinned

    before = os.sched_getaffinity(0)
    core = min(before)
    seen: dict[str, set[int]] = {}
    stop = threading.Event()

    def note(name):
        seen[name] = os.sched_getaffinity(0)
        stop.wait(5)

    earlier = threading.Thread(target=note, args=("earlier",))
    earlier.start()
    with pinned(core) as done:
        assert done and os.sched_getaffinity(0) == {core}
        inside = threading.Thread(target=note, args=("inside",))
        inside.start()
    stop.set()
    earlier.join()
    inside.join()
    assert seen == {"earlier": before, "inside": {core}}
    assert os.sched_getaffinity(0) == before
    with pinned(None) as done:
        assert not done and os.sched_getaffinity(0) == before


def test_ctrl_c_of_the_terminal_leaves_the_child_to_the_parent():
    # Ctrl-C signals the whole process group; the parent (mrta demo) then sends
    # its vehicles home and writes its summary, so the stubs must still be there.
    import signal
    import time

    with SwarmProcess(1, speedup=50) as swarm:
        os.kill(swarm.pid, signal.SIGINT)
        time.sleep(0.3)
        assert [s.sysid for s in swarm.states()] == [1]


def test_a_demo_with_its_stubs_in_a_process_pinned_apart_books_every_kit():
    from uav_bridge.demo import DemoOptions, run_demo

    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    r = run_demo(
        DemoOptions(
            vehicles=2, tasks=8, seed=0, speedup=500, timeout_s=90, stubs="process", pin_cores=True
        )
    )
    lv = r.live
    assert lv["ended"] == "complete" and lv["errors"] == []
    kits = lv["stub_kits"]  # the child's own record of every kit, read before it ended
    assert kits["released"] == kits["booked"] + kits["late"] + kits["wasted"] > 0
    assert kits["booked"] == r.result.tasks_done and kits["unbooked"] == []
    if before is not None:
        assert os.sched_getaffinity(0) == before
    with pytest.raises(ValueError, match="stubs must be 'process' or 'thread'"):
        run_demo(DemoOptions(stubs="fork"))
