"""Agents as separate processes over Zenoh, on stub vehicles: parity, kill -9, restart, partition.

Every process talks on ``tcp/127.0.0.1:<free port>`` only. The test process
runs the stub vehicles (sim_stub, fast speedup) and a ground session that
only listens (its :class:`PeerView` is what the checks read); the agents are
``mrta agent`` processes, killed, restarted and cut off from each other here.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mission.geodesy import LocalFrame
from sim_stub import Swarm, VehicleConfig
from tests.sitl_observer import metres
from uav_bridge import live_process
from uav_bridge.cli import main
from uav_bridge.peers import ACTIVE, LOST, PeerView, TaskNotice

zenoh_bus = pytest.importorskip("uav_bridge.zenoh_bus")

ROOT = Path(__file__).resolve().parents[1]
DEPOT = (47.3977, 8.5456)
FAST = VehicleConfig(turnaround_s=0.0, position_delay_s=0.5)


def free_port() -> int:
    # as `mrta run --agents process` picks its agents' ports: below the ephemeral range
    return live_process._free_port()


def until(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _csv(path, rows) -> Path:
    frame = LocalFrame(*DEPOT)
    lines = ["id,lat,lon,deadline_min,release_min"]
    for tid, x, y, deadline, *release in rows:
        lat, lon = frame.to_wgs84(x, y)
        lines.append(
            f"{tid},{float(lat):.7f},{float(lon):.7f},{deadline},{release[0] if release else 0}"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


class Ground:
    """The test's listening session: agents connect to it; it never publishes."""

    def __init__(self, swarm: str, speedup: float, agents: int, *, answer: bool = True) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.bus = zenoh_bus.ZenohBus(listen=[self.endpoint], swarm=swarm, answer_catch_up=answer)
        self.speedup = speedup
        self.bus.speedup = speedup
        # The mission clock starts once every agent is up, as `mrta run --agents
        # process` does (a loaded machine may take seconds to start a process).
        threading.Thread(target=self._start_when, args=(agents,), daemon=True).start()
        self.answer = answer  # if not, it cannot tell the start: the agents are given it
        self.view = PeerView(0, peer_timeout_s=1e9)
        self.bus.subscribe(self.view.receive)
        self.bus.on_peer_lost(lambda a: self.view.lose(a, 5.0))
        # every claim's start, again after a yield: (mission min, agent, task)
        self.claim_starts: list[tuple[float, int, int]] = []
        self._claiming: dict[int, set[int]] = {}
        self.bus.subscribe(self._log_claims)
        self.swarm = swarm

    def _start_when(self, agents: int) -> None:
        until(lambda: len(self.bus.alive()) >= agents, 60)
        self.bus.mission_start = time.time()

    def now_min(self) -> float:
        start = self.bus.mission_start
        return 0.0 if start is None else (time.time() - start) * self.speedup / 60.0

    def _log_claims(self, data: bytes) -> None:
        from uav_bridge.peers import PeerState, decode

        s = decode(data)
        if isinstance(s, PeerState) and s.status == ACTIVE:
            now, before = self.now_min(), self._claiming.get(s.agent, set())
            for task in s.claims():
                if task not in before:
                    self.claim_starts.append((now, s.agent, task))
            self._claiming[s.agent] = set(s.claims())

    @property
    def claims(self) -> list[tuple[float, int, int]]:
        """(mission min, agent, task) of each agent's first claim on each task."""
        seen: set[tuple[int, int]] = set()
        first = []
        for m, a, t in list(self.claim_starts):
            if (a, t) not in seen:
                seen.add((a, t))
                first.append((m, a, t))
        return first

    def claim_of(self, agent: int):
        s = self.view.states.get(agent)
        return None if s is None else s.claim

    def agent(self, url, tasks, *, listen, peers, speedup, extra=()) -> subprocess.Popen:
        argv = [sys.executable, "-m", "uav_bridge.cli", "agent", "--connect", url]
        argv += [] if tasks is None else ["--tasks", str(tasks)]
        argv += ["--depot", f"{DEPOT[0]},{DEPOT[1]}", "--speedup", str(speedup)]
        argv += [*extra] if "--horizon" in extra else ["--horizon", "90", *extra]
        argv += ["--json", "--quiet"]
        argv += ["--timeout", "60", "--swarm", self.swarm]
        if self.answer:
            argv += ["--await-start", "60"]
        else:
            until(lambda: self.bus.mission_start is not None, 60)
            argv += ["--mission-start", repr(self.bus.mission_start)]
        argv += ["--listen", listen, "--peer", self.endpoint]
        for p in peers:
            argv += ["--peer", p]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        return subprocess.Popen(
            argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )


