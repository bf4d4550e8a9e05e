"""MAVLink 2 signing between the bridge and the stub (ArduPilot's rules, sim_stub.signing):
key files, SETUP_SIGNING, signed uploads and commands, unsigned and forged messages
dropped on both sides, signing switched off again, PX4 refused."""

from __future__ import annotations

import json
import secrets
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import DEFAULT_HOME, Swarm, VehicleConfig
from uav_bridge.cli import main
from uav_bridge.connection import Connection, parse_url
from uav_bridge.demo import DemoOptions, run_demo
from uav_bridge.mission_items import build_mission
from uav_bridge.signing import (
    SigningError,
    disable_signing_message,
    load_key,
    make_codec,
    mavlink_timestamp,
    start_signing,
)

FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)
KEY = bytes(range(1, 33))


def _key_file(tmp_path, key: bytes = KEY, name: str = "fleet.key"):
    path = tmp_path / name
    path.write_text(key.hex() + "\n")
    return path


def _wait(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


class Outsider:
    """Another process on 127.0.0.1 that talks MAVLink, unsigned or with its own key."""

    def __init__(self, key: bytes | None = None, sysid: int = 1, compid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.codec = make_codec(key, sysid, compid)
        self.parser = mavlink.MAVLink(None, 250, 1)
        self.parser.robust_parsing = True

    def send(self, msg, dest) -> None:
        self.sock.sendto(msg.pack(self.codec), dest)

    def heard(self, seconds: float) -> list:
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            out += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out

    def close(self) -> None:
        self.sock.close()


def _arm(target: int = 1):
    return mavlink.MAVLink_command_long_message(
        target, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )


# ----------------------------------------------------------------------------- key files


def test_key_file_reads_64_hex_digits_either_case(tmp_path):
    key = secrets.token_bytes(32)
    path = tmp_path / "k"
    path.write_text("  " + key.hex().upper() + "\r\n")
    assert load_key(path) == key


@pytest.mark.parametrize(
    "content, problem",
    [
        (None, "no such signing key file"),
        ("abc123\n", "expected 64 hex digits (a 32-byte key), got 6 characters"),
        ("0" * 63 + "g", "character 64 ('g') is not a hex digit"),
        ("00" * 32, "the all-zero key switches signing off"),
        ("my secret passphrase", "expected 64 hex digits"),
    ],
)
@pytest.mark.parametrize("command", ["run", "demo", "upload", "download"])
def test_bad_key_file_is_one_line_naming_the_file_exit_2(
    tmp_path, capsys, content, problem, command
):
    path = tmp_path / "fleet.key"
    if content is not None:
        path.write_text(content)
    tasks = tmp_path / "t.csv"
    tasks.write_text("id,lat,lon,deadline_min\n1,47.39,8.54,60\n")
    argv = {
        "run": ["run", "--connect", "udpin:127.0.0.1:0", "--tasks", str(tasks)],
        "demo": ["demo", "--autopilot", "ardupilot", "--quiet", "--no-map"],
        "upload": ["upload", "--connect", "udpin:127.0.0.1:0", "--plan", str(tasks)],
        "download": [
            "download",
            "--connect",
            "udpin:127.0.0.1:0",
            "--out",
            str(tmp_path / "o.plan"),
        ],
    }[command]
    if command == "upload":
        plan = tmp_path / "m.waypoints"
        plan.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t10\t1\n")
        argv[-1] = str(plan)
    code = main([*argv, "--signing-key", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"mrta {command}: error: {path}: ") and problem in err[0]


def test_stub_refuses_a_bad_key_file_in_one_line(tmp_path):
    path = tmp_path / "short.key"
    path.write_text("abcd")
    r = subprocess.run(
        [sys.executable, "-m", "sim_stub", "--autopilot", "ardupilot", "--base-port", "0",
         "--signing-key", str(path), "--duration", "0"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1
    assert f"{path}: expected 64 hex digits" in lines[0]


def test_mavlink_timestamp_counts_10us_since_2015():
    assert mavlink_timestamp(1420070400.0) == 0
    assert mavlink_timestamp(1420070401.5) == 150_000


# ----------------------------------------------------------------------------- on the wire


def test_bridge_keys_an_unsigned_stub_then_only_signed_messages_count():
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST) as swarm:
        url = swarm.endpoints[0][1]
        with Connection([url], signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            start_signing([vehicle], KEY)
            st = swarm.state(1)
            assert st.signing and vehicle.filter.signs
            assert swarm.vehicle(1)._v.signing.stored[0] == KEY
            # A signed upload, verified by a signed download, and a signed command.
            mission = build_mission(
                [(DEFAULT_HOME[0] + 0.001, DEFAULT_HOME[1])],
                autopilot="ardupilot",
                depot=DEFAULT_HOME,
            )
            assert vehicle.upload_mission(mission).verified
            assert len(swarm.state(1).mission) == len(mission.items)
            vehicle.set_mode("GUIDED")
            assert swarm.state(1).mode == "GUIDED"

            # Unsigned, and signed with another key: the vehicle takes neither.
            vehicle_addr = swarm.vehicle(1).address
            for key in (None, secrets.token_bytes(32)):
                out = Outsider(key, sysid=250, compid=1)
                try:
                    before = swarm.state(1).signing_rejected
                    out.send(_arm(), vehicle_addr)
                    acks = [
                        m
                        for m in out.heard(1.0)
                        if m.get_type() == "COMMAND_ACK" and m.target_system == 250
                    ]
                    assert acks == [] and not swarm.state(1).armed
                    assert swarm.state(1).signing_rejected > before
                finally:
                    out.close()

            # And the bridge takes neither from another process with the vehicle's ids.
            bridge = ("127.0.0.1", parse_url(url).port)
            for key, reason in ((None, "unsigned"), (secrets.token_bytes(32), "bad_signature")):
                out = Outsider(key, sysid=1, compid=1)
                try:
                    before = getattr(vehicle.drops, reason)
                    for seq in range(5):
                        out.send(mavlink.MAVLink_mission_item_reached_message(seq), bridge)
                    assert _wait(lambda r=reason, b=before: getattr(vehicle.drops, r) >= b + 5)
                finally:
                    out.close()
            assert vehicle.telemetry.items_reached == ()
            assert vehicle.drops.unsigned >= 5 and vehicle.drops.bad_signature >= 5

            # All zeros switch it off again (sent signed, as the vehicle now demands).
            vehicle.send(disable_signing_message(1, 1))
            assert swarm.wait_until(lambda s: not s.state(1).signing, timeout=3)


def test_a_vehicle_keyed_before_is_sent_no_key_and_ignores_an_unsigned_bridge(tmp_path):
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST, signing_key=KEY) as swarm:
        url = swarm.endpoints[0][1]
        with Connection([url], signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            start_signing([vehicle], KEY)
            vehicle.set_mode("GUIDED")
            assert swarm.vehicle(1)._v.signing.setups == 0  # it signed already
        with Connection([url]) as plain:
            vehicle = plain.wait_vehicle(1, timeout=10)  # its signed messages are readable
            with pytest.raises(TimeoutError):
                vehicle.set_mode("LOITER", retries=1, timeout=0.3)
            assert swarm.state(1).mode == "GUIDED" and swarm.state(1).signing_rejected > 0


def test_px4_vehicles_are_refused_a_key():
    with pytest.raises(ValueError, match="px4 stub has no MAVLink signing"):
        Swarm(1, autopilot="px4", signing_key=KEY)
    with Swarm(1, autopilot="px4", speedup=50, config=FAST) as swarm:
        with Connection([swarm.endpoints[0][1]], signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            with pytest.raises(SigningError, match="vehicle 1 is PX4"):
                start_signing([vehicle], KEY)
    with pytest.raises(ValueError, match="needs --autopilot ardupilot"):
        run_demo(DemoOptions(vehicles=1, tasks=1, signing_key=KEY))


def test_a_signed_demo_delivers_everything_with_nothing_dropped():
    r = run_demo(
        DemoOptions(
            vehicles=2, tasks=4, seed=2, speedup=1000, autopilot="ardupilot", signing_key=KEY,
            timeout_s=60,
        )
    )  # fmt: skip
    assert r.result.tasks_done == 4 and r.live["ended"] == "complete"
    assert r.live["dropped"]["bad_signature"] == 0 and r.live["dropped"]["address"] == 0


def test_a_vehicle_signing_with_another_key_is_not_found_and_the_error_says_why():
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST, signing_key=KEY) as swarm:
        other = secrets.token_bytes(32)
        with Connection([swarm.endpoints[0][1]], signing_key=other) as conn:
            with pytest.raises(TimeoutError, match=r"another key came from system id\(s\) 1"):
                conn.wait_vehicles(1, timeout=1.5)


def test_mrta_upload_and_download_signed(tmp_path, capsys):
    key_file = _key_file(tmp_path)
    plan = tmp_path / "m.waypoints"
    lat, lon = DEFAULT_HOME
    plan.write_text(
        "QGC WPL 110\n"
        f"0\t1\t0\t16\t0\t0\t0\t0\t{lat}\t{lon}\t0\t1\n"
        f"1\t0\t3\t16\t0\t0\t0\t0\t{lat + 0.001}\t{lon}\t20\t1\n"
    )
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST) as swarm:
        url = swarm.endpoints[0][1]
        key = ["--signing-key", str(key_file)]
        assert main(["upload", "--connect", url, "--plan", str(plan), "--json", *key]) == 0
        assert json.loads(capsys.readouterr().out)["verified"]
        assert swarm.state(1).signing and len(swarm.state(1).mission) == 2
        out = tmp_path / "back.waypoints"
        assert main(["download", "--connect", url, "--out", str(out), *key]) == 0
        assert out.read_text().count("\n") == 3


def test_python_m_sim_stub_with_a_key_signs_from_boot(tmp_path):
    key_file = _key_file(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_stub", "--autopilot", "ardupilot", "--base-port", "0",
         "--json", "--duration", "8", "--signing-key", str(key_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        url = json.loads(proc.stdout.readline())["vehicles"][0]["pymavlink"]
        with Connection([url], signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            assert _wait(lambda: vehicle.filter.signs, 3)
            vehicle.set_mode("GUIDED")  # signed, answered
    finally:
        proc.kill()
        proc.wait()
    r = subprocess.run(
        [sys.executable, "-m", "sim_stub", "--base-port", "0", "--duration", "0",
         "--signing-key", str(key_file)],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "px4 stub has no MAVLink signing" in lines[0]


def test_unsigned_heartbeats_with_a_signing_vehicles_id_are_no_second_vehicle():
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST, signing_key=KEY) as swarm:
        url = swarm.endpoints[0][1]
        with Connection([url], signing_key=KEY) as conn:
            vehicle = conn.wait_vehicle(1, timeout=10)
            start_signing([vehicle], KEY)
            out = Outsider(None, sysid=1, compid=1)
            try:
                beat = mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
                )
                for _ in range(15):
                    out.send(beat, ("127.0.0.1", parse_url(url).port))
                    time.sleep(0.1)
            finally:
                out.close()
            conn.check_system_ids(settle_s=0.5)  # raises DuplicateSystemIdError if taken
            assert vehicle.drops.unsigned >= 15 or vehicle.drops.address >= 15
            assert not vehicle.lost


def test_a_vehicle_whose_clock_is_far_behind_is_named_as_such():
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST, signing_key=KEY) as swarm:
        # As after a reboot without GPS time: its timestamps start from one stored long
        # ago. Hearing nothing from the bridge, it does not catch up with its timestamps.
        swarm.vehicle(1).set_link(loss_in=1.0)
        swarm.vehicle(1)._v.mav.signing.timestamp -= 10 * 60 * 100_000
        with Connection([swarm.endpoints[0][1]], signing_key=KEY) as conn:
            with pytest.raises(TimeoutError, match="timestamps over a minute old"):
                conn.wait_vehicles(1, timeout=1.5)


def test_a_resumed_run_checks_incoming_signatures_too(tmp_path, capsys):
    # `run --resume` opened its link without the key: a vehicle (or a spoofer)
    # signing with another key, or not at all, was heard as if it were the fleet's.
    from uav_bridge.journal import Journal

    path = tmp_path / "run.journal"
    with Journal(path) as j:
        j.record("run_started", mission_min=0.0, speedup=50.0, depot=list(DEFAULT_HOME),
                 depot_km=[0.0, 0.0], horizon_min=60.0, method="dec", lead_min=0.0,
                 fleet={"speed_km_min": 0.67, "range_km": 30.0, "capacity": 2},
                 vehicles=[1], params={"epsilon": 0.0, "alpha": 200.0})  # fmt: skip
    with Swarm(1, autopilot="ardupilot", speedup=50, config=FAST, signing_key=KEY) as swarm:
        other = _key_file(tmp_path, secrets.token_bytes(32), "other.key")
        argv = ["run", "--connect", swarm.endpoints[0][1], "--resume", str(path)]
        code = main([*argv, "--signing-key", str(other), "--wait", "1.5"])
    assert code == 2
    assert "another key came from system id(s) 1" in capsys.readouterr().err
