"""Faults: loss per direction, latency, silence, corrupted frames, garbage input."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm
from tests.test_stub_client import HOME, Client

ACC = mavlink.MAV_RESULT_ACCEPTED


@pytest.fixture
def vehicle():
    with Swarm(2, home=HOME, speedup=100) as swarm:
        c = Client(swarm.endpoints[0][1])
        c.wait_heartbeat()
        yield swarm, c
        c.close()


def test_silence_stops_both_directions_and_resume_restores(vehicle):
    swarm, c = vehicle
    swarm.vehicle(1).go_silent()
    c.collect(0.3)  # what was in flight
    assert c.collect(1.5) == []
    c.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_GRIPPER, 0, 1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.3)
    assert swarm.state(1).payload == 5  # not heard
    assert swarm.state(1).silent
    swarm.vehicle(1).resume()
    assert c.wait_heartbeat(3) is not None
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 0) == ACC


def test_dropout_after_simulated_seconds():
    with Swarm(2, home=HOME, speedup=100, dropouts={2: 150.0}) as swarm:
        c = Client(swarm.endpoints[1][1], target=2)
        c.wait_heartbeat()
        assert not swarm.state(2).silent
        assert swarm.wait_until(lambda s: s.state(2).silent, 5)
        assert swarm.state(2).sim_time_s >= 150.0
        c.collect(0.3)
        assert c.collect(1.2) == []
        assert not swarm.state(1).silent
        c.close()


def test_a_dropped_vehicle_comes_back_at_its_return_second():
    with Swarm(1, home=HOME, speedup=100, dropouts={1: 100.0}, returns={1: 400.0}) as swarm:
        c = Client(swarm.endpoints[0][1], target=1)
        c.wait_heartbeat()
        assert swarm.wait_until(lambda s: s.state(1).silent, 5)
        assert swarm.wait_until(lambda s: not s.state(1).silent, 10)
        assert swarm.state(1).sim_time_s >= 400.0
        c.wait_heartbeat()  # talking again
        c.close()
    with pytest.raises(ValueError, match="return: vehicle 1 must come back after its dropout"):
        Swarm(1, home=HOME, dropouts={1: 100.0}, returns={1: 50.0})
    with pytest.raises(ValueError, match="return: vehicle 2 has no dropout"):
        Swarm(2, home=HOME, returns={2: 50.0})


@pytest.mark.parametrize("where", ["thread", "process"])
def test_a_silence_armed_later_counts_from_then(where):
    # `mrta demo --drop V:MIN:BACK` arms the silence when the mission clock starts,
    # seconds of wall time (many simulated minutes) after the stubs booted.
    from sim_stub.process import SwarmProcess

    swarm = (
        Swarm(2, home=HOME, speedup=200)
        if where == "thread"
        else SwarmProcess(2, home=HOME, speedup=200)
    )

    def state():
        return swarm.states()[0]

    with swarm:
        time.sleep(1.0)  # 200 simulated seconds
        armed = state().sim_time_s
        if where == "thread":
            swarm.vehicle(1).go_silent(100.0, back_after_s=300.0)
        else:
            swarm.go_silent(1, 100.0, back_after_s=300.0)
        assert armed >= 150.0 and not state().silent
        deadline = time.monotonic() + 10
        while not state().silent and time.monotonic() < deadline:
            time.sleep(0.02)
        assert state().silent and state().sim_time_s >= armed + 100.0
        while state().silent and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not state().silent and state().sim_time_s >= armed + 300.0
        assert not swarm.states()[1].silent
    with Swarm(1, home=HOME, speedup=100) as swarm:
        with pytest.raises(ValueError, match=r"back_after_s \(50\) must be after after_s \(100\)"):
            swarm.vehicle(1).go_silent(100.0, back_after_s=50.0)


def test_loss_per_direction(vehicle):
    swarm, c = vehicle
    swarm.vehicle(1).set_link(loss_out=1.0)
    c.collect(0.3)
    assert c.collect(1.2) == []
    swarm.vehicle(1).set_link(loss_out=0.0, loss_in=1.0)
    assert c.wait_heartbeat(3) is not None  # we hear it ...
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 0, timeout=0.3, tries=3) is None  # ... not it
    assert swarm.state(1).payload == 5
    stats = swarm.vehicle(1).link_stats()
    assert stats["lost_in"] >= 3 and stats["lost_out"] > 0


def test_latency_delays_each_direction(vehicle):
    swarm, c = vehicle
    swarm.vehicle(1).set_link(latency_ms=200)
    c.collect(0.5)
    t0 = time.monotonic()
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 1, timeout=3, tries=1) == ACC
    assert time.monotonic() - t0 >= 0.38


def test_corrupted_outgoing_frames_fail_the_crc_but_the_rest_get_through(vehicle):
    swarm, c = vehicle
    swarm.vehicle(1).set_link(garbage=0.3)
    c.collect(0.3)
    errors0 = c.mav.total_receive_errors
    msgs = c.collect(2.5)
    assert sum(m.get_type() == "GLOBAL_POSITION_INT" for m in msgs) >= 3
    assert c.mav.total_receive_errors > errors0
    assert swarm.vehicle(1).link_stats()["corrupted"] > 0


def test_garbage_input_never_crashes_the_vehicle(vehicle):
    swarm, c = vehicle
    # The client talks first: a PX4 vehicle answers only the first address it hears.
    c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert swarm.wait_until(lambda s: s.vehicle(1).locked_peer is not None, 2)
    rng = random.Random(3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    vehicle_addr = swarm.vehicle(1).address
    junk = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(300)]
    junk += [b"\xfd" + bytes(rng.randrange(256) for _ in range(40)) for _ in range(100)]
    junk += [b"\xfe\x09" + bytes(rng.randrange(256) for _ in range(20)) for _ in range(100)]
    good = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    frame = good.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(good)
    junk += [frame[:k] for k in range(len(frame))]  # every truncation
    junk += [frame[:-1] + bytes([frame[-1] ^ 0xFF])]  # bad CRC
    for data in junk:
        sock.sendto(data, vehicle_addr)
    # Well-formed messages with absurd values, for every command the vehicle knows.
    for cmd in (400, 22, 300, 20, 21, 176, 211, 224, 178, 179, 192, 511, 510, 512, 520, 31337):
        values = [rng.choice([math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0]) for _ in range(7)]
        c.mav.command_long_send(1, 1, cmd, 0, *values)
        c.mav.command_int_send(1, 1, 6, cmd, 0, 0, *values[:4], 2**31 - 1, -(2**31), math.nan)
    c.mav.mission_item_int_send(1, 1, 0, 6, 16, 0, 1, *[math.nan] * 4, 2**31 - 1, 0, math.nan)
    c.mav.mission_item_send(1, 1, 0, 3, 16, 0, 1, *[math.inf] * 4, math.nan, math.inf, 1e30)
    c.mav.mission_count_send(1, 1, 65535, 0)
    c.mav.mission_request_int_send(1, 1, 65535, 0)
    c.mav.mission_set_current_send(1, 1, 65535)
    c.mav.request_data_stream_send(1, 1, 255, 65535, 1)
    sock.close()
    time.sleep(0.3)
    assert swarm.errors == 0
    assert swarm.state(1).bad_frames > 0
    c.flush()
    assert c.command(mavlink.MAV_CMD_DO_GRIPPER, 1, 1) == ACC
    assert c.wait_heartbeat(3) is not None
