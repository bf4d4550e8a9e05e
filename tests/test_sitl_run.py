"""``mrta run`` flies two real ArduCopter SITL vehicles through a victims file.

An independent observer on each vehicle's second port (its own pymavlink link)
records every gripper release with the vehicle's position: every delivery that
``mrta run`` counts must be a release within 25 m of that victim, and no release
may happen anywhere else.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tests.sitl import HOME, sitl
from tests.sitl_observer import Observer, metres

pytestmark = pytest.mark.slow

SPEEDUP = 10.0
#: Victims around home: (north m, east m).
OFFSETS = [(180, 0), (0, 200), (-160, 60), (120, -150), (-90, -180), (220, 160)]


def _victims() -> list[tuple[int, float, float]]:
    lat0, lon0 = HOME[0], HOME[1]
    per_deg_lat = 111_320.0
    per_deg_lon = 111_320.0 * math.cos(math.radians(lat0))
    return [
        (k + 1, lat0 + n / per_deg_lat, lon0 + e / per_deg_lon) for k, (n, e) in enumerate(OFFSETS)
    ]


def test_two_arducopters_deliver_every_victim_and_each_delivery_is_a_real_release(tmp_path):
    victims = _victims()
    tasks = tmp_path / "victims.csv"
    tasks.write_text(
        "id,lat,lon,deadline_min\n"
        + "".join(f"{i},{lat:.7f},{lon:.7f},90\n" for i, lat, lon in victims)
    )
    with sitl("ardupilot", 2, speedup=SPEEDUP) as vehicles:
        observers = [Observer(v.observer_url, v.sysid) for v in vehicles]
        try:
            cmd = [sys.executable, "-m", "uav_bridge.cli", "run"]
            for v in vehicles:
                cmd += ["--connect", v.url]
            cmd += [
                "--tasks", str(tasks),
                "--speedup", f"{SPEEDUP:g}",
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
    out = json.loads(proc.stdout)
    live = out["live"]
    assert live["ended"] == "complete"
    assert out["tasks_done"] == len(victims), live
    where = {i: (lat, lon) for i, lat, lon in victims}
    by_sysid = {o.sysid: o for o in observers}
    for route, row in zip(out["routes"], live["vehicles"], strict=True):
        obs = by_sysid[row["vehicle"]]
        delivered = [s["task"] for s in route if s["task"] is not None and s["delivered"]]
        assert obs.max_rel_alt_m > 5.0
        # Every delivery counted is a release within 25 m of that victim ...
        for tid in delivered:
            lat, lon = where[tid]
            near = [metres(lat, lon, r.lat, r.lon) for r in obs.releases]
            assert near and min(near) <= 25.0, (row["vehicle"], tid, near, obs.texts[-20:])
        # ... and the vehicle released nowhere else, and never twice.
        for r in obs.releases:
            d = min(metres(*where[t], r.lat, r.lon) for t in delivered) if delivered else math.inf
            assert d <= 25.0, (row["vehicle"], r, delivered)
        assert len(obs.releases) == len(delivered), (row["vehicle"], obs.releases, delivered)
    assert sum(len(o.releases) for o in observers) == len(victims)
