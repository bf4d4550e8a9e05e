"""``mrta stub`` and ``python -m sim_stub``: endpoints, clean shutdown, bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_stub import free_udp_ports
from tests.test_stub_client import Client
from uav_bridge.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_json_lists_endpoints_and_duration_ends_the_run(capsys):
    assert main(["stub", "--vehicles", "3", "--base-port", "0", "--duration", "0.5",
                 "--json", "--autopilot", "ardupilot"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["autopilot"] == "ardupilot"
    assert [v["sysid"] for v in out["vehicles"]] == [1, 2, 3]
    for v in out["vehicles"]:
        assert v["pymavlink"] == f"udpin:127.0.0.1:{v['port']}"
        assert v["mavsdk"] == f"udpin://127.0.0.1:{v['port']}"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--home", "91,8"], "latitude 91.0"),
        (["--home", "abc"], "is not LAT,LON"),
        (["--loss", "1.5"], "not a probability"),
        (["--dropout", "2"], "is not VEHICLE:SECONDS"),
        (["--drop", "2"], "is not VEHICLE:MINUTES"),
        (["--seed", "-1"], "argument --seed: '-1' is not a seed"),
        (["--vehicles", "2", "--dropout", "3:10"], "dropout: vehicle 3 is not in 1..2"),
        (["--speedup", "5000"], "speedup must be in [1, 1000]"),
        (["--vehicles", "0"], "n (vehicles) must be"),
        (["--base-port", "80"], "base_port must be"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, needle):
    with pytest.raises(SystemExit) as info:
        code = main(["stub", "--duration", "0", *argv])
        raise SystemExit(code)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1]
    assert err[-1].startswith("mrta stub: error:") or "usage" in err[0]
    assert not any("Traceback" in line for line in err)


def test_drop_is_in_minutes_as_in_demo_and_the_old_dropout_still_in_seconds(monkeypatch, capsys):
    import sim_stub.cli

    seen = {}

    class Recorder(sim_stub.cli.Swarm):
        def __init__(self, *a, **kw):
            seen.update(kw["dropouts"])
            super().__init__(*a, **kw)

    monkeypatch.setattr(sim_stub.cli, "Swarm", Recorder)
    argv = ["stub", "--vehicles", "3", "--base-port", "0", "--duration", "0", "--json"]
    assert main([*argv, "--drop", "1:2.5", "--dropout", "3:30"]) == 0
    assert seen == {1: 150.0, 3: 30.0}
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["stub", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--drop VEHICLE:MIN" in text and "MIN minutes of simulated time" in text
    assert "--dropout" not in text


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_python_m_sim_stub_serves_then_stops_cleanly_on_signal(sig):
    base = free_udp_ports(1)[0]
    base = min(base, 65000)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_stub", "--vehicles", "2", "--base-port", str(base),
         "--speedup", "10", "--status-every", "0.5"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"vehicle 1: udpin:127.0.0.1:{base}")
        c = Client(f"udpin:127.0.0.1:{base + 1}", target=2)
        assert c.wait_heartbeat(10).get_srcSystem() == 2
        c.close()
        time.sleep(0.7)
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "stub: stopped" in err
    assert "airborne" in err  # a status line was printed
    assert "Traceback" not in err
