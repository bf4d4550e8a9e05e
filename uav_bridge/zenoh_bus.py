"""The peer bus over Eclipse Zenoh: agents in separate processes or on separate machines.

:class:`ZenohBus` carries the same bytes as :class:`~uav_bridge.peers.InProcessBus`
(:func:`~uav_bridge.peers.encode`) with the same contract: ``subscribe(receive)``
and ``publish(message) -> stamp``. What a network adds:

- **Explicit addresses.** The session is a Zenoh *peer* that listens and connects
  only on the endpoints given (``tcp/127.0.0.1:7447``); multicast scouting is
  off and gossip (peers telling each other about more peers) is off unless asked
  for, so nothing is sent beyond the addresses named. A swarm is a key prefix
  (``mrta/<swarm>/...``): two swarms on one network do not hear each other.
- **Lamport stamps.** A network has no global order of publication, so the stamp
  of a claim is a Lamport clock: every message carries its sender's clock (the
  Zenoh attachment), a receiver moves its clock past it, and a publication ticks
  it. A claim made after hearing of another is therefore stamped later, and the
  earlier-claim-wins rule of :mod:`uav_bridge.peers` (key ``(stamp, agent)``)
  orders any two claims the same way in every process. Two claims made before
  either heard of the other are ordered too; the later one is yielded as soon as
  its agent hears of the earlier (its next check), as with a late in-process bus.
- **Liveliness.** A session that speaks for an agent declares a Zenoh liveliness
  token ``.../alive/<agent>``; its loss (the session closed, or its process
  killed: the TCP link drops) is reported to :meth:`on_peer_lost` callbacks at
  once, without waiting for a peer timeout.
- **Catch-up.** Every session keeps the latest state of every agent (its own
  too) and every task notice it has seen, and answers a query on
  ``.../latest/**`` with them. :meth:`catch_up` asks every peer: a restarted
  agent gets its peers' states, the tasks, and its own last state (its seq and
  deliveries), so nothing it did before is lost.
- **Faults for tests.** `loss` (seeded) and `latency_s` act at the carrier, on
  the receiving side, as the in-process bus's; :meth:`block` drops everything
  from given agents (a partition) until unblocked.

A Zenoh JSON5 configuration file (`config_file`, ``--peer-config``) can add TLS
or user/password authentication; the endpoints given here override its own.
"""

from __future__ import annotations

import contextlib
import json
import random
import re
import threading
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from uav_bridge.peers import PeerBus, PeerState, TaskNotice, decode, encode, stamped

__all__ = ["ENDPOINT", "LamportClock", "ZenohBus", "check_endpoint"]

#: A Zenoh endpoint as this bus accepts it: ``tcp/HOST:PORT`` (udp, tls, quic too).
ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")

_SWARM = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_endpoint(text: str) -> str:
    """`text` if it is an endpoint ``proto/host:port``; ``ValueError`` naming it otherwise."""
    m = ENDPOINT.match(text)
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ValueError(f"peer endpoint {text!r} is not proto/host:port (e.g. tcp/127.0.0.1:7447)")
    return text


class LamportClock:
    """A Lamport counter: :meth:`tick` for a publication, :meth:`see` for a message received."""

    def __init__(self, start: int = 0) -> None:
        self.value = int(start)
        self._lock = threading.Lock()

    def tick(self) -> int:
        with self._lock:
            self.value += 1
            return self.value

    def see(self, stamp: int) -> None:
        with self._lock:
            if stamp > self.value:
                self.value = stamp


def _first_line(exc: BaseException) -> str:
    """Zenoh's error text without its source locations (``... at /path/file.rs:12.``)."""
    return re.sub(r" at /\S+\.rs:\d+\.?", "", str(exc).splitlines()[0] if str(exc) else repr(exc))


def _zenoh():
    try:
        import zenoh
    except ImportError as exc:  # a dependency, but say what to do if it is missing
        raise RuntimeError(f"the Zenoh peer bus needs eclipse-zenoh ({exc})") from None
    return zenoh


OPEN_TIMEOUT_MS = 5000
ZENOH_DEFAULT_OPEN_MS = 10_000