def _summary(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, f"{err[-2000:]}\n{_why(out)}"
    return json.loads(out)


def _why(out: str) -> str:
    """How an agent's run ended and what its vehicle did, for a failed test's message."""
    try:
        live = json.loads(out)["live"]
    except (ValueError, KeyError, TypeError):
        return out[-2000:]
    events = [e for v in live.get("vehicles", []) for e in v.get("events", [])]
    return f"ended: {live.get('ended')}\n" + "\n".join(events[-30:])


def _delivered(doc: dict) -> list[int]:
    return [s["task"] for r in doc["routes"] for s in r if s["delivered"]]


def test_run_with_agent_processes_flies_as_with_threads(tmp_path):
    tasks = _csv(tmp_path / "t.csv", [(1, 2.0, 1.0, 60), (2, -1.5, 2.0, 60), (3, 1.0, -2.0, 60),
                                      (4, -2.0, -1.0, 60)])  # fmt: skip
    docs = {}
    journal = tmp_path / "run.journal"
    for mode in ("thread", "process"):
        with Swarm(2, speedup=300, home=DEPOT, config=FAST) as swarm:
            argv = ["run", "--tasks", str(tasks), "--depot", f"{DEPOT[0]},{DEPOT[1]}"]
            argv += ["--speedup", "300", "--horizon", "60", "--json", "--quiet", "--timeout"]
            argv += ["60", "--agents", mode]
            # Threads: no journal; processes: one per agent, beside the run's.
            argv += ["--no-journal"] if mode == "thread" else ["--journal", str(journal)]
            for _, url in swarm.endpoints:
                argv += ["--connect", url]
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                assert main(argv) == 0
            docs[mode] = json.loads(buf.getvalue())
    thread, process = docs["thread"], docs["process"]
    assert set(thread) <= set(process) and set(thread["live"]) <= set(process["live"])
    assert abs(thread["completion_rate"] - process["completion_rate"]) <= 0.05
    assert process["live"]["ended"] == "complete" and process["tasks_total"] == 4
    assert [p["exit"] for p in process["live"]["processes"]] == [0, 0]
    assert sorted(_delivered(process)) == [1, 2, 3, 4]  # each once, nothing twice
    assert process["live"]["duplicates"] == [] and process["robot_ids"] == [1, 2]
    # Each agent's journal gives back its own part of the run ('mrta report').
    paths = [p["journal"] for p in process["live"]["processes"]]
    assert paths == [str(tmp_path / f"run-agent{k}.journal") for k in (1, 2)]
    own = {}
    for k, path in enumerate(paths, start=1):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["report", path, "--json"]) == 0
        report = json.loads(buf.getvalue())
        assert report["robot_ids"] == [k] and report["tasks_done"] == 4  # peers' heard too
        own[k] = sorted(_delivered(report))
    merged = dict(zip(process["robot_ids"], process["routes"], strict=True))
    assert own == {k: sorted(s["task"] for s in merged[k] if s["delivered"]) for k in (1, 2)}


def _agent_children(url: str) -> list[int]:
    """Pids of this process's ``mrta agent`` children on vehicle link `url` (Linux /proc)."""
    pids = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        with contextlib.suppress(OSError):
            pids += [int(p) for p in (task / "children").read_text().split()]
    out = []
    for pid in pids:
        with contextlib.suppress(OSError):
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            if b"agent" in argv and url.encode() in argv:
                out.append(pid)
    return out


