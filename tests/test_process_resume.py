"""``mrta run --agents process`` killed with its agents (kill -9 of the process group),
then ``--resume``: every agent goes on from its journal and every victim is served once.

The stub vehicles live in this test's process and fly on while no agent
listens; their own records of kits released are the judge, as in
tests/test_resume.py.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time

import pytest

from sim_stub import Swarm
from tests.test_resume import DEPOT, FAST, _mrta, _served_once, _victims_csv
from uav_bridge.cli import main
from uav_bridge.journal import JournalError, read_journal

pytest.importorskip("uav_bridge.zenoh_bus")

SPEEDUP = 100


def _delivered(paths) -> bool:
    for p in paths:
        try:
            if p.exists() and any(read_journal(p).of_kind("delivered")):
                return True
        except JournalError:
            pass  # being created this instant
    return False


@pytest.mark.slow
def test_whole_swarm_killed_after_a_delivery_then_resumed_serves_every_victim_once(tmp_path):
    tasks = tmp_path / "victims.csv"
    where = _victims_csv(tasks)
    journal = tmp_path / "run.journal"
    agents = [tmp_path / f"run-agent{k}.journal" for k in (1, 2, 3)]
    with Swarm(3, speedup=SPEEDUP, home=DEPOT, config=FAST) as swarm:
        links = [a for _, url in swarm.endpoints for a in ("--connect", url)]
        common = [*links, "--agents", "process", "--quiet", "--timeout", "90"]
        # Its own process group: the ground station and its agents, killed at once.
        first = _mrta(
            "run", *common, "--tasks", str(tasks), "--speedup", str(SPEEDUP), "--payload", "2",
            "--depot", f"{DEPOT[0]},{DEPOT[1]}", "--journal", str(journal),
            start_new_session=True,
        )  # fmt: skip
        end = time.monotonic() + 60
        while time.monotonic() < end and first.poll() is None and not _delivered(agents):
            time.sleep(0.1)
        assert first.poll() is None, first.communicate()[1][-2000:]
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(10)
        before = {p: len(read_journal(p).events) for p in agents}
        second = _mrta("run", *common, "--resume", str(journal), "--json")
        out, err = second.communicate(timeout=120)
        assert second.returncode == 0, err[-3000:]
        releases = [(s.sysid, r) for s in swarm.states() for r in s.releases]
    _served_once(releases, where)  # every victim exactly one kit, at the stubs
    doc = json.loads(out)
    assert doc["live"]["ended"] == "complete", doc["live"]["processes"]
    assert doc["tasks_done"] == len(where) == doc["tasks_total"]
    assert [p["exit"] for p in doc["live"]["processes"]] == [0, 0, 0]
    assert doc["live"]["duplicates"] == []
    notes = "\n".join(doc["live"]["notes"])
    assert re.search(r"agent \d: [1-9]\d* deliveries and claims", notes), notes  # the kill's
    # What the vehicles did while no agent listened was reconciled: a kit booked
    # once, or the flight to it adopted.
    events = "\n".join(e for v in doc["live"]["vehicles"] for e in v["events"])
    assert re.search(r"released while no agent listened|flight adopted", events), events
    for p in agents:  # each agent went on in its own journal
        after = read_journal(p)
        assert len(after.events) > before[p] and any(after.of_kind("run_ended"))


def test_resume_with_agent_processes_and_no_agent_journal_is_refused_in_one_line(tmp_path, capsys):
    argv = ["run", "--agents", "process", "--resume", str(tmp_path / "x.journal")]
    assert main([*argv, "--connect", "udpin:127.0.0.1:14999"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "x-agent1.journal" in err[0] and "nothing to resume" in err[0], err
