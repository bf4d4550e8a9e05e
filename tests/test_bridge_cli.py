"""mrta upload / download / status, in-process and as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle, free_udp_port
from uav_bridge.cli import main
from uav_bridge.mission_items import build_mission
from uav_bridge.planfiles import read_mission_file, write_mission_file

ROOT = Path(__file__).resolve().parents[1]
DEPOT = (47.3977419, 8.5455938)


@pytest.fixture
def plan(tmp_path):
    path = tmp_path / "mission.plan"
    items = build_mission([(47.40, 8.55), (47.401, 8.551)], autopilot="px4", depot=DEPOT).items
    write_mission_file(path, items, home=(*DEPOT, 488.0))
    return path, items


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_upload_verified_and_started(capsys, plan):
    path, items = plan
    port = free_udp_port()
    with ScriptedVehicle(port) as peer:
        code, out, _ = _run(
            capsys,
            "upload",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--plan",
            str(path),
            "--start",
            "--json",
        )
        assert code == 0
        summary = json.loads(out)
        assert summary["items"] == len(items) and summary["verified"] and summary["started"]
        assert [(m.seq, m.command, m.x) for m in peer.mission] == [
            (i.seq, i.command, i.x) for i in items
        ]
        # PX4 (the scripted vehicle's autopilot) arms for MISSION_START itself: no ARM
        # first, which in AUTO.MISSION would fly before the start (PX4 SITL).
        sent = [c.command for c in peer.commands]
        assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in sent
        assert sent[-1:] == [mavlink.MAV_CMD_MISSION_START]


def test_upload_to_ardupilot_adds_home_and_download_writes_wpl(capsys, plan, tmp_path):
    path, items = plan
    port = free_udp_port()
    with ScriptedVehicle(port, sysid=4, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA) as peer:
        url = f"udpin://127.0.0.1:{port}"
        code, out, _ = _run(capsys, "upload", "--connect", url, "--plan", str(path), "--sysid", "4")
        assert (
            code == 0
            and f"uploaded {len(items) + 1} items to vehicle 4 (ardupilot), verified" in out
        )
        assert len(peer.mission) == len(items) + 1 and peer.mission[0].frame == 0
        out_wpl = tmp_path / "back.waypoints"
        code, out, _ = _run(capsys, "download", "--connect", url, "--out", str(out_wpl))
        assert code == 0 and f"downloaded {len(items) + 1} items" in out
        assert len(read_mission_file(out_wpl).items) == len(items) + 1
        out_plan = tmp_path / "back.plan"
        assert _run(capsys, "download", "--connect", url, "--out", str(out_plan))[0] == 0
        back = read_mission_file(out_plan)
        assert back.autopilot == "ardupilot" and len(back.items) == len(items)
        assert [i.x for i in back.items] == [i.x for i in items]


def test_status_json_and_table(capsys):
    port = free_udp_port()
    telemetry = {"lat": 47.3977, "lon": 8.5456, "battery": 75, "landed": 1}
    with ScriptedVehicle(port, sysid=2, telemetry=telemetry):
        url = f"udpin:127.0.0.1:{port}"
        code, out, _ = _run(capsys, "status", "--connect", url, "--listen", "0.5", "--json")
        assert code == 0
        (vehicle,) = json.loads(out)["vehicles"]
        assert vehicle["sysid"] == 2 and vehicle["autopilot"] == "px4"
        assert vehicle["remaining_range_km"] == pytest.approx(0.75 * 140 - 14)
        code, out, _ = _run(capsys, "status", "--connect", url, "--listen", "0.5")
        assert code == 0
        header, row = out.strip().splitlines()
        assert header.split()[:3] == ["sysid", "autopilot", "mode"]
        assert row.split()[0] == "2" and "91.0" in row and "on_ground" in row


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["upload", "--plan", "{missing}"], "no such file"),
        (["upload", "--plan", "{plan}", "--timeout", "0.3"], "no HEARTBEAT from any vehicle"),
        (["download", "--out", "{tmp}/x.waypoints", "--timeout", "0.3"], "no HEARTBEAT"),
        (["status", "--timeout", "0.3"], "heard 0 of 1 vehicle"),
    ],
)
def test_errors_are_one_line(capsys, plan, tmp_path, args, fragment):
    path, _ = plan
    port = free_udp_port()
    argv = [a.format(missing=tmp_path / "none.plan", plan=path, tmp=tmp_path) for a in args] + [
        "--connect",
        f"udpin:127.0.0.1:{port}",
    ]
    code, out, err = _run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"mrta {args[0]}: error: ") and fragment in err


def test_rejected_upload_is_one_line(capsys, plan):
    path, _ = plan
    port = free_udp_port()
    with ScriptedVehicle(port, ack_result=mavlink.MAV_MISSION_NO_SPACE):
        code, _, err = _run(
            capsys, "upload", "--connect", f"udpin:127.0.0.1:{port}", "--plan", str(path)
        )
    assert code == 2
    assert (
        err == "mrta upload: error: vehicle 1 rejected the mission upload: MAV_MISSION_NO_SPACE\n"
    )


def test_bad_url_and_bad_file_as_a_subprocess(tmp_path):
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\n")
    for argv, fragment in [
        (["--connect", "http://127.0.0.1:1", "--plan", str(bad)], f"{bad}, line 2"),
        (
            ["--connect", "udpin:127.0.0.1:x", "--plan", str(ROOT / "pyproject.toml")],
            "unknown mission file type",
        ),
    ]:
        proc = subprocess.run(
            [sys.executable, "-m", "uav_bridge.cli", "upload", *argv],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr and fragment in proc.stderr
        assert proc.stderr.count("\n") == 1
    proc = subprocess.run(
        [sys.executable, "-m", "uav_bridge.cli", "status", "--connect", "udpin:127.0.0.1:port"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "port 'port' is not a number" in proc.stderr


def test_help_explains_every_option():
    for command in ("upload", "download", "status"):
        proc = subprocess.run(
            [sys.executable, "-m", "uav_bridge.cli", command, "--help"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0 and "--connect URL" in proc.stdout and "--json" in proc.stdout


# ----------------------------------------------------------------------------- LAT,LON


def _lat_lon_options():
    """(subcommand, option, dest) of every LAT,LON option of mrta."""
    from uav_bridge.cli import build_parser

    sub = build_parser()._subparsers._group_actions[0]
    return [
        (name, action.option_strings[-1], action.dest)
        for name, p in sub.choices.items()
        for action in p._actions
        if action.metavar == "LAT,LON"
    ]


# What else each subcommand needs to parse.
_REQUIRED = {
    "simulate": ["--generate", "3", "--robots", "1"],
    "run": ["--connect", "udpin:127.0.0.1:14550", "--tasks", "t.csv"],
    "stub": [],
    "agent": ["--connect", "udpin:127.0.0.1:14550"],
    "watch": ["--peer", "tcp/127.0.0.1:7447"],
}


def test_every_lat_lon_option_takes_a_negative_first_number():
    from mission.argtypes import join_negative_values
    from uav_bridge.cli import build_parser

    found = _lat_lon_options()
    assert {(c, o) for c, o, _ in found} == {
        ("simulate", "--depot"),
        ("run", "--depot"),
        ("stub", "--home"),
        ("agent", "--depot"),
        ("watch", "--depot"),
    }  # a new one: add it to _REQUIRED
    for command, option, dest in found:
        for words in ([option, "-35.36,149.16"], [f"{option}=-35.36,149.16"]):
            argv = [command, *words, *_REQUIRED[command]]
            args = build_parser().parse_args(join_negative_values(argv))
            assert getattr(args, dest) == (-35.36, 149.16), argv
        argv = [command, option, "-19.5,-155.25", *_REQUIRED[command]]
        args = build_parser().parse_args(join_negative_values(argv))
        assert getattr(args, dest) == (-19.5, -155.25)


def test_join_negative_values_touches_only_an_option_and_its_number_list():
    from mission.argtypes import join_negative_values

    assert join_negative_values(["--depot", "-35.36, 149.16", "--seed", "-3"]) == [
        "--depot=-35.36, 149.16",
        "--seed",
        "-3",  # one negative number argparse reads by itself
    ]
    assert join_negative_values(["--depot", "-1e1,2", "-x", "-.5,3"]) == [
        "--depot=-1e1,2",
        "-x=-.5,3",
    ]
    same = ["run", "--depot=-35,149", "--tasks", "-35,149", "--", "--depot", "-1,2"]
    assert join_negative_values(same[:2]) == same[:2]
    assert join_negative_values(same)[-3:] == ["--", "--depot", "-1,2"]
    assert join_negative_values(["--depot", "-a,1"]) == ["--depot", "-a,1"]
    assert join_negative_values(["--depot", "-35,east"]) == ["--depot=-35,east"]


def test_simulate_with_a_southern_depot_both_forms(capsys, tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,-35.35,149.17,120\n2,-35.37,149.15,120\n")
    outs = []
    for depot in (["--depot", "-35.36,149.16"], ["--depot=-35.36,149.16"]):
        code, out, err = _run(
            capsys, "simulate", "--tasks", str(tasks), *depot, "--robots", "1", "--json"
        )
        assert code == 0, err
        outs.append(json.loads(out))
    for d in outs:
        d.pop("wall_time_s", None)
        d.pop("compute_time_s_per_robot", None)
        d.pop("compute_time_s_total", None)
        d.pop("decision_time_ms_median", None)
    assert outs[0] == outs[1] and outs[0]["tasks_done"] == 2


def test_bad_lat_lon_is_one_line_naming_the_option(capsys):
    code = None
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--generate", "3", "--robots", "1", "--depot", "-35.36,east"])
    code = exit_.value.code
    err = capsys.readouterr().err
    assert code == 2 and "argument --depot: '-35.36,east' is not LAT,LON" in err
    assert "Traceback" not in err


# ----------------------------------------------------------------------------- prefixes


def test_refused_upload_names_the_vehicle_once(capsys, plan):
    path, _ = plan
    port = free_udp_port()
    with ScriptedVehicle(port, ack_result=mavlink.MAV_MISSION_DENIED):
        code, _, err = _run(
            capsys, "upload", "--connect", f"udpin:127.0.0.1:{port}", "--plan", str(path)
        )
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line == "mrta upload: error: vehicle 1 rejected the mission upload: MAV_MISSION_DENIED"


def test_run_summary_names_a_refusing_vehicle_once(capsys, tmp_path):
    from sim_stub import Swarm, VehicleConfig

    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.401,8.549,3\n")
    config = VehicleConfig(position_delay_s=0.5)
    with Swarm(1, speedup=300, home=DEPOT, config=config) as swarm:
        swarm.vehicle(1).refuse_uploads()
        argv = ["run", "--connect", swarm.endpoints[0][1], "--tasks", str(tasks), "--quiet"]
        code, out, _ = _run(capsys, *argv, "--speedup", "300", "--timeout", "60")
        code_json, out_json, _ = _run(
            capsys, *argv, "--speedup", "300", "--timeout", "60", "--json"
        )
    assert code == 1 == code_json  # no vehicle left to fly: the run is over, failed
    refused = [line for line in out.splitlines() if "upload refused" in line]
    assert refused == [
        "    upload refused: vehicle 1 rejected the mission upload: MAV_MISSION_DENIED"
    ]
    live = json.loads(out_json)["live"]
    assert live["ended"] == "no vehicles"
    assert live["rejected"] == ["vehicle 1 rejected the mission upload: MAV_MISSION_DENIED"]
    events = live["vehicles"][0]["events"]
    (event,) = [e for e in events if "mission refused" in e]
    assert event.count("vehicle 1") == 1, event


def test_naming_helpers():
    from uav_bridge.naming import about_vehicle, error_text, without_vehicle

    assert about_vehicle(1, "vehicle 1: verify failed") == "vehicle 1: verify failed"
    assert about_vehicle(1, "verify failed") == "vehicle 1: verify failed"
    assert about_vehicle(1, "vehicle 12: lost") == "vehicle 1: vehicle 12: lost"
    assert without_vehicle(3, "vehicle 3 did not arm") == "did not arm"
    assert error_text(2, TimeoutError("vehicle 2: no COMMAND_ACK")) == (
        "TimeoutError: no COMMAND_ACK"
    )


def test_commands_that_decide_nothing_start_without_the_solver():
    # scipy.optimize (0.7 s) and scipy.io (0.3 s) were imported by every `mrta`
    # command, through the parser; `mrta status` paid 1.3 s to start.
    code = (
        "import sys\n"
        "from uav_bridge.cli import build_parser\n"
        "build_parser().parse_args(['status', '--connect', 'udpin:127.0.0.1:1'])\n"
        "print(sorted(m for m in ('scipy.optimize', 'scipy.io') if m in sys.modules))\n"
        "from mission.methods import make_method\n"
        "make_method('dec')\n"
        "print('scipy.optimize' in sys.modules)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    # ... and a run loads the solver before its first decision, not in it.
    assert proc.stdout.split("\n")[:2] == ["[]", "True"], proc.stdout