def test_run_with_processes_says_when_an_agent_was_killed_and_its_task_re_served(tmp_path, capsys):
    tasks = _csv(tmp_path / "t.csv", [(1, 5.0, 0.0, 80), (2, -5.0, 0.5, 80)])
    with Swarm(2, speedup=300, home=DEPOT, config=FAST) as swarm:
        url = dict(swarm.endpoints)[1]
        argv = ["run", "--tasks", str(tasks), "--depot", f"{DEPOT[0]},{DEPOT[1]}"]
        argv += ["--speedup", "300", "--horizon", "80", "--json", "--quiet", "--timeout", "60"]
        argv += ["--agents", "process", "--no-journal"]
        for _, u in swarm.endpoints:
            argv += ["--connect", u]
        out: dict = {}
        runner = threading.Thread(target=lambda: out.setdefault("code", main(argv)))
        runner.start()
        try:
            assert until(lambda: not swarm.states()[0].landed, 20)  # vehicle 1 on its way
            time.sleep(0.2)
            (pid,) = _agent_children(url)
            os.kill(pid, signal.SIGKILL)
        finally:
            runner.join(90)
    assert out["code"] == 0
    d = json.loads(capsys.readouterr().out)
    assert [p["exit"] for p in d["live"]["processes"]] == [-signal.SIGKILL, 0]
    notes = "\n".join(d["live"]["notes"])
    assert re.search(
        r"agent 1's process left the swarm at [\d.]+ min; its claims \[\d\] held", notes
    )
    assert re.search(
        r"task \d, held by agent 1 when its process left, re-served by vehicle 2", notes
    ), d["live"]["vehicles"]
    assert d["tasks_done"] == 2 and d["robot_ids"] == [2, 1]
    gone = d["live"]["vehicles"][1]
    assert gone["vehicle"] == 1 and gone["state"] == "agent process gone"


