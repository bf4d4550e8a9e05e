"""A restarted ``mrta agent`` takes over its vehicle's flight (real processes, stubs, loopback).

The agent of the vehicle flying to the far task is killed (-9) in the air and
started again; the stub vehicle, which flew on meanwhile, is the independent
witness (its mode and its kit releases). A release still ahead stays with the
vehicle (the flight adopted, never RTL, the claim the same as before the
kill); a release made while no agent listened is booked once, from
``MISSION_CURRENT``, and no peer claims the task.
"""

from __future__ import annotations

import signal
import threading
import time

from mission.geodesy import LocalFrame
from sim_stub import Swarm
from tests.sitl_observer import metres
from tests.test_zenoh_agents import (
    DEPOT,
    FAST,
    Ground,
    _csv,
    _delivered,
    _summary,
    free_port,
    until,
)
from uav_bridge.peers import ACTIVE, PeerState, decode

SPEED = 60  # the far task is ~10 wall seconds away: time to kill and restart on the way
TASK1 = tuple(float(v) for v in LocalFrame(*DEPOT).to_wgs84(5.0, 0.0))


class Witness:
    """Every (agent, task, stamp) claimed on the bus, and the modes each stub vehicle flew."""

    def __init__(self, ground: Ground, swarm: Swarm) -> None:
        self.keys: set[tuple[int, int, int]] = set()
        self.modes: dict[int, list[str]] = {}
        self.release_index: dict[int, int] = {}  # how many modes were flown before a kit fell
        ground.bus.subscribe(self._claims)
        self._stop = threading.Event()
        threading.Thread(target=self._poll, args=(swarm,), daemon=True).start()

    def _claims(self, data: bytes) -> None:
        s = decode(data)
        if isinstance(s, PeerState) and s.status == ACTIVE:
            self.keys |= {(s.agent, t, k[0]) for t, k in s.claims().items()}

    def _poll(self, swarm: Swarm) -> None:
        while not self._stop.wait(0.02):
            for s in swarm.states():
                modes = self.modes.setdefault(s.sysid, [])
                if not modes or modes[-1] != s.mode:
                    modes.append(s.mode)
                if s.releases:
                    self.release_index.setdefault(s.sysid, len(modes))

    def stop(self) -> None:
        self._stop.set()


def _steady(look, hold_s: float, timeout_s: float):
    """What `look()` returns once it has returned the same, not None, for `hold_s`."""
    end = time.monotonic() + timeout_s
    seen, since = None, time.monotonic()
    while time.monotonic() < end:
        now = look()
        if now is None or now != seen:
            seen, since = now, time.monotonic()
        elif time.monotonic() - since >= hold_s:
            return seen
        time.sleep(0.02)
    return None


def _events(doc: dict) -> str:
    return "\n".join(e for v in doc["live"]["vehicles"] for e in v["events"])