def zenoh_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    gossip: bool = False,
    lease_ms: int = 2000,
):
    """A ``zenoh.Config``: a peer on exactly these endpoints, multicast scouting off.

    `config_file` (JSON5) is read first, for TLS or authentication; the
    endpoints given replace its own (when given), scouting is set as here.
    """
    zenoh = _zenoh()
    for e in (*listen, *connect):
        check_endpoint(e)
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"peer config {path}: no such file")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh.ZError: the file's own complaint, one line
            raise ValueError(f"peer config {path}: {_first_line(exc)}") from None
    else:
        cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", json.dumps(bool(gossip)))
    if listen or config_file is None:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect or config_file is None:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # Keep trying to reach a peer not up yet (a swarm's processes start in any order).
    cfg.insert_json5("connect/timeout_ms", "-1")
    cfg.insert_json5("connect/exit_on_failure", "false")
    retry = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
    cfg.insert_json5("connect/retry", json.dumps(retry))
    # A peer whose link stays silent (no TCP close, e.g. a cable pulled) is dropped
    # after this; a killed process closes its sockets and is seen at once.
    cfg.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    # Closing a session waits out a handshake in flight; with Zenoh's 10 s an agent
    # told to stop took 10 s to leave while one of its peer endpoints was held by a
    # socket that never answers. A handshake (TCP, TLS, Zenoh's own) takes four or
    # five round trips: 5 s still suits a link of 1 s round trip (a satellite's is
    # 0.6-0.8 s, where 3 s would not). A config file's own value is kept, unless it
    # is Zenoh's 10 s, which cannot be told from none.
    if json.loads(cfg.get_json("transport/unicast/open_timeout")) == ZENOH_DEFAULT_OPEN_MS:
        cfg.insert_json5("transport/unicast/open_timeout", str(OPEN_TIMEOUT_MS))
    return cfg