def test_kill_9_agent_task_reserved_after_the_margin_then_restart_books_its_kit_once(tmp_path):
    # Task 1 is far (5 km), task 2 near: whoever flies to 1 is killed on the way.
    # Task 3, known at minute 45, keeps the mission going until the restart is done.
    tasks = _csv(tmp_path / "t.csv", [(1, 5.0, 0.0, 80), (2, -1.0, 0.5, 80),
                                      (3, 1.0, 1.0, 85, 45)])  # fmt: skip
    speed = 300
    ground = Ground("kill", speed, 2)
    with Swarm(2, speedup=speed, home=DEPOT, config=FAST) as swarm, ground.bus:
        urls = dict(swarm.endpoints)
        ports = {a: f"tcp/127.0.0.1:{free_port()}" for a in urls}
        procs = {
            1: ground.agent(urls[1], tasks, listen=ports[1], peers=[], speedup=speed),
            2: ground.agent(urls[2], tasks, listen=ports[2], peers=[ports[1]], speedup=speed),
        }
        try:
            assert until(lambda: 1 in (ground.claim_of(1), ground.claim_of(2)), 20), (
                ground.claims,
                ground.view.states,
            )
            # In the air, on its way; and a claim on task 1 made at the same time as the
            # other's has been yielded by now (both agents decide at the start).
            time.sleep(0.3)
            victim = 1 if ground.claim_of(1) == 1 else 2
            other = 3 - victim
            assert ground.claim_of(other) != 1, ground.view.states
            killed_min = ground.now_min()
            procs[victim].send_signal(signal.SIGKILL)
            procs[victim].wait()
            assert until(lambda: ground.view.states[victim].status == LOST, 3)
            hold = ground.view.states[victim].hold_until_min
            assert hold is not None and hold > ground.now_min()
            out = io.StringIO()  # a watcher sees it too, through the ground's answer
            with contextlib.redirect_stdout(out):
                assert main(["watch", "--peer", ground.endpoint, "--swarm", "kill",
                             "--duration", "0"]) == 0  # fmt: skip
            rows = [line.split()[:3] for line in out.getvalue().splitlines()]
            assert [str(victim), "gone", "no"] in rows and [str(other), "active", "yes"] in rows
            # The survivor re-serves task 1 only once the hold has run out.
            assert until(lambda: ground.claim_of(other) == 1, 30)
            # After the kill: both agents may have claimed task 1 at the start (the
            # later claim is yielded at once).
            taken = next(
                m for m, a, t in ground.claim_starts if a == other and t == 1 and m >= killed_min
            )
            assert taken >= hold - 0.5  # the margin, less a beat's worth of lateness
            # Restarted: it catches up and rejoins without claiming task 1 again.
            restart_min = ground.now_min()
            restarted = ground.agent(
                urls[victim], tasks, listen=f"tcp/127.0.0.1:{free_port()}",
                peers=[ports[other]], speedup=speed,
            )  # fmt: skip
            procs[victim] = restarted
            assert until(lambda: ground.view.states[victim].status == ACTIVE, 20)
            survivor, back = _summary(procs[other]), _summary(restarted)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.kill()
                    p.communicate()
        kits = {v.sysid: list(v.releases) for v in swarm.states()}
    later = [(a, t) for m, a, t in ground.claims if m > taken and t == 1 and a != other]
    assert later == []  # no double claim after the restart
    # The killed agent's vehicle flew on and dropped its kit at task 1 before the hold
    # ran out. The restarted agent reads it from MISSION_CURRENT: task 1 counts once.
    # The survivor, sent there after the hold, either dropped a second kit first (a
    # duplicate, reported with both vehicles) or heard of the first before it got
    # there (5 km out) and turned back: which one is a race of the restart's timing
    # (seen both ways in CI).
    def released_at(x_km: float, y_km: float) -> dict[int, bool]:
        where = LocalFrame(*DEPOT).to_wgs84(x_km, y_km)
        return {a: any(metres(k.lat, k.lon, *where) <= 25.0 for k in kits[a]) for a in kits}

    at_1, at_2 = released_at(5.0, 0.0), released_at(-1.0, 0.5)
    assert at_1[victim], kits
    events = "\n".join(back["live"]["vehicles"][0]["events"])
    assert "task 1 released while no agent listened" in events, events
    assert (_delivered(survivor) + _delivered(back)).count(1) == 1
    dups = survivor["live"]["duplicates"] + back["live"]["duplicates"]
    # Task 2 twice as well when the two agents decided at the start before they heard
    # each other and both flew to the near task (a slow start-up, seen once in CI):
    # reported with both vehicles too, and before the kill, never by the restart.
    twice = ((1, at_1[other]), (2, all(at_2.values())))
    expected = [(t, {victim, other}) for t, both in twice if both]
    got = sorted((d["task"], {d["vehicle"], d["first_vehicle"]}) for d in dups)
    assert got == expected, (dups, kits)
    assert all(d["min"] <= killed_min for d in dups if d["task"] == 2), (dups, killed_min)
    notes = " ".join(survivor["live"]["notes"])
    assert f"agent {victim}'s process left the swarm" in notes and "claims [1] held" in notes
    # Tasks 1 and 2 were someone else's by then: it claims neither; task 3 is flown once.
    assert {t for m, a, t in ground.claims if a == victim and m > restart_min} <= {3}
    assert (_delivered(survivor) + _delivered(back)).count(3) == 1
    assert any("rejoins the swarm" in e for e in back["live"]["vehicles"][0]["events"])


