"""The far side of ``benchmarks/live.py``'s claim-to-peer latency: an agent process that
answers every new claim of agent 1 with a claim of its own, at once.

    python benchmarks/peer_echo.py ENDPOINT SWARM
"""

from __future__ import annotations

import sys
import threading
from pathlib import Path

sys.path[0] = str(Path(__file__).resolve().parents[1])

from uav_bridge.peers import ACTIVE, PeerState, decode  # noqa: E402
from uav_bridge.zenoh_bus import ZenohBus  # noqa: E402


def main() -> None:
    endpoint, swarm = sys.argv[1:3]
    bus = ZenohBus(connect=[endpoint], agent=2, swarm=swarm)
    seen: set[int] = set()
    lock = threading.Lock()
    seq = [0]

    def receive(data: bytes) -> None:
        s = decode(data)
        if not isinstance(s, PeerState) or s.agent != 1 or s.claim is None:
            return
        with lock:
            if s.claim in seen:
                return
            seen.add(s.claim)
            seq[0] += 1
            bus.publish(PeerState(2, seq[0], ACTIVE, 0.0, 0.0, 0.0, 50.0, 3, claim=s.claim))

    bus.subscribe(receive)
    print("ready", flush=True)
    sys.stdin.read()  # until the benchmark closes our stdin
    bus.close()


if __name__ == "__main__":
    main()