class ZenohBus(PeerBus):
    """A :class:`~uav_bridge.peers.PeerBus` over a Zenoh peer session (see the module docs).

    Parameters
    ----------
    listen, connect : sequence of str
        Endpoints to listen on and to connect to, ``tcp/127.0.0.1:7447``.
    swarm : str
        The swarm's name, the key prefix ``mrta/<swarm>``.
    agent : int, optional
        The agent this session speaks for (its liveliness token); None for a
        ground station or a watcher.
    config_file : path, optional
        A Zenoh JSON5 configuration (TLS, user/password).
    gossip : bool
        Let peers tell each other about more peers (then a peer may connect to
        endpoints other peers listen on, not only those given here).
    latency_s, loss, seed
        Delay and (seeded) loss of every message received, as InProcessBus's.
    lease_ms : int
        Zenoh's link lease: a silent link is dropped after this.
    answer_catch_up : bool
        Answer peers' :meth:`catch_up` queries (False: an observer that must not
        carry news between peers that cannot hear each other, as in a partition).
    """

    def __init__(
        self,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        swarm: str = "swarm",
        agent: int | None = None,
        config_file: str | Path | None = None,
        gossip: bool = False,
        latency_s: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
        lease_ms: int = 2000,
        answer_catch_up: bool = True,
    ) -> None:
        if not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s}")
        if not 0 <= loss < 1:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        if not _SWARM.match(swarm):
            raise ValueError(f"swarm name {swarm!r}: use letters, digits, '-' and '_' only")
        zenoh = _zenoh()
        self._zenoh = zenoh
        cfg = zenoh_config(
            listen=listen,
            connect=connect,
            config_file=config_file,
            gossip=gossip,
            lease_ms=lease_ms,
        )
        self.prefix = f"mrta/{swarm}"
        self.listen, self.connect = tuple(listen), tuple(connect)
        self.agent = agent
        self.latency_s, self.loss = float(latency_s), float(loss)
        self._rng = random.Random(seed)
        self.clock = LamportClock()
        self._lock = threading.Lock()
        self._subscribers: list[Callable[[bytes], None]] = []
        self._lost: list[Callable[[int], None]] = []
        self._back: list[Callable[[int], None]] = []
        self._alive: set[int] = set()
        self._reported_alive: set[int] = set()
        self._heard_by: list[set[int]] = []  # each peer session's live agents, at catch-up
        self._blocked: set[str] = set()
        self._latest: dict[int, PeerState] = {}
        self._tasks: dict[int, TaskNotice] = {}
        #: wall-clock time (``time.time()``) of mission minute 0, shared by catch-up
        self.mission_start: float | None = None
        self.speedup: float | None = None  # of that mission clock, shared with it
        self.messages = 0
        self.bytes = 0
        self.received = 0
        self.dropped = 0  # by the injected loss or a partition
        self._closed = False
        try:
            self.session = zenoh.open(cfg)
        except Exception as exc:  # zenoh.ZError: an endpoint in use, a bad TLS file...
            raise ValueError(f"Zenoh session not opened: {_first_line(exc)}") from None
        self.zid = str(self.session.info.zid())
        self._origin = str(agent) if agent is not None else f"g{self.zid}"
        self._sub = self.session.declare_subscriber(f"{self.prefix}/msg/*", self._on_sample)
        self._queryable = None
        if answer_catch_up:
            self._queryable = self.session.declare_queryable(
                f"{self.prefix}/latest/{self.zid}/**", self._on_query
            )
        self._token = None
        if agent is not None:
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive/{agent}")
        self._live_sub = self.session.liveliness().declare_subscriber(
            f"{self.prefix}/alive/*", self._on_liveliness, history=True
        )

    # ------------------------------------------------------------------ PeerBus
    def subscribe(
        self,
        receive: Callable[[bytes], None],
        *,
        heard: Callable[[int, float], bool] | None = None,
    ) -> None:
        """As InProcessBus's, every message in full (`heard` is not used: a beat
        crosses the network as any state does); a late subscriber first gets what
        this session knows (every agent's latest state and the tasks: a restarted
        agent's view starts from its catch-up)."""
        with self._lock:
            self._subscribers.append(receive)
            known = [encode(s) for s in self._latest.values()]
            if self._tasks:
                known.append(encode(list(self._tasks.values())))
        for data in known:
            receive(data)

    def publish(self, message: PeerState | Iterable[TaskNotice]) -> int:
        stamp = self.clock.tick()
        message = stamped(message, stamp)
        data = encode(message)
        self._keep(message)
        with self._lock:
            self.messages += 1
            self.bytes += len(data)
            if self._closed:
                return stamp
        # Zenoh delivers to this session's own subscribers too (on its own thread).
        # BLOCK, not Zenoh's default DROP under congestion: a task notice is sent once.
        self.session.put(
            f"{self.prefix}/msg/{self._origin}",
            data,
            attachment=str(stamp).encode(),
            express=True,
            congestion_control=self._zenoh.CongestionControl.BLOCK,
        )
        return stamp

    # ------------------------------------------------------------------ network only
    def on_peer_lost(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(agent)`` when an agent's liveliness token goes away."""
        self._lost.append(callback)

    def on_peer_back(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(agent)`` when an agent's liveliness token appears (joined or back)."""
        self._back.append(callback)

    def alive(self) -> set[int]:
        """Agents whose liveliness token is present now (this one's own included)."""
        with self._lock:
            return set(self._alive)

    def swarm_alive(self) -> set[int]:
        """:meth:`alive` and the agents alive for the peers that answered the last
        :meth:`catch_up` (tokens reach only directly connected sessions)."""
        with self._lock:
            return set(self._alive) | self._reported_alive

    def block(self, agents: Iterable[int | str]) -> None:
        """Drop every message from these agents (ids, or origins) until :meth:`unblock`."""
        with self._lock:
            self._blocked |= {str(a) for a in agents}

    def unblock(self) -> None:
        with self._lock:
            self._blocked.clear()

    def remember(
        self, states: Iterable[PeerState], stamp: int = 0, tasks: Sequence[TaskNotice] = ()
    ) -> None:
        """Keep `states` and `tasks` as if heard, and move the Lamport clock past
        `stamp`: a ground station that restarts a whole swarm answers its agents'
        catch-up with their last states (from the journals), as a surviving peer would."""
        self.clock.see(int(stamp))
        for s in states:
            self._keep(s)
        if tasks:
            self._keep(list(tasks))

    def latest(self, agent: int) -> PeerState | None:
        """The newest state of `agent` seen on this session (published or received)."""
        with self._lock:
            return self._latest.get(agent)

    def catch_up(self, timeout_s: float = 2.0) -> int:
        """Ask every peer for its latest states and tasks; fold them in as received.

        The swarm's :attr:`mission_start` is taken from them if not known.
        Returns the number of replies (0: no peer answered, a first start).
        """
        replies = self.session.get(
            f"{self.prefix}/latest/**",
            timeout=timeout_s,
            consolidation=self._zenoh.ConsolidationMode.NONE,
        )
        n = 0
        heard: dict[str, set[int]] = {}
        for r in replies:
            if r.ok is None or str(r.ok.key_expr).startswith(f"{self.prefix}/latest/{self.zid}/"):
                continue
            n += 1
            data = r.ok.payload.to_bytes()
            if str(r.ok.key_expr).endswith("/alive"):
                with contextlib.suppress(ValueError, TypeError):
                    heard[str(r.ok.key_expr)] = {int(a) for a in json.loads(data)}
                continue
            if str(r.ok.key_expr).endswith("/clock"):
                with contextlib.suppress(ValueError, KeyError, TypeError):
                    doc = json.loads(data)
                    if self.mission_start is None:
                        self.mission_start = float(doc["mission_start"])
                        self.speedup = float(doc["speedup"])
                continue
            self._deliver(data, r.ok.attachment)
        with self._lock:
            self._reported_alive = set().union(*heard.values()) if heard else set()
            self._heard_by = list(heard.values())
        return n

    def every_agent_hears(self, agents: set[int]) -> bool:
        """Whether, at the last :meth:`catch_up`, as many peer sessions as `agents`
        each heard all of `agents` alive (itself included): their claims then reach
        each other. A session can hear the ground station's before it hears another
        agent's (its link to that one still being set up)."""
        with self._lock:
            sets = list(self._heard_by)
        return sum(1 for s in sets if agents <= s) >= len(agents)

    def close(self) -> None:
        """Leave the swarm (peers see this agent's liveliness token go)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.session.close()

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ Zenoh callbacks
    def _on_sample(self, sample) -> None:
        origin = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if self._closed:
                return
            if origin in self._blocked or (self.loss and self._rng.random() < self.loss):
                self.dropped += 1
                return
        data = sample.payload.to_bytes()
        if self.latency_s:
            att = sample.attachment
            stamp = None if att is None else att.to_bytes()
            timer = threading.Timer(self.latency_s, self._deliver, (data, stamp))
            timer.daemon = True
            timer.start()
            return
        self._deliver(data, sample.attachment)

    def _deliver(self, data: bytes, stamp) -> None:
        if stamp is not None:
            raw = stamp if isinstance(stamp, bytes) else stamp.to_bytes()
            try:
                # Before the subscribers: a claim made on this news is stamped after it.
                self.clock.see(int(raw))
            except ValueError:
                pass
        try:
            msg = decode(data)
        except ValueError:
            return  # not ours (another program on the same key): ignored, as any noise
        self._keep(msg)
        with self._lock:
            self.received += 1
            targets = list(self._subscribers)
        for receive in targets:
            receive(data)

    def _keep(self, msg) -> None:
        with self._lock:
            if isinstance(msg, PeerState):
                old = self._latest.get(msg.agent)
                if old is None or msg.seq > old.seq:
                    self._latest[msg.agent] = msg
            else:
                for t in msg:
                    self._tasks.setdefault(t.id, t)

    def _on_query(self, query) -> None:
        with self._lock:
            states = list(self._latest.values())
            tasks = list(self._tasks.values())
            stamp = str(self.clock.value).encode()
            alive = sorted(self._alive)
        base = f"{self.prefix}/latest/{self.zid}"
        query.reply(f"{base}/alive", json.dumps(alive).encode())
        for s in states:
            query.reply(f"{base}/state/{s.agent}", encode(s), attachment=stamp)
        if tasks:
            query.reply(f"{base}/tasks", encode(tasks), attachment=stamp)
        if self.mission_start is not None:
            clock = json.dumps({"mission_start": self.mission_start, "speedup": self.speedup})
            clock = clock.encode()
            query.reply(f"{base}/clock", clock)

    def _on_liveliness(self, sample) -> None:
        try:
            agent = int(str(sample.key_expr).rsplit("/", 1)[-1])
        except ValueError:
            return
        gone = sample.kind == self._zenoh.SampleKind.DELETE
        with self._lock:
            if self._closed:
                return
            (self._alive.discard if gone else self._alive.add)(agent)
        for callback in list(self._lost if gone else self._back):
            callback(agent)