def test_restarted_agents_fly_on_with_their_vehicles_and_book_what_they_did_once(tmp_path):
    # Tasks 1 and 2 are far (5 and 3 km), 3 near. The agent flying to 1 is killed on the
    # way and restarted at once (its release still ahead); the one flying to 2 is
    # restarted only after its vehicle has released there.
    tasks = _csv(tmp_path / "t.csv", [(1, 5.0, 0.0, 80), (2, -3.0, 0.5, 80), (3, 0.8, 0.3, 80)])
    ground = Ground("restart", SPEED, 3)
    extra = ["--silent-margin", "30"]  # the claims hold through the restarts
    with Swarm(3, speedup=SPEED, home=DEPOT, config=FAST) as swarm, ground.bus:
        witness = Witness(ground, swarm)
        urls = dict(swarm.endpoints)
        ports = {a: f"tcp/127.0.0.1:{free_port()}" for a in urls}

        def agent(a, listen, peers):
            return ground.agent(
                urls[a], tasks, listen=listen, peers=peers, speedup=SPEED, extra=extra
            )

        procs = {a: agent(a, ports[a], [ports[b] for b in urls if b < a]) for a in urls}
        try:

            def holders() -> dict[int, int]:  # task -> agent, as the ground hears now
                return {t: a for a in urls if (t := ground.claim_of(a)) is not None}

            # Settled: the far tasks' holders in the air (a start-up race yields in a beat).
            state = {a: (lambda a=a: swarm.states()[a - 1]) for a in urls}

            def settled() -> dict[int, int] | None:
                h = holders()
                if not {1, 2} <= set(h):
                    return None
                flying = [state[h[t]]() for t in (1, 2)]
                ok = all(s.alt_m > 5.0 and s.mode == "AUTO.MISSION" for s in flying)
                return h if ok else None

            # A start-up race ends in a take-over in flight (the vehicle paused in
            # AUTO.LOITER while its new mission goes up): the kill comes once both
            # far vehicles have flown their missions with the same holders a while.
            # (60 s: three agent processes start on a loaded CI machine; the vehicles wait)
            holder = _steady(settled, 0.5, 60)
            assert holder is not None, holders()
            ahead, past = holder[1], holder[2]
            (other,) = set(urls) - {ahead, past}
            before = {k for k in witness.keys if k[1] in (1, 2)}  # start-up races too
            for a in (ahead, past):
                procs[a].send_signal(signal.SIGKILL)
                procs[a].wait()
            assert not state[ahead]().releases
            # Zenoh peers do not forward: a restarted agent listens where it did and
            # connects to every other, so the mesh is whole again once both are back.
            procs[ahead] = agent(ahead, ports[ahead], [ports[b] for b in urls if b != ahead])
            assert until(lambda: state[past]().releases, 30), state[past]()
            time.sleep(0.3)
            procs[past] = agent(past, ports[past], [ports[b] for b in urls if b != past])
            docs = {a: _summary(p) for a, p in procs.items()}
        finally:
            witness.stop()
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.communicate()
        kits = {s.sysid: list(s.releases) for s in swarm.states()}
    # The vehicle flying on was never sent home: its one kit dropped at task 1, and
    # the agent restarted on the way booked it.
    assert "AUTO.RTL" not in witness.modes[ahead][: witness.release_index[ahead]]
    (kit,) = kits[ahead]
    assert metres(kit.lat, kit.lon, *TASK1) <= 25.0
    assert _delivered(docs[ahead]) == [1]
    # The release made while no agent listened: one kit, booked once, by its vehicle's agent.
    assert len(kits[past]) == 1 and _delivered(docs[past]) == [2]
    assert docs[past]["live"]["confirmed"]["after_silence"] == 1
    assert _delivered(docs[other]) == [3]
    assert sorted(t for d in docs.values() for t in _delivered(d)) == [1, 2, 3]
    # No claim on 1 or 2 since the kill: 1 is claimed with the same key as before.
    assert {k for k in witness.keys if k[1] in (1, 2)} == before, (witness.keys, before)
    assert all(d["live"]["duplicates"] == [] for d in docs.values())
    assert "flight adopted from its vehicle" in _events(docs[ahead]), _events(docs[ahead])
    assert "task 2 released while no agent listened" in _events(docs[past]), _events(docs[past])


def test_an_agent_restarted_after_its_arducopter_landed_books_the_kit_and_flies_no_more(tmp_path):
    # ArduCopter resets its mission at the disarm after the landing: MISSION_CURRENT
    # says item 1 again (uav_bridge.mission_end). Read as progress, the release
    # looked ahead, the task open again, and the restarted agent flew it a second time.
    speed = 40  # 1.2 km: about 3 wall seconds there, time to kill it on the way
    tasks = _csv(tmp_path / "t.csv", [(1, 1.2, 0.0, 80)])
    ground = Ground("landed", speed, 1)
    extra = ["--silent-margin", "30"]
    with Swarm(1, autopilot="ardupilot", speedup=speed, home=DEPOT, config=FAST) as swarm:
        with ground.bus:
            url = swarm.endpoints[0][1]
            port = f"tcp/127.0.0.1:{free_port()}"
            proc = ground.agent(url, tasks, listen=port, peers=[], speedup=speed, extra=extra)
            try:
                state = lambda: swarm.states()[0]  # noqa: E731
                assert until(lambda: state().alt_m > 5.0 and state().mode == "AUTO", 60), state()
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                assert not state().releases
                # flown on alone: released, landed, disarmed (its index back at item 1)
                assert until(lambda: state().releases and not state().armed, 60), state()
                assert state().current_seq == 1 and state().mode == "AUTO", state()
                proc = ground.agent(url, tasks, listen=port, peers=[], speedup=speed, extra=extra)
                doc = _summary(proc)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
        kits = list(swarm.states()[0].releases)
    assert len(kits) == 1, kits
    assert metres(kits[0].lat, kits[0].lon, *LocalFrame(*DEPOT).to_wgs84(1.2, 0.0)) <= 25.0
    events = _events(doc)
    assert "rejoins: its vehicle landed at the end of its mission (MISSION_CURRENT 1)" in events
    assert "task 1 released while no agent listened" in events, events
    assert _delivered(doc) == [1] and doc["live"]["ended"] == "complete", events
