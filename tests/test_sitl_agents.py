"""``mrta run --agents process`` on real SITL vehicles: one ``mrta agent`` per autopilot.

One ArduCopter and one PX4 SIH, each flown by its own agent process over Zenoh
on loopback, with the same flight and the same checks as ``test_sitl_run``'s
mixed fleet (an independent observer on each vehicle: every delivery counted
is a real visit at the victim, on ArduPilot a real release there, and no
other release). Both autopilots in one test keep CI's cost to one flight
(about 35 s of wall time on two cores); it used to be opt-in because two
ArduCopters alone took ~50 s.
"""

from __future__ import annotations

import subprocess

import pytest

import tests.test_sitl_run as flight
from tests.sitl import HOME, sitl

pytestmark = pytest.mark.slow


def test_an_arducopter_and_a_px4_each_flown_by_its_own_agent_process(tmp_path, monkeypatch):
    run = subprocess.run

    def as_processes(cmd, **kw):
        # The ground station connects to no vehicle: the depot is given (the SITL home).
        return run([*cmd, "--agents", "process", "--depot", f"{HOME[0]},{HOME[1]}"], **kw)

    monkeypatch.setattr(flight.subprocess, "run", as_processes)
    victims = flight._victims()[:2]
    with (
        sitl("ardupilot", 1, speedup=flight.PX4_SPEEDUP, first_sysid=11) as ap,
        sitl("px4", 1, speedup=flight.PX4_SPEEDUP) as px4,
    ):
        vehicles = ap + px4
        out, observers = flight._fly(vehicles, victims, tmp_path, flight.PX4_SPEEDUP)
    flight._check(out, observers, vehicles, victims)
    assert out["live"]["agents"] == "process"
    assert [p["exit"] for p in out["live"]["processes"]] == [0, 0]
    by_kind = {v.autopilot: v.sysid for v in vehicles}
    served = {row["vehicle"]: row["delivered"] for row in out["live"]["vehicles"]}
    assert served[by_kind["ardupilot"]] > 0 and served[by_kind["px4"]] > 0, served
    # Every ArduPilot delivery is a gripper release its observer saw, nothing twice.
    (ap_obs,) = [o for o in observers if o.sysid == by_kind["ardupilot"]]
    assert len(ap_obs.releases) == served[by_kind["ardupilot"]]
    assert out["live"]["duplicates"] == []
