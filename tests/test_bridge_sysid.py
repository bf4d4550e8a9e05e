"""Two vehicles with one system id: a clear error naming both sources, not a missing HEARTBEAT.

Against stubs (two links, and two peers on one UDP port) and against two real
ArduCopter SITL instances started with the same ``--sysid`` (skipped when
``../shared/sitl`` is absent).
"""

from __future__ import annotations

import time

import pytest

from sim_stub import Swarm
from tests.bridge_peer import free_udp_port
from uav_bridge.cli import main
from uav_bridge.connection import Connection
from uav_bridge.mission_items import build_mission
from uav_bridge.planfiles import write_mission_file
from uav_bridge.sysids import DuplicateSystemIdError, HeartbeatSources

HINT = "give each vehicle its own system id (ArduPilot SYSID_THISMAV / --sysid, PX4 MAV_SYS_ID)"


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


class _Link:
    def __init__(self, url: str) -> None:
        self.url = url


def test_sources_clash_only_while_both_send():
    a, b = _Link("tcp:127.0.0.1:5760"), _Link("tcp:127.0.0.1:5770")
    s = HeartbeatSources(alive_s=3.0)
    for t in range(5):
        assert s.heard(1, a, None, now=float(t)) is None
    # A reconnect: the old source has stopped before the new one starts.
    assert s.heard(1, b, None, now=5.5) is None
    assert s.heard(1, b, None, now=6.5) is None
    assert s.heard(2, a, None, now=6.6) is None  # another id on the same link is fine
    # Both sending at once: two vehicles.
    error = s.heard(1, a, None, now=7.0)
    assert isinstance(error, DuplicateSystemIdError)
    assert str(error) == (
        f"vehicle 1 is heard on two links (tcp:127.0.0.1:5770 and tcp:127.0.0.1:5760): {HINT}"
    )
    u = _Link("udpin:127.0.0.1:14550")
    s.heard(3, u, ("127.0.0.1", 14580), now=0.0)
    s.heard(3, u, ("127.0.0.1", 14581), now=0.5)
    error = s.heard(3, u, ("127.0.0.1", 14580), now=1.0)
    assert str(error) == (
        "vehicle 3 is heard from two peers on udpin:127.0.0.1:14550 "
        f"(127.0.0.1:14581 and 127.0.0.1:14580): {HINT}"
    )


def test_two_stubs_on_two_links(capsys):
    with Swarm(1, speedup=10) as one, Swarm(1, speedup=10) as two:
        urls = [one.endpoints[0][1], two.endpoints[0][1]]
        with Connection(urls) as conn:
            start = time.monotonic()
            with pytest.raises(DuplicateSystemIdError) as err:
                conn.wait_vehicles(2, timeout=10)
            assert time.monotonic() - start < 5  # not the heartbeat timeout
        text = str(err.value)
        assert text.startswith("vehicle 1 is heard on two links (") and text.endswith(HINT)
        assert all(url in text for url in urls)
        argv = ["status", "--connect", urls[0], "--connect", urls[1]]
        code, out, err = _run(capsys, *argv)
    assert code == 2 and out == ""
    (line,) = err.strip().splitlines()
    assert line.startswith("mrta status: error: vehicle 1 is heard on two links (")
    assert all(url in line for url in urls) and line.endswith(HINT)


def test_two_stubs_on_one_port_upload_and_run_refuse(capsys, tmp_path):
    port = free_udp_port()
    url = f"udpin:127.0.0.1:{port}"
    plan = tmp_path / "m.plan"
    home = (47.3977, 8.5456)
    items = build_mission([(47.398, 8.546)], autopilot="px4", depot=home).items
    write_mission_file(plan, items, home=(*home, 488.0))
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.398,8.546,60\n")
    with Swarm(1, base_port=port, speedup=10) as one, Swarm(1, base_port=port, speedup=10) as two:
        code, _, err = _run(capsys, "upload", "--connect", url, "--plan", plan, "--timeout", "5")
        assert code == 2
        line = err.strip().splitlines()[-1]
        assert line.startswith(f"mrta upload: error: vehicle 1 is heard from two peers on {url} (")
        assert line.endswith(HINT) and "Traceback" not in err
        code, _, err = _run(
            capsys, "run", "--connect", url, "--tasks", tasks, "--depot", "47.3977,8.5456",
            "--quiet", "--fix-timeout", "10",
        )  # fmt: skip
        assert code == 2
        assert err.strip().splitlines()[-1].startswith("mrta run: error: vehicle 1 is heard")
        assert one.state(1).uploads_completed + two.state(1).uploads_completed <= 1


def test_two_stubs_one_id_on_two_links_fail_run(capsys, tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.398,8.546,60\n")
    with Swarm(1, speedup=10) as one, Swarm(1, speedup=10) as two:
        urls = [one.endpoints[0][1], two.endpoints[0][1]]
        code, _, err = _run(
            capsys, "run", "--connect", urls[0], "--connect", urls[1], "--tasks", tasks,
            "--depot", "47.3977,8.5456", "--quiet",
        )  # fmt: skip
    assert code == 2
    line = err.strip().splitlines()[-1]
    assert line.startswith("mrta run: error: vehicle 1 is heard on two links (")
    assert "no HEARTBEAT" not in err


def test_sitl_two_arducopters_with_one_sysid(capsys):
    from tests.sitl import sitl

    with sitl("ardupilot", 2, speedup=5, first_sysid=7, same_sysid=True) as vs:
        assert [v.sysid for v in vs] == [7, 7]
        code, out, err = _run(
            capsys, "status", "--connect", vs[0].url, "--connect", vs[1].url, "--timeout", "20"
        )
    assert code == 2 and out == ""
    (line,) = err.strip().splitlines()
    assert line == (
        f"mrta status: error: vehicle 7 is heard on two links ({vs[0].url} and {vs[1].url}): {HINT}"
    ) or line == (
        f"mrta status: error: vehicle 7 is heard on two links ({vs[1].url} and {vs[0].url}): {HINT}"
    )
