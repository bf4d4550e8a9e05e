"""``mrta run`` flies real SITL vehicles (ArduCopter, PX4 SIH, and both together)
through a victims file.

An independent observer on each vehicle's second link (its own pymavlink
connection: ArduPilot serial1, PX4's API link) records the track and every
gripper release the vehicle announces: every delivery that ``mrta run`` counts
must be a victim reached at delivery height, on ArduPilot a release within 25 m
of that victim, and no ArduPilot release may happen anywhere else.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tests.sitl import HOME, sitl
from tests.sitl_observer import Observer, metres
from tests.udp_relays import MutableUdpRelay, StallFirstUpload

pytestmark = pytest.mark.slow

SPEEDUP = 10.0
#: PX4 SIH runs 4.7 times real time at PX4_SIM_SPEED_FACTOR=5 (measured on 2 cores).
PX4_SPEEDUP = 5.0
#: Victims around home: (north m, east m).
OFFSETS = [(180, 0), (0, 200), (-160, 60), (120, -150), (-90, -180), (220, 160)]


def _victims() -> list[tuple[int, float, float]]:
    lat0, lon0 = HOME[0], HOME[1]
    per_deg_lat = 111_320.0
    per_deg_lon = 111_320.0 * math.cos(math.radians(lat0))
    return [
        (k + 1, lat0 + n / per_deg_lat, lon0 + e / per_deg_lon) for k, (n, e) in enumerate(OFFSETS)
    ]


def _fly(
    vehicles, victims, tmp_path, speedup: float, urls: dict[int, str] | None = None
) -> tuple[dict, list[Observer]]:
    """`mrta run` (as a user types it) over `vehicles` (reached at ``urls[sysid]``
    where given); the independent observers' records."""
    tasks = tmp_path / "victims.csv"
    tasks.write_text(
        "id,lat,lon,deadline_min\n"
        + "".join(f"{i},{lat:.7f},{lon:.7f},90\n" for i, lat, lon in victims)
    )
    observers = [Observer(v.observer_url, v.sysid) for v in vehicles]
    try:
        cmd = [sys.executable, "-m", "uav_bridge.cli", "run"]
        for v in vehicles:
            cmd += ["--connect", (urls or {}).get(v.sysid, v.url)]
        cmd += [
            "--tasks", str(tasks),
            "--speedup", f"{speedup:g}",
            "--speed", "36",  # ArduCopter's WPNAV_SPEED default, 10 m/s
            "--range", "3",  # the SITL battery: about 6.5 minutes of flight
            "--reserve", "0.5",
            "--payload", "2",  # a return to the depot (battery swap) per two victims
            "--wait", "30",
            "--timeout", "420",
            "--json", "--quiet",
        ]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=480)
    finally:
        for o in observers:
            o.close()
    logs = "\n".join(v.log_tail(15) for v in vehicles)
    assert proc.returncode == 0, f"{proc.stderr[-3000:]}\n{logs}"
    return json.loads(proc.stdout), observers


def _fly_mixed(
    px4s: int, victims, tmp_path, stall: StallFirstUpload | None = None
) -> tuple[list, dict, list[Observer]]:
    """One ArduCopter (system id 11) and `px4s` PX4 SIH instances, flown by `_fly`;
    with `stall`, the last PX4's link goes through a relay that loses its first
    upload (:class:`tests.udp_relays.StallFirstUpload`)."""
    with (
        sitl("ardupilot", 1, speedup=PX4_SPEEDUP, first_sysid=11) as ap,
        sitl("px4", px4s, speedup=PX4_SPEEDUP) as px4,
    ):
        vehicles = ap + px4
        relay = None
        if stall is not None:
            host, port = px4[-1].url.removeprefix("udpout:").rsplit(":", 1)
            relay = MutableUdpRelay((host, int(port)), drop=stall)
        try:
            urls = {px4[-1].sysid: relay.url} if relay else None
            out, observers = _fly(vehicles, victims, tmp_path, PX4_SPEEDUP, urls)
        finally:
            if relay:
                relay.close()
    return vehicles, out, observers


def _check(out: dict, observers: list[Observer], vehicles, victims) -> None:
    live = out["live"]
    assert live["ended"] == "complete"
    assert out["tasks_done"] == len(victims), live
    # A real autopilot's telemetry is never taken for impossible (uav_bridge.telemetry_check).
    assert live["dropped"]["insane"] == 0, (
        live["dropped"],
        [(row["vehicle"], row.get("last_insane")) for row in live["vehicles"]],
    )
    where = {i: (lat, lon) for i, lat, lon in victims}
    by_sysid = {o.sysid: o for o in observers}
    kind = {v.sysid: v.autopilot for v in vehicles}
    for route, row in zip(out["routes"], live["vehicles"], strict=True):
        obs = by_sysid[row["vehicle"]]
        delivered = [s["task"] for s in route if s["task"] is not None and s["delivered"]]
        assert obs.max_rel_alt_m > 5.0
        for tid in delivered:
            # Every delivery counted is a victim really reached, at delivery height ...
            lat, lon = where[tid]
            assert obs.closest(lat, lon, below_m=15.0) <= 25.0, (row["vehicle"], tid)
            if kind[row["vehicle"]] == "ardupilot":
                # ... and a release the vehicle announced within 25 m of it.
                near = [metres(lat, lon, r.lat, r.lon) for r in obs.releases]
                assert near and min(near) <= 25.0, (row["vehicle"], tid, near, obs.texts[-20:])
        if kind[row["vehicle"]] == "ardupilot":
            # The vehicle released nowhere else, and never twice.
            for r in obs.releases:
                d = min((metres(*where[t], r.lat, r.lon) for t in delivered), default=math.inf)
                assert d <= 25.0, (row["vehicle"], r, delivered)
            assert len(obs.releases) == len(delivered), (row["vehicle"], obs.releases, delivered)


