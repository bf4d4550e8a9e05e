"""Mission transfers over a lossy link: the spec's retry budget spent in time.

At 30 % loss each way (seeded, so the run is repeatable) every upload with the
default retries and timeouts must succeed and read back as sent, on both wire
flavours of the stub, and a clear must too. Real UDP sockets on loopback; two
vehicles at once, each from its own thread, as the live loop uploads.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import pytest
from pymavlink import mavutil

from sim_stub import DEFAULT_HOME, Swarm
from uav_bridge.connection import Connection
from uav_bridge.mission_items import build_mission, same_mission

VEHICLES = 2
UPLOADS = 5  # per vehicle: 10 per flavour, 20 in all


def _targets(n: int, k: int):
    lat, lon = DEFAULT_HOME
    return [(lat + 0.0004 * (j + k), lon + 0.0003 * ((j + k) % 3)) for j in range(1, n + 1)]


def _uploads(vehicle, swarm, autopilot: str, out: dict) -> None:
    try:
        resends = 0
        for k in range(UPLOADS):
            targets = _targets(1 + k % 3, k + vehicle.sysid)
            mission = build_mission(targets, autopilot=autopilot, depot=DEFAULT_HOME)
            report = vehicle.upload_mission(mission)  # the defaults, verified by a read-back
            assert report.verified
            assert len(swarm.state(vehicle.sysid).mission) == len(mission.items)
            resends += report.resends
        got = vehicle.download_mission()
        assert same_mission(mission.items, got, autopilot=autopilot) is None
        vehicle.clear_mission()
        out[vehicle.sysid] = resends
    except BaseException as exc:  # re-raised on the test's thread
        out[vehicle.sysid] = exc


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_every_upload_succeeds_and_verifies_at_30_percent_loss_each_way(autopilot):
    with (
        Swarm(n=VEHICLES, autopilot=autopilot, speedup=20, loss=0.3, seed=13) as swarm,
        Connection([url for _, url in swarm.endpoints], stream_rates={}) as conn,
    ):
        vehicles = conn.wait_vehicles(VEHICLES, timeout=20)
        out: dict = {}
        threads = [
            threading.Thread(target=_uploads, args=(v, swarm, autopilot, out)) for v in vehicles
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for sysid, result in out.items():
            if isinstance(result, BaseException):
                raise result
            stats = swarm.vehicle(sysid).link_stats()
            # The loss was real, in both directions, and re-sends made up for it.
            assert stats["lost_in"] > 0 and stats["lost_out"] > 0 and result > UPLOADS
            home = 1 if autopilot == "ardupilot" else 0
            assert len(swarm.state(sysid).mission) == home  # cleared
        assert len(out) == VEHICLES


def test_mission_start_whose_ack_is_lost_is_not_sent_again_once_the_mission_runs():
    # A MISSION_START re-sent after a lost ACK would send a vehicle that has
    # flown on back to the first item (a kit released twice). Every COMMAND_ACK
    # is lost here once the vehicle is armed: the start is seen to work from
    # MISSION_CURRENT and the mode instead, without the 10 re-sends and the
    # timeout error there would be otherwise.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    with (
        Swarm(n=1, autopilot="px4", speedup=20, seed=2) as swarm,
        Connection([url for _, url in swarm.endpoints]) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        mission = build_mission(_targets(2, 0), autopilot="px4", depot=DEFAULT_HOME)
        vehicle.upload_mission(mission)
        vehicle.arm(timeout=20)
        swarm.set_link(drop_out=frozenset({mavlink.MAVLINK_MSG_ID_COMMAND_ACK}))
        t0 = time.monotonic()
        vehicle.start_mission(first=0, arm=False)
        assert time.monotonic() - t0 < 5.0  # one or two copies, not 11 and a timeout
        assert swarm.wait_until(lambda s: s.states()[0].mode == "AUTO.MISSION", timeout=5)


@contextlib.contextmanager
def _px4_in_flight():
    """One PX4 stub (speedup 20) in the air on a mission to `other`, with a `victim`
    near home to divert to: (swarm, vehicle, victim, other)."""
    lat, lon = DEFAULT_HOME
    victim, other = (lat + 0.0003, lon), (lat + 0.0009, lon + 0.0006)
    with (
        Swarm(n=1, autopilot="px4", speedup=20, seed=3) as swarm,
        Connection([url for _, url in swarm.endpoints], lost_timeout=60) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        vehicle.upload_mission(build_mission([other], autopilot="px4", depot=DEFAULT_HOME))
        vehicle.start_mission(arm_timeout=20)
        assert swarm.wait_until(lambda s: s.states()[0].alt_m > 5, timeout=20)
        yield swarm, vehicle, victim, other


def test_mission_start_is_not_sent_again_once_the_vehicle_is_past_its_first_item():
    # The heartbeat that would show the mission mode can be lost as well as the
    # ACK. A vehicle diverted next to its first item (a victim) is past it within
    # a second; a second MISSION_START sends it back there and a second kit drops
    # over the same victim (seen in `mrta demo` at 20 % loss).
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    with _px4_in_flight() as (swarm, vehicle, victim, other):
        # Diverted onto the victim, as a take-over does, and held there.
        vehicle.reposition(*victim, None)
        assert swarm.wait_until(lambda s: s.states()[0].mode == "AUTO.LOITER", timeout=5)
        time.sleep(1.0)
        mission = build_mission(
            [victim, other], autopilot="px4", depot=DEFAULT_HOME, on_ground=False
        )
        vehicle.upload_mission(mission)
        drop = {mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_HEARTBEAT}
        swarm.set_link(drop_out=frozenset(drop))
        vehicle.start_mission(first=0, arm=False)
        assert vehicle.telemetry.mode != "MISSION"  # the bridge never saw the mode change
        release = mission.release_of(0)
        assert swarm.wait_until(
            lambda s: any(r.seq == release + 2 for r in s.states()[0].releases), timeout=20
        )
        kits = [r.seq for r in swarm.state(1).releases]
        assert kits.count(release) == 1, kits


def test_a_lost_mission_start_is_sent_again_to_a_vehicle_holding_at_its_first_item():
    # Seen in `mrta demo` at 10 % loss and speedup 500: a PX4 diverted at a lead
    # point (AUTO.LOITER over the victim), its last HEARTBEAT heard still saying
    # MISSION (the old mission's), the new mission's start lost. MISSION_CURRENT
    # at its first item and the stale mode were taken as "started": no start was
    # sent again, and it held there until its battery was empty.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    with _px4_in_flight() as (swarm, vehicle, victim, other):
        assert swarm.wait_until(lambda s: vehicle.telemetry.mode == "MISSION", timeout=5)
        # The divert's HEARTBEATs lost: the bridge's last word is still MISSION.
        swarm.set_link(drop_out=frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT}))
        vehicle.reposition(*victim, None)
        assert swarm.wait_until(lambda s: s.states()[0].mode == "AUTO.LOITER", timeout=5)
        mission = build_mission(
            [victim, other], autopilot="px4", depot=DEFAULT_HOME, on_ground=False
        )
        vehicle.upload_mission(mission)
        command, starts = vehicle.command, []

        def first_start_lost(cmd, *params, **kw):
            if cmd == mavlink.MAV_CMD_MISSION_START:
                starts.append(time.monotonic())
                if len(starts) == 1:
                    time.sleep(1.0)  # the wait for its ACK; the vehicle never had it
                    swarm.set_link(drop_out=frozenset())
                    raise TimeoutError("vehicle 1: no COMMAND_ACK for MAV_CMD_MISSION_START")
            return command(cmd, *params, **kw)

        vehicle.command = first_start_lost
        assert vehicle.telemetry.mode == "MISSION" and swarm.state(1).mode == "AUTO.LOITER"
        vehicle.start_mission(first=0, arm=False)
        assert len(starts) == 2
        release = mission.release_of(0)
        assert swarm.wait_until(
            lambda s: any(r.seq == release for r in s.states()[0].releases), timeout=20
        ), swarm.state(1).mode
        kits = [r.seq for r in swarm.state(1).releases]
        assert kits.count(release) == 1, kits


@contextlib.contextmanager
def _px4_with_a_mission(north_deg: float):
    """One PX4 stub (speedup 50) with a mission to a victim `north_deg` north of home
    uploaded: (swarm, vehicle, mission)."""
    lat, lon = DEFAULT_HOME
    with (
        Swarm(n=1, autopilot="px4", speedup=50, seed=3) as swarm,
        Connection([url for _, url in swarm.endpoints], lost_timeout=60) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        mission = build_mission([(lat + north_deg, lon)], autopilot="px4", depot=DEFAULT_HOME)
        vehicle.upload_mission(mission)
        yield swarm, vehicle, mission


def test_mission_start_is_not_sent_again_to_a_vehicle_flying_it_when_its_reports_were_lost():
    # Seen in `mrta demo` at 20 % loss and speedup 200: a PX4 armed in AUTO.MISSION
    # flies its mission at once; the start's ACK was lost, and so was every
    # MISSION_CURRENT of the second waited; the re-sent start sent the vehicle,
    # past its release by then, back to item 0: a second kit over the victim.
    # Here each start's ACK is "lost" (it comes, and the bridge is told it timed
    # out) and so is every MISSION_CURRENT meanwhile: the bridge must ask where
    # the vehicle is before it sends the start again.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    with _px4_with_a_mission(north_deg=0.0003) as (swarm, vehicle, mission):
        command = vehicle.command
        starts = []

        def ack_lost(cmd, *params, **kw):
            if cmd != mavlink.MAV_CMD_MISSION_START:
                return command(cmd, *params, **kw)
            swarm.set_link(drop_out=frozenset({mavlink.MAVLINK_MSG_ID_MISSION_CURRENT}))
            command(cmd, *params, **kw)
            starts.append(time.monotonic())
            time.sleep(1.0)  # the wait for an ACK that never came: 50 s of flight
            swarm.set_link(drop_out=frozenset())
            raise TimeoutError("vehicle 1: no COMMAND_ACK for MAV_CMD_MISSION_START")

        vehicle.command = ack_lost
        try:
            vehicle.start_mission(first=0, arm=True, arm_timeout=20)
        except TimeoutError:
            pass  # every ACK "lost": what matters is what the vehicle did
        release = mission.release_of(0)
        assert swarm.wait_until(lambda s: s.states()[0].landed, timeout=20)
        kits = [r.seq for r in swarm.state(1).releases]
        assert kits.count(release) == 1, kits
        assert len(starts) == 1  # asked, found flying, not sent again


def test_a_px4_left_in_mission_mode_starts_only_with_mission_start_whenever_it_comes():
    # Seen in `mrta demo` at 20 % loss and speedup 200: armed in AUTO.MISSION (the
    # mode a finished mission leaves it in), a PX4 flies at once; the
    # MISSION_START that followed came a second later and sent it back to item 0,
    # past its release by then: the same kit twice. PX4 arms for MISSION_START
    # itself, so the start, however late, is what starts the mission.
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    # 150 m: served about 25 mission s after take-off
    with _px4_with_a_mission(north_deg=0.00135) as (swarm, vehicle, mission):
        vehicle.set_mode("MISSION")
        assert swarm.wait_until(lambda s: s.states()[0].mode == "AUTO.MISSION", timeout=5)
        command = vehicle.command

        def late_start(cmd, *params, **kw):
            if cmd == mavlink.MAV_CMD_MISSION_START:
                time.sleep(0.7)  # 35 mission s: served, on its way home
            return command(cmd, *params, **kw)

        vehicle.command = late_start
        vehicle.start_mission(first=0, arm=True, arm_timeout=20)
        release, last = mission.release_of(0), len(mission.items) - 1
        assert swarm.wait_until(lambda s: last in s.states()[0].reached, timeout=20)
        time.sleep(0.5)  # and a replay, if the late start sent it round again
        kits = [r.seq for r in swarm.state(1).releases]
        assert kits.count(release) == 1, kits


def test_a_start_gives_up_once_the_vehicle_is_lost():
    # A link lost right after the upload: the start's eleven copies and asks took
    # 22 s, in which the agent did not see its vehicle lost (a resumed-run test
    # found the run complete before its vehicle_lost).
    lat, lon = DEFAULT_HOME
    with (
        Swarm(n=1, autopilot="px4", speedup=20, seed=3) as swarm,
        Connection([url for _, url in swarm.endpoints], lost_timeout=1.5) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        vehicle.upload_mission(
            build_mission([(lat + 0.0009, lon)], autopilot="px4", depot=DEFAULT_HOME)
        )
        swarm.vehicle(1).go_silent()
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="no HEARTBEAT since: the link is lost"):
            vehicle.start_mission(arm_timeout=20)
        assert time.monotonic() - t0 < 1.5 + 2.5  # lost, then at most one copy and one ask
        assert not swarm.state(1).armed


@pytest.mark.parametrize("exchange", ["upload", "command"])
def test_an_exchange_gives_up_once_the_vehicle_is_lost(exchange):
    # A vehicle silent before it answers: an upload's MISSION_COUNT has a re-send
    # budget of 16.5 s (11 x 1.5 s), a command's 11 s, in which the agent did not see
    # its vehicle lost (a demo test at speedup 500 saw the loss 74 mission minutes
    # late and skipped the hold of its task).
    from uav_bridge.mission_protocol import MissionTimeoutError

    lat, lon = DEFAULT_HOME
    mission = build_mission([(lat + 0.0009, lon)], autopilot="px4", depot=DEFAULT_HOME)
    with (
        Swarm(n=1, autopilot="px4", speedup=20, seed=3) as swarm,
        Connection([url for _, url in swarm.endpoints], lost_timeout=1.5) as conn,
    ):
        vehicle = conn.wait_vehicle(1, timeout=20)
        swarm.vehicle(1).go_silent()
        t0 = time.monotonic()
        if exchange == "upload":
            with pytest.raises(MissionTimeoutError, match=r"given up .*: the link is lost"):
                vehicle.upload_mission(mission)
        else:
            lost = r"ARM_DISARM after \d retries: the link is lost"
            with pytest.raises(TimeoutError, match=lost):
                vehicle.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert time.monotonic() - t0 < 1.5 + 2.0  # lost, then at most one re-send
        assert not swarm.state(1).armed


class _Sieve:
    """A UDP relay between one stub vehicle and the bridge that drops each datagram
    from the vehicle holding a message for which `drop` is true. The stub sends to
    `port` (the bridge's ``udpin`` port, which the relay takes); the bridge listens
    on :attr:`url`. Counts the MISSION_STARTs that reach the vehicle."""

    def __init__(self, port: int, drop) -> None:
        self.drop, self.starts, self._stub = drop, 0, None
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back.bind(("127.0.0.1", port))
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", 0))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
            free.bind(("127.0.0.1", 0))
            self._bridge = free.getsockname()
        self.url = f"udpin:127.0.0.1:{self._bridge[1]}"
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._pipe, args=(self._back, True), daemon=True),
            threading.Thread(target=self._pipe, args=(self._front, False), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _pipe(self, sock: socket.socket, from_vehicle: bool) -> None:
        parser = mavutil.mavlink.MAVLink(None)
        parser.robust_parsing = True
        sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            msgs = parser.parse_buffer(data) or []
            with contextlib.suppress(OSError):
                if from_vehicle:
                    self._stub = addr
                    if not any(self.drop(m) for m in msgs):
                        self._front.sendto(data, self._bridge)
                elif self._stub is not None:
                    self.starts += sum(
                        m.get_type() == "COMMAND_LONG"
                        and m.command == mavutil.mavlink.MAV_CMD_MISSION_START
                        for m in msgs
                    )
                    self._back.sendto(data, self._stub)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self._back.close()
        self._front.close()


def test_a_start_whose_ack_is_lost_is_kept_while_the_vehicle_talks_without_heartbeats():
    # At 30 % loss each way HEARTBEATs (1 Hz) can all be lost for the lost timeout while
    # the position and status streams still come. A start whose ACK was lost was then
    # given up, "no HEARTBEAT since: the link is lost", though the vehicle flew it (as
    # an exchange's was before Vehicle._gone).
    mission_start = mavutil.mavlink.MAV_CMD_MISSION_START
    cut = {"heartbeats": False, "acks": 0}

    def drop(msg) -> bool:
        if msg.get_type() == "HEARTBEAT":
            return cut["heartbeats"]
        if msg.get_type() == "COMMAND_ACK" and msg.command == mission_start:
            cut["acks"] += 1
            return cut["acks"] == 1
        return False

    lat, lon = DEFAULT_HOME
    with Swarm(n=1, autopilot="px4", speedup=20, seed=3) as swarm:
        sieve = _Sieve(swarm.ports[1], drop)
        try:
            with Connection([sieve.url], lost_timeout=1.5) as conn:
                vehicle = conn.wait_vehicle(1, timeout=20)
                vehicle.upload_mission(
                    build_mission([(lat + 0.0009, lon)], autopilot="px4", depot=DEFAULT_HOME)
                )
                cut["heartbeats"] = True
                deadline = time.monotonic() + 5.0
                while not vehicle.lost and time.monotonic() < deadline:
                    time.sleep(0.1)
                assert vehicle.lost  # by its HEARTBEATs, while its streams still come
                vehicle.start_mission(arm_timeout=20)
                assert swarm.state(1).armed
                assert cut["acks"] == 1 and sieve.starts == 1  # the one ACK lost, no second start
        finally:
            sieve.close()
