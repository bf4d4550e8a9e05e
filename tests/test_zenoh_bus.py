"""The Zenoh peer bus: sessions on loopback TCP exchanging what agents share.

Every session listens or connects on ``tcp/127.0.0.1:<free port>`` only
(multicast scouting off, gossip off). The in-process bus's contract is run on
both carriers where it applies; the network's own behaviours (Lamport stamps,
liveliness, catch-up, injected loss and partitions) on Zenoh alone.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from uav_bridge.peers import ACTIVE, LOST, InProcessBus, PeerState, PeerView, TaskNotice, beaten

zenoh_bus = pytest.importorskip("uav_bridge.zenoh_bus")
ZenohBus = zenoh_bus.ZenohBus

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def until(cond, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def _state(agent, seq, claim=None, stamp=0, status=ACTIVE, delivered=(), nxt=None, nstamp=0):
    return PeerState(
        agent, seq, status, 1.0, 2.0, 3.0, 100.0, 4, claim, stamp, delivered, nxt, nstamp
    )


@contextlib.contextmanager
def mesh(n: int, **kw):
    """`n` Zenoh sessions (agents 1..n), each connected to every earlier one."""
    ports = [free_port() for _ in range(n)]
    buses = []
    try:
        for k in range(n):
            buses.append(
                ZenohBus(
                    listen=[f"tcp/127.0.0.1:{ports[k]}"],
                    connect=[f"tcp/127.0.0.1:{p}" for p in ports[:k]],
                    agent=k + 1,
                    swarm="test",
                    seed=k,
                    **kw,
                )
            )
        assert until(lambda: all(b.alive() == set(range(1, n + 1)) for b in buses))
        yield buses
    finally:
        for b in buses:
            b.close()


@pytest.fixture(params=["inprocess", "zenoh"])
def pair(request):
    """(publisher's bus, subscriber's bus, wait): one bus twice, or two Zenoh sessions."""
    if request.param == "inprocess":
        bus = InProcessBus()
        yield bus, bus, lambda cond: cond()
        return
    with mesh(2) as (a, b):
        yield a, b, until


def test_view_keeps_newest_state_and_wakes_only_on_news(pair):
    pub, sub, wait = pair
    view = PeerView(owner=1)
    sub.subscribe(view.receive)
    woken = []
    view.on_change(lambda: woken.append(1))
    pub.publish(_state(2, 2, claim=5))
    pub.publish(_state(2, 1, claim=6))  # older: ignored
    pub.publish(_state(2, 3, claim=5))  # a beat: same content, no wake-up
    pub.publish(_state(1, 9, claim=8))  # its own state is not a peer
    pub.publish([TaskNotice(1, 0, 0, 10)])
    pub.publish([TaskNotice(1, 5, 5, 10)])  # already known
    assert wait(lambda: 1 in view.snapshot()[2] and view.states[2].seq == 3)
    time.sleep(0.05 if pub is not sub else 0)  # anything late would show now
    assert view.snapshot()[0][0].claim == 5
    assert [p.agent for p in view.snapshot()[0]] == [2]
    assert view.snapshot()[2][1].x_km == 0 and len(woken) == 2


def test_new_claims_are_stamped_after_those_heard_of(pair):
    pub, sub, wait = pair
    view = PeerView(owner=99)
    sub.subscribe(view.receive)
    s1 = pub.publish(_state(1, 1, claim=4))
    assert wait(lambda: 1 in view.states)
    s2 = sub.publish(_state(2, 1, claim=4))  # made after hearing of the first
    assert s2 > s1
    assert wait(lambda: 2 in view.states)
    states = {p.agent: p for p in view.snapshot()[0]}
    assert states[1].claim_stamp == s1 and states[2].claim_stamp == s2
    pub.publish(_state(1, 2, claim=4, stamp=s1))  # a beat keeps its stamp
    assert wait(lambda: view.states[1].seq == 2)
    assert view.states[1].claim_stamp == s1
    # The rule settles it the same way everywhere: the earlier claim wins.
    assert beaten(4, (s2, 2), view.snapshot()[0]).agent == 1
    assert beaten(4, (s1, 1), view.snapshot()[0]) is None


def test_next_claim_is_stamped_and_wakes_peers(pair):
    pub, sub, wait = pair
    view = PeerView(owner=1)
    sub.subscribe(view.receive)
    woken = []
    view.on_change(lambda: woken.append(1))
    s1 = pub.publish(_state(2, 1, claim=5))
    s2 = pub.publish(_state(2, 2, claim=5, stamp=s1, nxt=6))  # the next claim is news
    assert wait(lambda: 2 in view.states and view.states[2].seq == 2)
    peer = view.snapshot()[0][0]
    assert (peer.claim_stamp, peer.next_claim_stamp) == (s1, s2) and len(woken) == 2
    pub.publish(_state(2, 3, claim=5, stamp=s1, nxt=6, nstamp=s2))  # a beat
    assert wait(lambda: view.states[2].seq == 3)
    assert len(woken) == 2


def test_latency_delays_news_on_both_carriers(pair):
    pub, sub, _ = pair
    delayed = InProcessBus(latency_s=0.2) if pub is sub else None
    if delayed is None:
        sub.latency_s = 0.2
    else:
        pub = sub = delayed
    view = PeerView(owner=1)
    sub.subscribe(view.receive)
    pub.publish(_state(2, 1, claim=3))
    time.sleep(0.1)
    assert view.snapshot()[0] == []
    assert until(lambda: view.snapshot()[0] != [], 1.0)
    assert view.snapshot()[0][0].claim == 3


def test_three_sessions_exchange_states_and_tasks():
    with mesh(3) as buses:
        views = [PeerView(owner=k + 1) for k in range(3)]
        for b, v in zip(buses, views, strict=True):
            b.subscribe(v.receive)
        for k, b in enumerate(buses):
            b.publish(_state(k + 1, 1, claim=10 + k))
        buses[2].publish([TaskNotice(10, 1.0, 1.0, 60.0), TaskNotice(11, 2.0, 0.0, 90.0, 5.0)])
        assert until(lambda: all(len(v.states) == 2 and len(v.tasks) == 2 for v in views))
        for k, v in enumerate(views):
            assert {a: s.claim for a, s in v.states.items()} == {
                a: 9 + a for a in (1, 2, 3) if a != k + 1
            }
            assert v.tasks[11] == TaskNotice(11, 2.0, 0.0, 90.0, 5.0)
        assert [b.messages for b in buses] == [1, 1, 2]


def test_racing_claims_across_sessions_settle_on_one_holder():
    # Four agents claim tasks at once on separate sessions: none hears the others
    # before claiming. Once the claims have crossed, the (Lamport stamp, agent)
    # rule leaves every task with exactly one holder, the same in every view.
    with mesh(4) as buses:
        views = [PeerView(owner=k + 1) for k in range(4)]
        for b, v in zip(buses, views, strict=True):
            b.subscribe(v.receive)
        wanted = {1: 7, 2: 7, 3: 8, 4: 7}
        stamps: dict[int, int] = {}
        barrier = threading.Barrier(4)

        def claim(a: int) -> None:
            barrier.wait()
            stamps[a] = buses[a - 1].publish(_state(a, 1, claim=wanted[a]))

        threads = [threading.Thread(target=claim, args=(a,)) for a in wanted]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert until(lambda: all(len(v.states) == 3 for v in views))
        kept = {
            a: wanted[a]
            for a in wanted
            if beaten(wanted[a], (stamps[a], a), views[a - 1].snapshot()[0]) is None
        }
        assert sorted(kept.values()) == [7, 8]  # one holder per task, every task held
        first = min((stamps[a], a) for a in wanted if wanted[a] == 7)
        assert kept[first[1]] == 7  # the smallest key on task 7 kept it


def test_peer_loss_is_seen_through_liveliness_and_its_claims_are_held():
    with mesh(2) as (a, b):
        view = PeerView(owner=2)
        b.subscribe(view.receive)
        b.on_peer_lost(lambda agent: view.lose(agent, 5.0))
        gone = []
        b.on_peer_lost(gone.append)
        a.publish(_state(1, 4, claim=9))  # free at minute 3.0
        assert until(lambda: 1 in view.states)
        a.close()
        t0 = time.monotonic()
        assert until(lambda: gone == [1], 3.0)
        assert time.monotonic() - t0 < 1.0  # not the 5 s peer timeout, nor the lease
        s = view.states[1]
        assert s.status == LOST and s.hold_until_min == pytest.approx(8.0)
        assert s.holds_at(7.9) and not s.holds_at(8.1)
        assert 1 not in b.alive()


def _peer_process(port: int, agent: int, task: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "tests.zenoh_peer", str(port), str(agent), str(task)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )


def test_a_killed_process_is_seen_lost_and_its_earlier_claim_wins_across_processes():
    port = free_port()
    with ZenohBus(listen=[f"tcp/127.0.0.1:{port}"], agent=1, swarm="test") as bus:
        view = PeerView(owner=1)
        bus.subscribe(view.receive)
        lost = []
        bus.on_peer_lost(lost.append)
        bus.on_peer_lost(lambda agent: view.lose(agent, 5.0))
        proc = _peer_process(port, 2, task=7)
        try:
            line = proc.stdout.readline()
            assert line.startswith("claimed "), line
            theirs = int(line.split()[1])
            assert until(lambda: 2 in view.states and 2 in bus.alive(), 5.0)
            # Claiming task 7 now, after hearing theirs: stamped later, so it yields.
            mine = bus.publish(_state(1, 1, claim=7))
            assert mine > theirs
            assert beaten(7, (mine, 1), view.snapshot()[0]).agent == 2
            assert view.states[2].claim_stamp == theirs
            proc.send_signal(signal.SIGKILL)
            t0 = time.monotonic()
            assert until(lambda: lost == [2], 5.0)
            seen_after = time.monotonic() - t0
        finally:
            proc.kill()
            proc.wait()
        assert seen_after < 2.0  # the TCP link dropped: no lease wait
        assert view.states[2].status == LOST and view.states[2].holds_at(30.0 + 4.9)


def test_a_restarted_agent_catches_up_from_its_peers():
    with mesh(2) as (a, b):
        b.publish(_state(2, 17, claim=3, delivered=((1, 4.0), (2, 9.5))))
        a.publish(_state(1, 5, claim=4, stamp=0))
        b.publish([TaskNotice(3, 1.0, 1.0, 50.0), TaskNotice(4, 0.0, 1.0, 50.0)])
        assert until(lambda: a.latest(2) is not None and len(a._tasks) == 2)
        clock = b.clock.value
        b.close()
        # Agent 2 again, a new session (new process in real life), nothing in memory.
        with ZenohBus(connect=list(a.listen), agent=2, swarm="test") as b2:
            view = PeerView(owner=2)
            b2.subscribe(view.receive)
            assert until(lambda: b2.catch_up(1.0) > 0, 5.0)
            own = b2.latest(2)
            assert own.seq == 17 and own.delivered == ((1, 4.0), (2, 9.5))
            assert view.states[1].claim == 4 and set(view.tasks) == {3, 4}
            assert view.delivered() == {}  # its own deliveries are in `latest`, not peers'
            assert b2.publish(_state(2, 18)) > clock  # its clock is past everything it did


def test_injected_loss_is_seeded_and_partitions_heal():
    counts = []
    for _ in range(2):
        with mesh(2) as (a, b):
            b.loss = 0.3
            got = []
            b.subscribe(got.append)
            for k in range(200):
                a.publish(_state(1, k + 1))
            assert until(lambda: b.received + b.dropped >= 200, 5.0)
            counts.append(len(got))
    assert counts[0] == counts[1] and 100 < counts[0] < 180
    with mesh(3) as (a, b, c):
        views = [PeerView(owner=k) for k in (1, 2, 3)]
        for bus, v in zip((a, b, c), views, strict=True):
            bus.subscribe(v.receive)
        # {1, 2} and {3} cannot hear each other; both sides claim task 5.
        a.block([3])
        b.block([3])
        c.block([1, 2])
        s3 = c.publish(_state(3, 1, claim=5))
        assert until(lambda: 3 in c.alive())
        time.sleep(0.1)
        s1 = a.publish(_state(1, 1, claim=5))
        assert until(lambda: 1 in views[1].states)
        assert 3 not in views[0].states and 1 not in views[2].states
        assert beaten(5, (s3, 3), views[2].snapshot()[0]) is None  # both keep it: a conflict
        assert beaten(5, (s1, 1), views[0].snapshot()[0]) is None
        for bus in (a, b, c):
            bus.unblock()
        a.publish(_state(1, 2, claim=5, stamp=s1))  # the next beats cross
        c.publish(_state(3, 2, claim=5, stamp=s3))
        assert until(lambda: 3 in views[0].states and 1 in views[2].states)
        winner = min((s1, 1), (s3, 3))[1]
        loser = 4 - winner  # 1 or 3
        assert beaten(5, ({1: s1, 3: s3}[loser], loser), views[loser - 1].snapshot()[0])
        assert beaten(5, ({1: s1, 3: s3}[winner], winner), views[winner - 1].snapshot()[0]) is None


def test_bad_endpoints_and_config_files_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match=r"'127\.0\.0\.1:7447' is not proto/host:port"):
        ZenohBus(connect=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="swarm name"):
        ZenohBus(swarm="a/b")
    with pytest.raises(ValueError, match="no such file"):
        ZenohBus(config_file=tmp_path / "none.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ transport: { nonsense ")
    with pytest.raises(ValueError, match=r"peer config .*bad\.json5"):
        ZenohBus(config_file=bad)
    good = tmp_path / "good.json5"
    port = free_port()
    good.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')
    with (
        ZenohBus(config_file=good, agent=1) as a,
        ZenohBus(connect=[f"tcp/127.0.0.1:{port}"], agent=2) as b,
    ):
        assert until(lambda: a.alive() == {1, 2} == b.alive())


def test_every_agent_hears_only_once_the_agents_hear_each_other():
    # `mrta run --agents process` starts the mission clock on this: a ground station
    # hearing both agents is not enough (each agent links to the ground first, and
    # two agents that cannot hear each other both claimed one victim).
    g, a1 = free_port(), free_port()
    with (
        ZenohBus(listen=[f"tcp/127.0.0.1:{g}"], swarm="mesh") as ground,
        ZenohBus(
            listen=[f"tcp/127.0.0.1:{a1}"], connect=[f"tcp/127.0.0.1:{g}"], agent=1, swarm="mesh"
        ),
    ):
        # agent 2 reaches the ground only: no link to agent 1
        with ZenohBus(connect=[f"tcp/127.0.0.1:{g}"], agent=2, swarm="mesh"):
            assert until(lambda: ground.alive() == {1, 2})
            ground.catch_up(0.5)
            assert ground.swarm_alive() == {1, 2}
            assert not ground.every_agent_hears({1, 2})
            assert ground.every_agent_hears({1})
        # agent 2 again, now linked to agent 1 as well
        with ZenohBus(
            connect=[f"tcp/127.0.0.1:{g}", f"tcp/127.0.0.1:{a1}"], agent=2, swarm="mesh"
        ):

            def meshed() -> bool:
                ground.catch_up(0.3)
                return ground.every_agent_hears({1, 2})

            assert until(meshed, timeout=10.0)


def test_a_session_leaves_promptly_while_a_peer_endpoint_never_answers(tmp_path):
    # Seen in `mrta run --agents process`: an agent told to stop (SIGTERM) took 10 s to
    # exit, because closing waited out Zenoh's 10 s handshake with a peer endpoint held
    # by a socket that accepts and never speaks.
    with socket.create_server(("127.0.0.1", 0)) as mute:
        bus = ZenohBus(connect=[f"tcp/127.0.0.1:{mute.getsockname()[1]}"], agent=2)
        time.sleep(1.0)  # handshakes with the mute socket are under way
        t0 = time.monotonic()
        bus.close()
        assert time.monotonic() - t0 < zenoh_bus.OPEN_TIMEOUT_MS / 1000 + 2.0  # was 8.5 s
    own = tmp_path / "slow-radio.json5"
    own.write_text("{ transport: { unicast: { open_timeout: 20000 } } }")
    key = "transport/unicast/open_timeout"
    assert zenoh_bus.zenoh_config(config_file=own).get_json(key) == "20000"
    assert zenoh_bus.zenoh_config().get_json(key) == str(zenoh_bus.OPEN_TIMEOUT_MS)


def test_a_peer_config_with_user_and_password_keeps_others_out(tmp_path):
    # --peer-config: Zenoh's own user/password authentication, on loopback.
    users = tmp_path / "fleet-users.txt"
    users.write_text("uav1:secret1\nuav2:secret2\n")

    def config(name: str, user: str, password: str):
        path = tmp_path / f"{name}.json5"
        auth = f'usrpwd: {{ user: "{user}", password: "{password}", dictionary_file: "{users}" }}'
        path.write_text(f"{{ transport: {{ auth: {{ {auth} }} }} }}")
        return path

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with ZenohBus(listen=[endpoint], agent=1, config_file=config("a", "uav1", "secret1")) as a:
        wrong = ZenohBus(connect=[endpoint], agent=3, config_file=config("c", "uav2", "nope"))
        anyone = ZenohBus(connect=[endpoint], agent=4)
        with ZenohBus(connect=[endpoint], agent=2, config_file=config("b", "uav2", "secret2")) as b:
            assert until(lambda: a.alive() == {1, 2} == b.alive())
        assert until(lambda: a.alive() == {1})  # b gone; the two others had longer
        assert wrong.alive() == {3} and anyone.alive() == {4}
        wrong.close()
        anyone.close()


def _fleet_certificates(folder: Path) -> None:
    """A fleet CA and one certificate for localhost / 127.0.0.1 signed by it (openssl)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    (folder / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    for cmd in (
        ["req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
         "-subj", "/CN=fleet-ca"],
        ["req", *ec, "-keyout", "agent-key.pem", "-out", "agent.csr", "-subj", "/CN=localhost"],
        ["x509", "-req", "-in", "agent.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
         "-CAcreateserial", "-out", "agent.pem", "-days", "2", "-extfile", "ext.cnf"],
    ):  # fmt: skip
        subprocess.run(["openssl", *cmd], cwd=folder, check=True, capture_output=True)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl for the certificates")
def test_a_peer_config_with_mutual_tls_admits_only_the_fleets_certificates(tmp_path):
    _fleet_certificates(tmp_path)
    files = {k: tmp_path / f for k, f in (("ca", "ca.pem"), ("cert", "agent.pem"),
                                          ("key", "agent-key.pem"))}  # fmt: skip
    config = tmp_path / "tls.json5"
    config.write_text(
        "{ transport: { link: { tls: { "
        f'root_ca_certificate: "{files["ca"]}", '
        f'listen_certificate: "{files["cert"]}", listen_private_key: "{files["key"]}", '
        f'connect_certificate: "{files["cert"]}", connect_private_key: "{files["key"]}", '
        "enable_mtls: true } } } }"
    )
    endpoint = f"tls/localhost:{free_port()}"
    with ZenohBus(listen=[endpoint], agent=1, config_file=config) as a:
        stranger = ZenohBus(connect=[endpoint], agent=3)  # no certificate of the fleet
        with ZenohBus(connect=[endpoint], agent=2, config_file=config) as b:
            view = PeerView(owner=2)
            b.subscribe(view.receive)
            # connected first (as mesh() waits): a state published before the TLS
            # handshake is done reaches nobody (seen with three test workers)
            assert until(lambda: a.alive() == b.alive() == {1, 2}, 15.0)
            a.publish(_state(1, 1, claim=4))
            assert until(lambda: 1 in view.states)
        assert until(lambda: a.alive() == {1})  # b gone; the stranger had longer
        assert stranger.alive() == {3}
        stranger.close()