def test_two_arducopters_deliver_every_victim_and_each_delivery_is_a_real_release(tmp_path):
    victims = _victims()
    with sitl("ardupilot", 2, speedup=SPEEDUP) as vehicles:
        out, observers = _fly(vehicles, victims, tmp_path, SPEEDUP)
    _check(out, observers, vehicles, victims)
    assert sum(len(o.releases) for o in observers) == len(victims)
    assert out["live"]["confirmed"]["gripper"] == len(victims)


def test_a_mixed_fleet_of_arducopter_and_two_px4_delivers_every_victim(tmp_path):
    # Two PX4 instances side by side (their own ports and system ids) and an
    # ArduCopter, in one run: what a two-PX4 run and a mixed run each flew apart
    # before (about 45 s of CI each).
    # The second PX4's first upload is lost on its link (every item after the
    # first, for 4 s): PX4 gives up after 5 s of its clock with only "Operation
    # timeout", and the vehicle is tried again rather than retired (seen in CI under
    # load: it never flew). _check holds every vehicle to a real flight.
    victims = _victims()[:5]
    stall = StallFirstUpload(window_s=4.0)
    vehicles, out, observers = _fly_mixed(2, victims, tmp_path, stall)
    _check(out, observers, vehicles, victims)
    stalled = next(r for r in out["live"]["vehicles"] if r["vehicle"] == vehicles[-1].sysid)
    assert stall.dropped > 0 and "upload failed" in " | ".join(stalled["events"]), stalled
    assert stalled["state"] != "retired" and out["live"]["rejected"] == [], stalled
    kind = {v.sysid: v.autopilot for v in vehicles}
    served = {row["vehicle"]: row["delivered"] for row in out["live"]["vehicles"]}
    by_kind = {k: sum(n for v, n in served.items() if kind[v] == k) for k in ("ardupilot", "px4")}
    assert by_kind["ardupilot"] > 0 and by_kind["px4"] > 0, served
    # PX4 reports its release items reached; ArduPilot only its gripper text.
    confirmed = out["live"]["confirmed"]
    # (A PX4 release report lost on the busy loopback leaves a later item's, or with
    # that lost too, MISSION_CURRENT past the release: both seen in CI.)
    px4_ways = confirmed["item_reached"] + confirmed["later_item"] + confirmed["progress"]
    assert px4_ways == by_kind["px4"], (confirmed, served)
    assert confirmed["gripper"] == by_kind["ardupilot"], (confirmed, served)


# ``mrta run --agents process`` on real SITL vehicles: one ``mrta agent`` per autopilot.
# One ArduCopter and one PX4 SIH, each flown by its own agent process over Zenoh on
# loopback, with the same flight and checks as the mixed fleet above. In this file, not
# one of its own: with whole files per pytest worker, two SITL fleets never fly at once
# on CI's two cores (side by side, each starved the other: PX4 SIH's clock fell to 0.3x).


def test_an_arducopter_and_a_px4_each_flown_by_its_own_agent_process(tmp_path, monkeypatch):
    run = subprocess.run

    def as_processes(cmd, **kw):
        # The ground station connects to no vehicle: the depot is given (the SITL home).
        return run([*cmd, "--agents", "process", "--depot", f"{HOME[0]},{HOME[1]}"], **kw)

    monkeypatch.setattr(subprocess, "run", as_processes)
    victims = _victims()[:2]
    vehicles, out, observers = _fly_mixed(1, victims, tmp_path)
    _check(out, observers, vehicles, victims)
    assert out["live"]["agents"] == "process"
    assert [p["exit"] for p in out["live"]["processes"]] == [0, 0]
    by_kind = {v.autopilot: v.sysid for v in vehicles}
    served = {row["vehicle"]: row["delivered"] for row in out["live"]["vehicles"]}
    assert served[by_kind["ardupilot"]] > 0 and served[by_kind["px4"]] > 0, served
    # Every ArduPilot delivery is a gripper release its observer saw, nothing twice.
    (ap_obs,) = [o for o in observers if o.sysid == by_kind["ardupilot"]]
    assert len(ap_obs.releases) == served[by_kind["ardupilot"]]
    assert out["live"]["duplicates"] == []
