"""``mrta run`` on ArduCopter SITL killed with SIGKILL after its first delivery, then
``mrta run --resume``: every victim gets one kit, as an independent observer sees it.

The observer sits on each vehicle's serial1 and records every "Gripper Released"
with the vehicle's position: one release within 25 m of each victim, none
elsewhere, whatever the bridge's books say.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.sitl import sitl
from tests.sitl_observer import Observer, metres
from tests.test_sitl_run import SPEEDUP, _victims
from uav_bridge.journal import JournalError, read_journal

pytestmark = pytest.mark.slow


def _run(*argv: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "uav_bridge.cli", "run", *argv],
        env={**os.environ, "PYTHONPATH": os.getcwd()},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _killable(journal, resumed: str) -> bool:
    """A delivery is booked; for `after_landing`, no take-over is under way either.

    A take-over diverts an ArduCopter to GUIDED before it uploads
    (``uav_bridge.takeover``), journalled as ``mission_uploading`` just before: a run
    killed in between leaves the vehicle hovering in GUIDED, where it stays until a
    ground station comes back. That is the in_flight case's to resume; this one
    waits for vehicles that land by themselves.
    """
    if not any(journal.of_kind("delivered")):
        return False
    if resumed != "after_landing":
        return True
    last: dict[int, str] = {}
    for e in journal.of_kind("mission_uploading", "mission_uploaded"):
        last[e.vehicle] = e.kind
    return "mission_uploading" not in last.values()


@pytest.mark.parametrize("resumed", ["in_flight", "after_landing"])
def test_arducopter_run_killed_after_a_delivery_resumes_and_serves_each_victim_once(
    tmp_path, resumed
):
    # after_landing: ArduCopter has reset its missions at the disarms, so
    # MISSION_CURRENT says item 1 of missions flown to their end
    # (uav_bridge.mission_end); read as progress, a second kit each.
    victims = _victims()[:4]
    tasks = tmp_path / "victims.csv"
    tasks.write_text(
        "id,lat,lon,deadline_min\n"
        + "".join(f"{i},{lat:.7f},{lon:.7f},90\n" for i, lat, lon in victims)
    )
    journal = tmp_path / "run.journal"
    with sitl("ardupilot", 2, speedup=SPEEDUP) as vehicles:
        observers = [Observer(v.observer_url, v.sysid) for v in vehicles]
        try:
            links = [a for v in vehicles for a in ("--connect", v.url)]
            common = [*links, "--wait", "30", "--timeout", "300", "--quiet", "--reserve", "0.5",
                      "--speed", "36", "--range", "3", "--payload", "2"]  # fmt: skip
            first = _run(*common, "--tasks", str(tasks), "--speedup", f"{SPEEDUP:g}",
                         "--journal", str(journal))  # fmt: skip
            deadline = time.monotonic() + 240
            while time.monotonic() < deadline and first.poll() is None:
                time.sleep(0.3)
                try:
                    if journal.exists() and _killable(read_journal(journal), resumed):
                        break
                except JournalError:
                    pass  # the run is creating it this instant
            assert first.poll() is None, first.communicate()[1][-3000:]
            os.kill(first.pid, signal.SIGKILL)
            first.wait(10)
            if resumed == "after_landing":
                deadline = time.monotonic() + 120
                while any(o.armed for o in observers):
                    modes = [(o.mode, o.texts[-5:]) for o in observers]
                    assert time.monotonic() < deadline, modes
                    time.sleep(0.2)
            second = _run(*common, "--resume", str(journal), "--json")
            out, err = second.communicate(timeout=360)
        finally:
            for o in observers:
                o.close()
    assert second.returncode == 0, err[-3000:]
    d = json.loads(out)
    assert d["live"]["ended"] == "complete" and d["tasks_done"] == len(victims), d["live"]
    where = {i: (lat, lon) for i, lat, lon in victims}
    served: dict[int, int] = {}
    for o in observers:
        for r in o.releases:
            near = [t for t, ll in where.items() if metres(*ll, r.lat, r.lon) <= 25.0]
            assert len(near) == 1, (o.sysid, r, o.texts[-20:])
            served[near[0]] = served.get(near[0], 0) + 1
    assert served == {t: 1 for t in where}, (
        served,
        d["live"]["notes"],
        [o.texts[-30:] for o in observers],
    )
    booked = {e.task for e in read_journal(journal).of_kind("delivered")}
    assert booked == set(where)
    if resumed == "after_landing":
        landed = [n for n in d["live"]["notes"] if "landed at the end of its mission" in n]
        assert len(landed) == len(observers), d["live"]["notes"]
