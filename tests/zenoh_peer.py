"""A peer in its own process for the Zenoh bus tests.

``python -m tests.zenoh_peer PORT AGENT TASK``.

It connects to ``tcp/127.0.0.1:PORT`` as agent AGENT, waits to hear agent 1,
claims TASK, prints ``claimed <stamp>`` and then beats until killed.
"""

from __future__ import annotations

import sys
import time

from uav_bridge.peers import ACTIVE, PeerState
from uav_bridge.zenoh_bus import ZenohBus


def main() -> None:
    port, agent, task = (int(a) for a in sys.argv[1:4])
    bus = ZenohBus(connect=[f"tcp/127.0.0.1:{port}"], agent=agent, swarm="test")
    end = time.monotonic() + 10
    while 1 not in bus.alive() and time.monotonic() < end:
        time.sleep(0.01)
    seq = 1
    stamp = bus.publish(PeerState(agent, seq, ACTIVE, 0.0, 0.0, 30.0, 50.0, 3, claim=task))
    print(f"claimed {stamp}", flush=True)
    while True:
        seq += 1
        bus.publish(PeerState(agent, seq, ACTIVE, 0.0, 0.0, 30.0, 50.0, 3, task, stamp))
        time.sleep(0.1)


if __name__ == "__main__":
    main()
