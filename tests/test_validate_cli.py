"""Issue 13 at the command line: bad input is one line and exit 2, no traceback, no lost work.

Each test runs ``mrta`` as a subprocess (as the ``mrta`` script does: import,
then ``main()``) against 127.0.0.1 vehicles where one is needed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.bridge_peer import ScriptedVehicle, free_udp_port
from uav_bridge.mission_items import MissionItem

ROOT = Path(__file__).resolve().parents[1]
DEPOT = (47.3977, 8.5456)
# The `mrta` console script, exactly: import the module, then main().
MRTA = [sys.executable, "-c", "import sys; from uav_bridge.cli import main; sys.exit(main())"]


def _mrta(*argv, timeout=60):
    return subprocess.run(
        [*MRTA, *map(str, argv)], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def _one_line_error(proc, command: str, fragment: str, code: int = 2) -> None:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith(f"mrta {command}: error: "), proc.stderr
    assert fragment in proc.stderr, proc.stderr


def _plan(path: Path, lat: str = "47.40", *, command: int = 16, count: int = 1) -> Path:
    item = (
        f'{{"type": "SimpleItem", "command": {command}, "frame": 3, "autoContinue": true, '
        f'"params": [0, 0, 0, null, {lat}, 8.55, 20]}}'
    )
    path.write_text(
        '{"fileType": "Plan", "mission": {"plannedHomePosition": [47.3977, 8.5456, 488], '
        f'"items": [{", ".join([item] * count)}]}}}}'
    )
    return path


@pytest.fixture(scope="module")
def vehicle():
    """One scripted PX4 on loopback with a GPS fix and a home at DEPOT."""
    port = free_udp_port()
    with ScriptedVehicle(port, telemetry={"lat": DEPOT[0], "lon": DEPOT[1]}) as peer:
        yield peer, f"udpin:127.0.0.1:{port}"


# ----------------------------------------------------------------------------- finding 1


def test_a_nan_plan_is_refused_and_nothing_is_sent(vehicle, tmp_path):
    peer, url = vehicle
    before = len(peer.received_types)
    plan = _plan(tmp_path / "nan.plan", "NaN")  # used to upload as 0.0 and "verify"
    proc = _mrta("upload", "--connect", url, "--plan", plan)
    _one_line_error(proc, "upload", f"{plan}: mission item 0, field x (latitude): missing")
    assert "MISSION_COUNT" not in peer.received_types[before:]


@pytest.mark.parametrize(
    ("lat", "command", "count", "fragment"),
    [
        ("null", 16, 1, "mission item 0, field x (latitude): missing (null or NaN)"),
        ("Infinity", 16, 1, "mission item 0, params[4]: inf is not finite"),
        ("1e300", 16, 1, "mission item 0, field x (latitude): 1e+300 is outside [-90, 90]"),
        ("47.40", 70000, 1, "mission item 0, field command: 70000 is out of range"),
        ("47.40", 16, 70000, "70000 mission items, more than the 65535"),
        ("52.0", 16, 1, "is 512 km from the plan's home, more than the 200 km allowed"),
    ],
)
def test_bad_plans_are_refused_and_nothing_is_sent(
    vehicle, tmp_path, capsys, lat, command, count, fragment
):
    from uav_bridge.cli import main  # in-process: the subprocess path is shown above

    peer, url = vehicle
    before = len(peer.received_types)
    plan = _plan(tmp_path / "bad.plan", lat, command=command, count=count)
    assert main(["upload", "--connect", url, "--plan", str(plan)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"mrta upload: error: {plan}: ") and fragment in err
    assert "MISSION_COUNT" not in peer.received_types[before:]


def test_upload_checks_distance_from_the_vehicles_own_home(vehicle, tmp_path):
    _peer, url = vehicle
    # Sane by the plan's own home (items 1 km from it), 300 km from the vehicle's.
    plan = tmp_path / "elsewhere.plan"
    plan.write_text(
        '{"fileType": "Plan", "mission": {"plannedHomePosition": [50.1, 8.55, 0], "items": ['
        '{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0,0,0,null,50.11,8.55,20]}'
        "]}}"
    )
    proc = _mrta("upload", "--connect", url, "--plan", plan)
    _one_line_error(proc, "upload", "vehicle 1: mission not sent: mission item 0")
    assert "km from home, more than the 200 km allowed" in proc.stderr
    proc = _mrta("upload", "--connect", url, "--plan", plan, "--max-distance", "400", "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["verified"], proc.stderr


@pytest.mark.parametrize(
    ("change", "fragment", "suffix"),
    [
        ({"x": 2_140_000_000}, "field x (latitude): 214 is outside [-90, 90]", ".plan"),
        ({"z": float("inf")}, "field z (altitude): inf is not finite", ".waypoints"),
    ],
)
def test_download_refuses_to_write_what_would_not_load_back(
    vehicle, tmp_path, change, fragment, suffix
):
    peer, url = vehicle
    good = dict(seq=0, frame=6, command=16, x=474_000_000, y=85_500_000, z=20.0)
    peer.mission = [MissionItem(**good), MissionItem(**{**good, "seq": 1, **change})]
    out = tmp_path / f"back{suffix}"
    proc = _mrta("download", "--connect", url, "--out", out)
    _one_line_error(proc, "download", "vehicle 1 holds a mission that would not load back")
    assert "mission item 1" in proc.stderr and fragment in proc.stderr
    assert not out.exists()


# ----------------------------------------------------------------------------- finding 2


@pytest.mark.parametrize(
    ("argv", "command", "fragment"),
    [
        (["demo", "--map", "{tmp}/none/m.png"], "demo", "--map {tmp}/none/m.png: folder"),
        (["demo", "--map", "{tmp}"], "demo", "is a folder, give a file name"),
        (["demo", "--map", "{tmp}/m.gif"], "demo", "the file name must end in .png"),
        (
            ["download", "--out", "{tmp}/none/m.plan", "--connect", "udpin:127.0.0.1:1"],
            "download",
            "folder {tmp}/none does not exist",
        ),
        (
            ["download", "--out", "{tmp}/m.kml", "--connect", "udpin:127.0.0.1:1"],
            "download",
            "the file name must end in .plan",
        ),
        (["experiment", "compare", "--out", "{tmp}/file.txt"], "experiment", "is a file, not a"),
        (["experiment", "compare", "--out", "{tmp}/file.txt/sub"], "experiment", "cannot create"),
        (
            ["simulate", "--generate", "10000000", "--robots", "50"],
            "simulate",
            "--generate 10000000: more than the 100000 tasks allowed (it would take about 30.0 GB "
            "of memory); raise the limit with --max-tasks N",
        ),
        (["demo", "--tasks", "200000"], "demo", "raise the limit with --max-tasks N"),
    ],
)
def test_outputs_and_sizes_are_checked_before_the_work(tmp_path, argv, command, fragment):
    (tmp_path / "file.txt").write_text("")
    t0 = time.monotonic()
    proc = _mrta(*(a.format(tmp=tmp_path) for a in argv))
    _one_line_error(proc, command, fragment.format(tmp=tmp_path))
    assert time.monotonic() - t0 < 20  # refused at once, not after the flight


def test_run_with_a_bad_map_touches_no_vehicle(vehicle, tmp_path):
    peer, url = vehicle
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.40,8.55,60\n")
    before = len(peer.received_types)
    proc = _mrta("run", "--connect", url, "--tasks", tasks, "--map", tmp_path / "no" / "m.png")
    _one_line_error(proc, "run", "--map")
    assert not {"MISSION_COUNT", "COMMAND_LONG"} & set(peer.received_types[before:])


def test_summary_is_kept_when_the_map_cannot_be_written(tmp_path, capsys, monkeypatch):
    import uav_bridge.live_view
    from uav_bridge.cli import main

    def disk_full(result, path, **kw):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(uav_bridge.live_view, "plot_routes", disk_full)
    code = main(
        [
            "demo",
            "--vehicles",
            "1",
            "--tasks",
            "2",
            "--speedup",
            "1000",
            "--quiet",
            "--json",
            "--map",
            str(tmp_path / "m.png"),
        ]
    )
    out, err = capsys.readouterr()
    assert code == 2
    assert json.loads(out)["live"]["ended"] == "complete"  # the summary, whole
    assert (
        err == f"mrta demo: error: could not write the map {tmp_path / 'm.png'}: "
        "[Errno 28] No space left on device\n"
    )


# ----------------------------------------------------------------------------- Ctrl-C


def _interrupt(argv, wait_for: str | None, delay: float = 0.0):
    proc = subprocess.Popen(
        [*MRTA, *map(str, argv)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # As from a terminal: SIGINT not ignored, whatever the test runner does with it.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    seen = []
    if wait_for is not None:
        for line in proc.stderr:
            seen.append(line)
            if wait_for in line:
                break
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, "".join(seen) + err


@pytest.mark.parametrize(
    ("argv", "wait_for", "delay"),
    [
        (["run", "--connect", "udpin:127.0.0.1:{free}", "--tasks", "{tasks}"], "waiting for 1", 0),
        (["run", "--connect", "{url}", "--tasks", "{tasks}"], "waiting for GPS fix", 0.2),
        (
            [
                "upload",
                "--connect",
                "udpin:127.0.0.1:{free}",
                "--plan",
                "{plan}",
                "--timeout",
                "30",
            ],
            None,
            1.5,
        ),
        (["simulate", "--generate", "3000", "--robots", "50"], None, 0.5),  # in the imports
    ],
)
def test_ctrl_c_during_start_up_is_one_line_and_exit_130(tmp_path, argv, wait_for, delay):
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.40,8.55,60\n")
    plan = _plan(tmp_path / "ok.plan")
    port = free_udp_port()
    # No GPS fix: `run` waits for one, having sent nothing but stream requests.
    with ScriptedVehicle(port, telemetry={"lat": 0.0, "lon": 0.0, "fix": 1}) as peer:
        fill = dict(free=free_udp_port(), tasks=tasks, plan=plan, url=f"udpin:127.0.0.1:{port}")
        code, _out, err = _interrupt([a.format(**fill) for a in argv], wait_for, delay)
    assert code == 130, err
    assert "Traceback" not in err and err.endswith("mrta: interrupted\n"), err
    assert "MISSION_COUNT" not in peer.received_types
    assert not [c for c in peer.commands if c.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]


def test_an_import_broken_by_ctrl_c_is_an_interruption_too(monkeypatch, capsys):
    # Seen in CI: SIGINT inside scipy's HiGHS module init comes out as
    # "ImportError: initialization failed" chained to the KeyboardInterrupt.
    from uav_bridge import cli

    def broken_import():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(cli, "build_parser", broken_import)
    monkeypatch.setattr(cli, "_settle_interrupt", lambda: None)  # keep pytest's own SIGINT
    assert cli.main(["simulate"]) == 130
    assert capsys.readouterr().err == "mrta: interrupted\n"


def test_an_import_error_of_its_own_is_not_taken_for_an_interruption(monkeypatch):
    from uav_bridge import cli

    def broken_import():
        raise ImportError("no module named foo")

    monkeypatch.setattr(cli, "build_parser", broken_import)
    with pytest.raises(ImportError, match="foo"):
        cli.main(["simulate"])


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
def test_summary_goes_to_stderr_when_stdout_fails():
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [*MRTA, "simulate", "--generate", "5", "--robots", "2"],
            cwd=ROOT,
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    summary, error = proc.stderr.rsplit("\n", 2)[:2]
    assert "tasks done           5 / 5" in summary
    assert error == "mrta: error: standard output: No space left on device (the summary is above)"


def test_download_keeps_the_mission_when_the_file_fails(vehicle, tmp_path, capsys, monkeypatch):
    import uav_bridge.commands
    from uav_bridge.cli import main
    from uav_bridge.planfiles import read_wpl

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    peer, url = vehicle
    good = dict(frame=6, command=16, x=474_000_000, y=85_500_000, z=20.0)
    peer.mission = [MissionItem(seq=k, **good) for k in range(3)]
    monkeypatch.setattr(uav_bridge.commands, "write_mission_file", disk_full)
    out_file = tmp_path / "m.waypoints"
    assert main(["download", "--connect", url, "--out", str(out_file)]) == 2
    out, err = capsys.readouterr()
    assert err == (
        f"mrta download: error: could not write {out_file}: No space left on device; "
        "the mission is above, as QGC WPL 110\n"
    )
    out_file.write_text(out)  # what was printed is the file that could not be written
    assert [(i.seq, i.x, i.z) for i in read_wpl(out_file).items] == [
        (k, 474_000_000, 20.0) for k in range(3)
    ]


@pytest.fixture
def python_sigint_handler():
    """Python's own SIGINT handler in place (as in `mrta`), whatever the runner set."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def _swallowed_ctrl_c() -> None:
    # As CPython does with an exception raised in a weakref callback (importlib's
    # module-lock clean-up), or a library that takes it for a failed optional import.
    try:
        signal.raise_signal(signal.SIGINT)
    except KeyboardInterrupt:
        pass


