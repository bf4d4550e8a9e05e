"""``mrta run --agents process`` on real SITL vehicles: one ``mrta agent`` per ArduCopter.

The same flight and the same checks as ``test_sitl_run`` (an independent
observer on each vehicle: every delivery counted is a real release at the
victim, and no other release), with each agent in its own process over Zenoh
on loopback. It takes about 50 s of wall time on two cores, so CI runs it only
with ``MRTA_SITL_AGENTS=1``.
"""

from __future__ import annotations

import os
import subprocess

import pytest

import tests.test_sitl_run as flight
from tests.sitl import HOME, sitl

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.environ.get("MRTA_SITL_AGENTS") != "1",
        reason="about 50 s: set MRTA_SITL_AGENTS=1 to fly SITL with agent processes",
    ),
]


def test_two_arducopters_with_agent_processes_deliver_every_victim(tmp_path, monkeypatch):
    run = subprocess.run

    def as_processes(cmd, **kw):
        # The ground station connects to no vehicle: the depot is given (the SITL home).
        return run([*cmd, "--agents", "process", "--depot", f"{HOME[0]},{HOME[1]}"], **kw)

    monkeypatch.setattr(flight.subprocess, "run", as_processes)
    victims = flight._victims()
    with sitl("ardupilot", 2, speedup=flight.SPEEDUP) as vehicles:
        out, observers = flight._fly(vehicles, victims, tmp_path, flight.SPEEDUP)
    flight._check(out, observers, vehicles, victims)
    assert [p["exit"] for p in out["live"]["processes"]] == [0, 0]
    assert sum(len(o.releases) for o in observers) == len(victims)
    assert out["live"]["confirmed"]["gripper"] == len(victims)
