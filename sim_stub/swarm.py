"""A swarm of stub vehicles served by one background thread.

One thread runs a ``selectors`` loop over every vehicle's UDP socket plus one
timer queue (latency) and a fixed-rate tick (default 20 Hz wall-clock) that
advances all vehicles, so a hundred vehicles share one core. The public face is
:class:`Swarm` (see the package docstring for a tour) and :class:`VehicleHandle`
for run-time fault injection and introspection of one vehicle.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import random
import selectors
import socket
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence

from sim_stub.config import VehicleConfig
from sim_stub.flavour import flavour_named
from sim_stub.flight import LocalFrame
from sim_stub.link import Link, LinkFaults
from sim_stub.vehicle import Vehicle, VehicleState

__all__ = ["DEFAULT_HOME", "Swarm", "VehicleHandle", "free_udp_ports"]

log = logging.getLogger(__name__)

# PX4 SITL's default home (Zurich), a familiar place for anyone who ran SITL.
DEFAULT_HOME = (47.397742, 8.545594)
DEFAULT_HOME_ALT_M = 488.0
LOOPBACK = "127.0.0.1"


def free_udp_ports(n: int) -> list[int]:
    """`n` distinct UDP ports on 127.0.0.1 that are free right now.

    All are held open together while picking so they are distinct; another
    process can still take one before the client binds it (unlikely on loopback
    with ephemeral ports).
    """
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((LOOPBACK, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _check_probability(name: str, p: float) -> float:
    if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
    return float(p)


class VehicleHandle:
    """Run-time control and introspection of one vehicle of a running swarm.

    Every method is thread-safe (it takes the swarm's lock).
    """

    def __init__(self, swarm: Swarm, vehicle: Vehicle) -> None:
        self._swarm = swarm
        self._v = vehicle

    @property
    def sysid(self) -> int:
        return self._v.sysid

    @property
    def port(self) -> int:
        """The UDP port the vehicle sends to (the client listens there)."""
        return self._v.link.target[1]

    @property
    def address(self) -> tuple[str, int]:
        """The vehicle's own UDP address (where its datagrams come from)."""
        return self._v.link.sock.getsockname()

    @property
    def locked_peer(self) -> tuple[str, int] | None:
        """PX4 flavour: the one address the vehicle sends to, once one talked to it."""
        with self._swarm._lock:
            return self._v.link.locked_peer

    @property
    def url(self) -> str:
        """pymavlink connection string for a client: ``udpin:127.0.0.1:PORT``."""
        return f"udpin:{LOOPBACK}:{self.port}"

    @property
    def mavsdk_url(self) -> str:
        """MAVSDK connection URL: ``udpin://127.0.0.1:PORT``."""
        return f"udpin://{LOOPBACK}:{self.port}"

    def state(self) -> VehicleState:
        """A consistent snapshot of the vehicle (position, battery, mission, ...)."""
        with self._swarm._lock:
            return self._v.state()

    def statustexts(self) -> list[str]:
        """The last STATUSTEXTs the vehicle sent, oldest first."""
        with self._swarm._lock:
            return [text for _, _, text in self._v.texts]

    def link_stats(self) -> dict[str, int]:
        """Datagrams sent, received, lost each way and corrupted on this link."""
        with self._swarm._lock:
            lk = self._v.link
            return {
                "sent": lk.sent,
                "received": lk.received,
                "lost_out": lk.lost_out,
                "lost_in": lk.lost_in,
                "corrupted": lk.corrupted,
            }

    # Faults ------------------------------------------------------------------------

    def set_link(
        self,
        *,
        loss: float | None = None,
        loss_in: float | None = None,
        loss_out: float | None = None,
        latency_ms: float | None = None,
        garbage: float | None = None,
        drop_out: frozenset[int] | None = None,
    ) -> None:
        """Change this link's faults; `loss` sets both directions at once;
        `drop_out` the MAVLink message ids the vehicle never sends."""
        with self._swarm._lock:
            f = self._v.link.faults
            new = LinkFaults(
                loss_in=f.loss_in if loss_in is None else loss_in,
                loss_out=f.loss_out if loss_out is None else loss_out,
                latency_ms=f.latency_ms if latency_ms is None else latency_ms,
                garbage=f.garbage if garbage is None else garbage,
                silent=f.silent,
                drop_out=f.drop_out if drop_out is None else frozenset(drop_out),
            )
            if loss is not None:
                new.loss_in = new.loss_out = _check_probability("loss", loss)
            new.validate()
            self._v.link.faults = new

    def go_silent(self, after_s: float | None = None, *, back_after_s: float | None = None) -> None:
        """Lose the link now, or after `after_s` more simulated seconds; with
        `back_after_s`, it talks again that many simulated seconds from now."""
        with self._swarm._lock:
            for name, v in (("after_s", after_s), ("back_after_s", back_after_s)):
                if v is not None and not (math.isfinite(v) and v >= 0):
                    raise ValueError(f"{name} must be >= 0, got {v!r}")
            if back_after_s is not None and back_after_s <= (after_s or 0.0):
                raise ValueError(
                    f"back_after_s ({back_after_s:g}) must be after after_s ({after_s or 0:g})"
                )
            now = self._v.flight.sim_time
            if after_s is None:
                self._v.link.faults.silent = True
                self._v.dropout_at_sim = None
            else:
                self._v.dropout_at_sim = now + after_s
            self._v.resume_at_sim = None if back_after_s is None else now + back_after_s

    def resume(self) -> None:
        """Bring a silent link back."""
        with self._swarm._lock:
            self._v.link.faults.silent = False
            self._v.dropout_at_sim = None

    def refuse_uploads(self, refuse: bool = True) -> None:
        """Answer every MISSION_COUNT (and MISSION_CLEAR_ALL) with MAV_MISSION_DENIED."""
        with self._swarm._lock:
            self._v.missions.refuse_uploads = bool(refuse)

    def set_battery(self, fraction: float) -> None:
        """Force the state of charge (e.g. 0.02 to provoke the failsafe)."""
        with self._swarm._lock:
            self._v.flight.battery.set_remaining(fraction)

    def set_payload(self, kits: int) -> None:
        """Set the number of survival kits on board."""
        if kits < 0:
            raise ValueError(f"payload must be >= 0, got {kits}")
        with self._swarm._lock:
            self._v.flight.payload = int(kits)

    def refill(self) -> None:
        """A fresh battery and a full payload now, as a turnaround at the depot gives.

        The way to refill an ArduPilot vehicle without MAV_CMD_BATTERY_RESET and a
        DO_GRIPPER grab (it never refills by itself).
        """
        with self._swarm._lock:
            self._v.flight.refill()


class Swarm:
    """N stub vehicles on loopback, served by one background thread.

    Parameters
    ----------
    n : int
        Number of vehicles; system ids 1..n.
    base_port : int
        0 (default): pick n free UDP ports. Otherwise vehicle with system id k
        sends to ``base_port + k - 1`` (PX4 SITL: 14540, 14541, ...).
    autopilot : {"px4", "ardupilot"}
        Wire flavour of every vehicle.
    speedup : float
        Simulated seconds per wall-clock second, in [1, 1000].
    home : (lat, lon) or sequence of them
        Home of every vehicle, or one per vehicle.
    home_alt_m : float
        Home altitude AMSL.
    spacing_m : float
        Vehicles with a shared home are placed this far apart east-west.
    loss, loss_in, loss_out : float
        Packet loss probability (both directions, or per direction).
    latency_ms : float
        Added one-way latency.
    garbage : float
        Probability that an outgoing datagram is corrupted.
    dropouts : mapping sysid -> seconds
        Vehicles that go silent after that many simulated seconds.
    returns : mapping sysid -> seconds
        Dropped vehicles whose link comes back at that simulated second (after
        their dropout); the others stay silent.
    config : VehicleConfig or sequence of them
        Airframe settings for all vehicles, or one per vehicle.
    seed : int
        Seed of the loss/corruption generators (vehicle k uses seed * 1000 + k).
    tick_hz : float
        Rate at which the flight of every vehicle advances (wall-clock).
    signing_key : bytes, optional
        ArduPilot flavour: a MAVLink 2 signing key every vehicle holds from boot
        (:mod:`sim_stub.signing`); without it they are keyed by SETUP_SIGNING.
    """

    def __init__(
        self,
        n: int = 1,
        *,
        base_port: int = 0,
        autopilot: str = "px4",
        speedup: float = 1.0,
        home: tuple[float, float] | Sequence[tuple[float, float]] = DEFAULT_HOME,
        home_alt_m: float = DEFAULT_HOME_ALT_M,
        spacing_m: float = 0.0,
        loss: float = 0.0,
        loss_in: float | None = None,
        loss_out: float | None = None,
        latency_ms: float = 0.0,
        garbage: float = 0.0,
        dropouts: Mapping[int, float] | None = None,
        returns: Mapping[int, float] | None = None,
        config: VehicleConfig | Sequence[VehicleConfig] | None = None,
        seed: int = 0,
        tick_hz: float = 20.0,
        signing_key: bytes | None = None,
    ) -> None:
        if not isinstance(n, int) or not 1 <= n <= 250:
            raise ValueError(f"n (vehicles) must be an integer in [1, 250], got {n!r}")
        if not isinstance(base_port, int) or not (
            base_port == 0 or 1024 <= base_port <= 65535 - n + 1
        ):
            raise ValueError(
                f"base_port must be 0 (free ports) or in [1024, {65536 - n}], got {base_port!r}"
            )
        if not (isinstance(speedup, int | float) and 1.0 <= speedup <= 1000.0):
            raise ValueError(f"speedup must be in [1, 1000], got {speedup!r}")
        if not (isinstance(tick_hz, int | float) and 1.0 <= tick_hz <= 200.0):
            raise ValueError(f"tick_hz must be in [1, 200], got {tick_hz!r}")
        if not math.isfinite(home_alt_m):
            raise ValueError(f"home_alt_m must be finite, got {home_alt_m!r}")
        if not (math.isfinite(spacing_m) and spacing_m >= 0):
            raise ValueError(f"spacing_m must be >= 0, got {spacing_m!r}")
        flavour = flavour_named(autopilot)
        if signing_key is not None:
            if len(signing_key) != 32 or not any(signing_key):
                raise ValueError("signing_key must be 32 bytes, not all zero")
            if not flavour.signing:
                raise ValueError(
                    f"the {flavour.name} stub has no MAVLink signing, as its SITL has none"
                )
        homes = self._homes(home, n, spacing_m)
        configs = self._configs(config, n)
        loss = _check_probability("loss", loss)
        faults = LinkFaults(
            loss_in=loss if loss_in is None else loss_in,
            loss_out=loss if loss_out is None else loss_out,
            latency_ms=latency_ms,
            garbage=garbage,
        )
        dropouts = dict(dropouts or {})
        for sysid, after in dropouts.items():
            if not 1 <= int(sysid) <= n:
                raise ValueError(f"dropout: vehicle {sysid} is not in 1..{n}")
            if not (math.isfinite(after) and after >= 0):
                raise ValueError(f"dropout: seconds for vehicle {sysid} must be >= 0")
        returns = dict(returns or {})
        for sysid, back in returns.items():
            if sysid not in dropouts:
                raise ValueError(f"return: vehicle {sysid} has no dropout to come back from")
            if not (math.isfinite(back) and back > dropouts[sysid]):
                raise ValueError(
                    f"return: vehicle {sysid} must come back after its dropout "
                    f"({dropouts[sysid]:g} s), got {back:g} s"
                )

        self.n = n
        self.autopilot = flavour.name
        self.speedup = float(speedup)
        self.seed = seed
        self.tick_hz = float(tick_hz)
        self._lock = threading.RLock()
        self._timers: list[tuple[float, int, Callable[[float], None]]] = []
        self._timer_seq = itertools.count()
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread: threading.Thread | None = None
        self._stopping = False
        self.errors = 0
        now = time.monotonic()
        self._vehicles: list[Vehicle] = []
        socks: list[socket.socket] = []
        try:
            for _ in range(n):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                sock.bind((LOOPBACK, 0))
                sock.setblocking(False)
            # Picked while the vehicles' own sockets are bound, so none of them is a target.
            ports = free_udp_ports(n) if base_port == 0 else [base_port + k for k in range(n)]
            for k, sock in enumerate(socks):
                sysid = k + 1
                v = Vehicle(
                    sysid,
                    flavour,
                    configs[k],
                    (*homes[k], home_alt_m),
                    speedup,
                    now,
                    signing_key=signing_key,
                )
                rng = random.Random(seed * 1000 + sysid)
                v.link = Link(
                    sock,
                    (LOOPBACK, ports[k]),
                    rng,
                    self._schedule,
                    v.on_datagram,
                    LinkFaults(**vars(faults)),
                    lock_first_peer=flavour.locks_first_peer,
                )
                if sysid in dropouts:
                    v.dropout_at_sim = float(dropouts[sysid])
                if sysid in returns:
                    v.resume_at_sim = float(returns[sysid])
                self._sel.register(sock, selectors.EVENT_READ, v)
                self._vehicles.append(v)
        except BaseException:
            for sock in socks:
                sock.close()
            self._close()
            raise
        self._handles = [VehicleHandle(self, v) for v in self._vehicles]

    @staticmethod
    def _homes(home, n: int, spacing_m: float) -> list[tuple[float, float]]:
        if len(home) == 2 and all(isinstance(x, int | float) for x in home):
            lat, lon = float(home[0]), float(home[1])
            _check_lat_lon(lat, lon, "home")
            frame = LocalFrame(lat, lon)
            return [frame.to_latlon(0.0, k * spacing_m) for k in range(n)]
        homes = [tuple(map(float, h)) for h in home]
        if len(homes) != n:
            raise ValueError(f"home: {len(homes)} positions given for {n} vehicles")
        for k, (lat, lon) in enumerate(homes):
            _check_lat_lon(lat, lon, f"home of vehicle {k + 1}")
        return homes

    @staticmethod
    def _configs(config, n: int) -> list[VehicleConfig]:
        if config is None:
            return [VehicleConfig()] * n
        if isinstance(config, VehicleConfig):
            return [config] * n
        configs = list(config)
        if len(configs) != n or not all(isinstance(c, VehicleConfig) for c in configs):
            raise ValueError(f"config: need one VehicleConfig or {n} of them")
        return configs

    # Life cycle ----------------------------------------------------------------------

    def start(self) -> Swarm:
        """Start serving in a background thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="sim_stub", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every socket (idempotent)."""
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._close()

    def _close(self) -> None:
        with contextlib.suppress(Exception):
            self._sel.close()
        for v in getattr(self, "_vehicles", []):
            if v.link is not None:
                v.link.sock.close()
        for s in (self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> Swarm:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stopping

    # Directory -----------------------------------------------------------------------

    @property
    def sysids(self) -> list[int]:
        return [v.sysid for v in self._vehicles]

    @property
    def endpoints(self) -> list[tuple[int, str]]:
        """(sysid, ``"udpin:127.0.0.1:PORT"``) per vehicle, for pymavlink clients."""
        return [(h.sysid, h.url) for h in self._handles]

    @property
    def mavsdk_endpoints(self) -> list[tuple[int, str]]:
        """(sysid, ``"udpin://127.0.0.1:PORT"``) per vehicle, for MAVSDK."""
        return [(h.sysid, h.mavsdk_url) for h in self._handles]

    @property
    def ports(self) -> dict[int, int]:
        return {h.sysid: h.port for h in self._handles}

    def vehicle(self, sysid: int) -> VehicleHandle:
        """The handle of the vehicle with system id `sysid`."""
        if not 1 <= sysid <= self.n:
            raise ValueError(f"no vehicle {sysid}: system ids are 1..{self.n}")
        return self._handles[sysid - 1]

    def __iter__(self):
        return iter(self._handles)

    def state(self, sysid: int) -> VehicleState:
        return self.vehicle(sysid).state()

    def states(self) -> list[VehicleState]:
        with self._lock:
            return [v.state() for v in self._vehicles]

    def wait_until(
        self, predicate: Callable[[Swarm], bool], timeout: float, poll: float = 0.02
    ) -> bool:
        """Poll `predicate(self)` until true or `timeout` wall seconds pass."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate(self):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll)

    def set_link(self, sysids: Iterable[int] | None = None, **faults) -> None:
        """`VehicleHandle.set_link` on several vehicles (all by default)."""
        for sysid in self.sysids if sysids is None else sysids:
            self.vehicle(sysid).set_link(**faults)

    # Loop ----------------------------------------------------------------------------

    def _schedule(self, due: float, fn: Callable[[float], None]) -> None:
        heapq.heappush(self._timers, (due, next(self._timer_seq), fn))

    def _run(self) -> None:
        period = 1.0 / self.tick_hz
        next_tick = time.monotonic()
        while not self._stopping:
            now = time.monotonic()
            wake = next_tick
            if self._timers and self._timers[0][0] < wake:
                wake = self._timers[0][0]
            try:
                ready = self._sel.select(max(0.0, wake - now))
            except (OSError, ValueError):
                if self._stopping:
                    return
                ready = []
            if self._stopping:
                return
            with self._lock:
                now = time.monotonic()
                for key, _ in ready:
                    if key.data is None:
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(64)
                        continue
                    self._guard(key.data.link.drain, now)
                while self._timers and self._timers[0][0] <= now:
                    _, _, fn = heapq.heappop(self._timers)
                    self._guard(fn, now)
                if now >= next_tick:
                    for v in self._vehicles:
                        self._guard(v.tick, now)
                    next_tick += period
                    if next_tick < now:
                        next_tick = now + period  # fell behind: skip, do not burst

    def _guard(self, fn: Callable[[float], None], now: float) -> None:
        try:
            fn(now)
        except Exception:
            # One vehicle's bug must not stop the others.
            self.errors += 1
            log.exception("sim_stub: error in the vehicle loop")


def _check_lat_lon(lat: float, lon: float, where: str) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"{where}: latitude {lat} is outside [-90, 90]")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"{where}: longitude {lon} is outside [-180, 180]")