def test_a_ctrl_c_dropped_during_the_imports_still_interrupts(
    monkeypatch, capsys, python_sigint_handler
):
    # Seen in CI and reproduced (3 in 150 runs of `mrta simulate` interrupted in its
    # first second): the Ctrl-C came during the subcommands' imports, was dropped,
    # and the simulation ran to its end and exited 0.
    from uav_bridge import cli

    real = cli.build_parser

    def parser_with_a_dropped_ctrl_c():
        parser = real()
        _swallowed_ctrl_c()
        return parser

    monkeypatch.setattr(cli, "build_parser", parser_with_a_dropped_ctrl_c)
    monkeypatch.setattr(cli, "_settle_interrupt", lambda: None)
    assert cli.main(["simulate", "--generate", "5", "--robots", "1"]) == 130
    out, err = capsys.readouterr()
    assert err == "mrta: interrupted\n" and out == ""  # the command never ran
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handed back


def test_a_ctrl_c_dropped_inside_a_command_that_then_exits_0_is_an_interruption(
    monkeypatch, capsys, python_sigint_handler
):
    import mission.cli
    from uav_bridge import cli

    def command(args):
        _swallowed_ctrl_c()
        return 0

    monkeypatch.setattr(mission.cli, "_cmd_simulate", command)
    monkeypatch.setattr(cli, "_settle_interrupt", lambda: None)
    assert cli.main(["simulate", "--generate", "5", "--robots", "1"]) == 130
    assert capsys.readouterr().err == "mrta: interrupted\n"
    # A command that handled the Ctrl-C itself keeps its own exit code.
    monkeypatch.setattr(mission.cli, "_cmd_simulate", lambda args: _swallowed_ctrl_c() or 130)
    assert cli.main(["simulate", "--generate", "5", "--robots", "1"]) == 130
    # Without a Ctrl-C nothing changes.
    monkeypatch.setattr(mission.cli, "_cmd_simulate", lambda args: 0)
    assert cli.main(["simulate", "--generate", "5", "--robots", "1"]) == 0
    assert capsys.readouterr().err == ""