def test_an_agent_with_no_task_file_flies_the_tasks_its_peers_announce(tmp_path):
    # Announced before the agent starts: it learns them by catch-up, as a late joiner.
    ground = Ground("notices", 400, 1)
    with Swarm(1, speedup=400, home=DEPOT, config=FAST) as swarm, ground.bus:
        ground.bus.publish([TaskNotice(5, 1.5, 1.0, 19.0), TaskNotice(6, -1.0, 1.0, 19.0)])
        argv = ["--horizon", "20"]
        proc = ground.agent(swarm.endpoints[0][1], None, listen=f"tcp/127.0.0.1:{free_port()}",
                            peers=[], speedup=400, extra=argv)  # fmt: skip
        try:
            doc = _summary(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert sorted(_delivered(doc)) == [5, 6] and doc["tasks_total"] == 2
    assert doc["live"]["ended"] == "horizon"  # tasks from peers: it stays to the horizon


class Gate:
    """A TCP relay 127.0.0.1:port -> target that refuses connections until opened."""

    def __init__(self, target_port: int) -> None:
        self.port = free_port()
        self.target = target_port
        self._sock: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    def open(self) -> None:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen()
        self._sock = s
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                a, _ = self._sock.accept()
            except OSError:
                return
            b = socket.create_connection(("127.0.0.1", self.target))
            for x, y in ((a, b), (b, a)):
                threading.Thread(target=self._pump, args=(x, y), daemon=True).start()

    @staticmethod
    def _pump(x: socket.socket, y: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := x.recv(65536):
                y.sendall(data)
        with contextlib.suppress(OSError):
            y.shutdown(socket.SHUT_WR)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()


def test_a_partition_healed_in_flight_leaves_one_vehicle_on_the_task(tmp_path):
    # Two agents that cannot hear each other both claim the one task; when the
    # link comes up while they fly, the later claim yields: one kit, one conflict.
    tasks = _csv(tmp_path / "t.csv", [(1, 7.0, 0.0, 80)])
    speed = 200
    ground = Ground("split", speed, 0, answer=False)  # no bridge between the two sides
    p1 = free_port()
    gate = Gate(p1)
    with Swarm(2, speedup=speed, home=DEPOT, config=FAST) as swarm, ground.bus:
        urls = dict(swarm.endpoints)
        procs = [
            ground.agent(urls[1], tasks, listen=f"tcp/127.0.0.1:{p1}", peers=[], speedup=speed),
            ground.agent(urls[2], tasks, listen=f"tcp/127.0.0.1:{free_port()}",
                         peers=[f"tcp/127.0.0.1:{gate.port}"], speedup=speed),
        ]  # fmt: skip
        try:
            assert until(lambda: ground.claim_of(1) == 1 == ground.claim_of(2), 20)
            gate.open()  # healed: they meet
            docs = [_summary(p) for p in procs]
        finally:
            gate.close()
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.communicate()
    yields = sum(d["live"]["yields"] for d in docs)
    delivered = [t for d in docs for t in _delivered(d)]
    assert yields >= 1  # the conflict, counted
    assert delivered == [1]  # resolved: one kit, not two
    assert all(d["live"]["duplicates"] == [] for d in docs)


def test_an_agent_that_cannot_join_ends_the_run_at_once_naming_why(tmp_path, monkeypatch, capsys):
    # The start waits for every agent: agent 1, whose listen port another socket held
    # (seen in CI), exited at once, and the run waited 170 s for a start that never
    # came, printing mission minute 0.0, and ended "no vehicles", saying nothing of it.
    tasks = _csv(tmp_path / "t.csv", [(1, 1.0, 0.0, 80), (2, -1.0, 0.5, 80)])
    holder = socket.create_server(("127.0.0.1", 0))
    real = live_process._free_port
    ports = iter([real(), holder.getsockname()[1]])  # the ground's, then agent 1's
    monkeypatch.setattr(live_process, "_free_port", lambda: next(ports, None) or real())
    with holder, Swarm(2, speedup=300, home=DEPOT, config=FAST) as swarm:
        argv = ["run", "--tasks", str(tasks), "--depot", f"{DEPOT[0]},{DEPOT[1]}", "--quiet"]
        argv += ["--speedup", "300", "--timeout", "60", "--agents", "process", "--no-journal"]
        for _, u in swarm.endpoints:
            argv += ["--connect", u]
        t0 = time.monotonic()
        assert main(argv) == 2
        assert time.monotonic() - t0 < 30  # the other agent stopped, or killed after 10 s
        assert not any(s.armed for s in swarm.states())
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert re.fullmatch(
        r"mrta run: error: agent 1 \(--connect udpin:127\.0\.0\.1:\d+\) exited before the "
        r"mission start \(exit 2\): mrta agent: error: Zenoh session not opened: .*"
        r"Address already in use.*",
        err[0],
    ), err


def test_agents_listen_below_the_ephemeral_range():
    low = live_process._ephemeral_low()
    if low is None:
        pytest.skip("no /proc/sys/net/ipv4/ip_local_port_range here")
    ports = [live_process._free_port() for _ in range(20)]
    assert all(low - 8_000 <= p < low for p in ports) and len(set(ports)) == 20
