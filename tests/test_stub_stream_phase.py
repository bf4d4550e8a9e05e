"""The stub's streams keep their rates, each vehicle in a phase of its own: a swarm
booted in one tick does not send every vehicle's telemetry in the same instant."""

from __future__ import annotations

import itertools
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_stub import Swarm
from sim_stub.streams import DEFAULT_RATES_HZ, HEARTBEAT, Streams
from uav_bridge.connection import Connection


def _sent(streams: Streams, msg_id: int, seconds: float = 2.6) -> list[float]:
    """When `msg_id` goes out, ticked at 20 Hz from boot."""
    out = []
    for k in range(round(seconds / 0.05) + 1):
        if msg_id in streams.due(k * 0.05):
            out.append(round(k * 0.05, 2))
    return out


def test_streams_keep_their_rate_in_their_own_phase():
    battery = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
    assert set(Streams(True, phase=0.5).due(0.0)) == {HEARTBEAT, *DEFAULT_RATES_HZ}
    # At boot (HEARTBEAT at the next tick too), half a period later, then every period.
    assert _sent(Streams(True, phase=0.5), HEARTBEAT) == [0.0, 0.05, 0.55, 1.55, 2.55]
    assert _sent(Streams(True, phase=0.5), battery) == [0.0, 0.5, 1.5, 2.5]
    # Phase 0: one whole period after the first.
    assert _sent(Streams(True), HEARTBEAT) == [0.0, 0.05, 1.05, 2.05]
    assert _sent(Streams(True), battery) == [0.0, 1.0, 2.0]
    with pytest.raises(ValueError, match="phase must be in"):
        Streams(True, phase=1.0)


def test_a_swarm_booted_together_does_not_send_its_heartbeats_in_one_instant():
    with Swarm(n=10) as swarm, Connection([url for _, url in swarm.endpoints]) as conn:
        vehicles = conn.wait_vehicles(10, timeout=10.0)
        time.sleep(1.2)  # past every vehicle's first HEARTBEATs, sent at boot
        arrivals: dict[int, float] = {}
        t_end = time.monotonic() + 1.1  # then each one's next, as it reaches the bridge
        while time.monotonic() < t_end:
            for v in vehicles:
                arrivals[v.sysid] = v.telemetry.last_heartbeat
            time.sleep(0.002)
    # Where in the second each vehicle's HEARTBEAT comes: spread, not in one tick (50 ms).
    phases = sorted(at % 1.0 for at in arrivals.values())
    gaps = [b - a for a, b in itertools.pairwise(phases)] + [1 + phases[0] - phases[-1]]
    assert len(phases) == 10
    assert max(gaps) < 0.5, f"heartbeats bunched: phases {phases}"
