"""What one agent's message costs the swarm in one process: a publish on the in-process
bus, folded into every other agent's view before it returns (prints one JSON object).

--agents views subscribe to one ``InProcessBus``; each wakes its agent on news as
``Agent`` does (``Agent._nudge``: no ``Event.set()`` when the agent is still awake),
against the baseline in the same run, a plain ``Event.set()`` per view and message.
Every message is news to every view (a claim or a change of it), the worst case of
a live swarm: ``per_publish_ms`` for both, ``ratio`` = nudge / set (best of
--repeat, interleaved so that the machine's drift hits both alike).

    python benchmarks/fanout.py [--agents 100] [--messages 2000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

sys.path[0] = str(Path(__file__).resolve().parents[1])

from uav_bridge.agent import Agent  # noqa: E402
from uav_bridge.peers import ACTIVE, InProcessBus, PeerState, PeerView  # noqa: E402


def _swarm(agents: int, nudge: bool) -> InProcessBus:
    bus = InProcessBus()
    for a in range(agents):
        view = PeerView(a, peer_timeout_s=5.0)
        bus.subscribe(view.receive)
        agent = SimpleNamespace(_wake=threading.Event())
        wake = (lambda agent=agent: Agent._nudge(agent)) if nudge else agent._wake.set
        view.on_change(wake)
    return bus


def _publish_all(bus: InProcessBus, agents: int, messages: int) -> float:
    t0 = time.perf_counter()
    for k in range(messages):
        claim = (k * 7) % 1000 if k % 3 else None  # a new claim or a claim dropped: news
        bus.publish(
            PeerState(k % agents, k // agents + 1, ACTIVE, 1.0, 2.0, 3.0, 100.0, 4, claim, 0)
        )
    return (time.perf_counter() - t0) / messages


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    for name in ("agents", "messages", "repeat"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1")
    best = {"set": float("inf"), "nudge": float("inf")}
    for _ in range(args.repeat):
        for name in best:
            bus = _swarm(args.agents, nudge=name == "nudge")
            best[name] = min(best[name], _publish_all(bus, args.agents, args.messages))
    print(json.dumps({"agents": args.agents, "messages": args.messages,
                      "per_publish_ms": {k: round(v * 1e3, 4) for k, v in best.items()},
                      "ratio_nudge_over_set": round(best["nudge"] / best["set"], 3)}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
