"""One agent per vehicle: decision points, its own view, missions up, deliveries in.

An :class:`Agent` is the Dec-MRTA robot of Ghassemi, DePauw & Chowdhury
(Sec. III, Algorithm 1) bound to one MAVLink vehicle. At each of its decision
points it runs the allocator on what it would have on board, and nothing else:

- its own vehicle's telemetry: position, battery -> ``l^r`` (the bridge's
  :class:`~uav_bridge.battery.RangeModel`), and the payload it counts itself
  (kits released at reached release items; full again after a refill);
- its peers' last shared :class:`~uav_bridge.peers.PeerState` (next-free
  position, time, range, payload, claim) and the tasks announced, as its own
  :class:`~uav_bridge.peers.PeerView` received them.

Decision points:

- a *lead time* before reaching its task A (``AgentConfig.lead_min`` mission
  minutes; 0 turns it off): when the remaining distance to A over the planning
  speed drops to ``lead_min``, the agent decides once its next task B on its
  *predicted* next-free state (at A, free at now + ETA + service time, range
  ``l^r`` minus the distance left to A, one kit less) -- the state the paper's
  robots decide on. A itself is not a candidate. If it finds B it claims B as
  its next task (:attr:`~uav_bridge.peers.PeerState.next_claim`), publishes its
  next-free state after B and uploads one mission [A, release, B, release,
  depot, land], so the vehicle flies on over A without stopping; at A's release
  B becomes its task with no upload, and B's lead point repeats this. If it
  finds none, A's release is a decision point as before;
- the release item of its task reached (MISSION_ITEM_REACHED), unless the
  next task is already on board;
- back at the depot and refilled; news while idle at the depot (new tasks, a
  peer's claim, delivery or loss).

A decision is uploaded as a mission
(:func:`~uav_bridge.mission_items.build_mission`: to the victim, release, back
to the depot and land) and started. A mission that is not the next task needs
no upload: the current one already ends at the depot (unless it still goes on
to a next task given up since; then the depot mission is uploaded).

Every mission given in flight takes over the same way on both autopilots
(:mod:`uav_bridge.takeover`): the vehicle is first diverted towards the new
mission's first target in its guided mode (DO_REPOSITION: ArduPilot GUIDED, PX4
AUTO.LOITER), which stops the old mission, so no item of either mission runs
while the new one goes up and is verified; then it is started at an explicit
item. The release of A can still come between the decision and the divert, and
its report may arrive while the new mission goes up: any report before the new
mission is started belongs to the old one. That report is the vehicle's and is
taken as A's delivery, and the new mission is started at B's waypoint instead
of A's. A release reported over A after that is counted as a double release, never
as a second delivery.

A task counts as delivered only when the vehicle reports its release item
reached: MISSION_ITEM_REACHED of the release item, or, when that one message is
lost on a lossy link, MISSION_ITEM_REACHED of a later item (items run in order)
or MISSION_CURRENT moving past the release item after it was seen at or before
it in the same mission (the count of each kind is kept). Reports received
before the new mission's upload was acknowledged belong to the old mission and
are ignored. A vehicle whose heartbeat stops is *lost*: its
agent hands its task back (publishes no claim, status lost) and its peers plan
without it; if it comes back it is sent home (RTL) and rejoins after a refill.
A vehicle that refuses a mission is reported and *retired*: its task goes back.
"""

from __future__ import annotations

import collections
import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from allocator import IncentiveParams, Robots, Tasks, feasible_row
from mission.domain import HORIZON_MIN, PAYLOAD, SPEED_KM_PER_MIN
from mission.methods import make_method
from mission.metrics import Stop
from uav_bridge.delivery import GRIPPER_RELEASED, ReleaseWatch
from uav_bridge.mission_items import FlightProfile, Mission, build_mission
from uav_bridge.naming import about_vehicle, error_text, without_vehicle
from uav_bridge.old_progress import old_current
from uav_bridge.peers import ACTIVE, LOST, RETIRED, PeerBus, PeerState, PeerView, beaten
from uav_bridge.takeover import take_over
from uav_bridge.turnaround import SWAP_MODES, turn_around

__all__ = ["Agent", "AgentConfig", "MissionClock"]

#: Wall seconds before a vehicle whose pre-arm checks refused is tried again.
ARM_RETRY_S = 5.0


class MissionClock:
    """Mission minutes since the start, running `speedup` times faster than the wall clock
    (1 for real vehicles; the stub's speedup when it runs faster)."""

    def __init__(self, speedup: float = 1.0, start: float | None = None) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.speedup = float(speedup)
        self.start = time.monotonic() if start is None else start

    def now_min(self) -> float:
        return (time.monotonic() - self.start) * self.speedup / 60.0

    def wall_s(self, minutes: float) -> float:
        """Wall-clock seconds that `minutes` of mission time take."""
        return minutes * 60.0 / self.speedup


@dataclass(frozen=True)
class AgentConfig:
    """How an agent plans and flies.

    Parameters
    ----------
    speed_km_min : float
        Cruise speed used for planning (40 km/h).
    capacity : int
        Kits after a refill, Q.
    params : IncentiveParams
        Eq. (1) parameters (epsilon, alpha, service time).
    horizon_min : float
        End of the mission; deadlines are capped there.
    turnaround_min : float
        Mission minutes on the ground at the depot before the battery is swapped
        and the payload counts as refilled.
    method : str
        ``"dec"`` (Dec-MRTA) or another decentralized method of :mod:`mission.methods`.
    profile : FlightProfile
        Altitudes of the missions.
    depot_radius_km : float
        Landed within this distance of the depot counts as home.
    beat_s : float
        Wall seconds between re-publications of an unchanged state.
    peer_timeout_s : float
        A peer not heard from for this long counts as lost.
    confirm_by_progress : bool
        Also accept MISSION_CURRENT moving past the release item (lossy links).
    seed : int
        Seed of the method's random choices.
    lead_min : float
        Mission minutes before reaching its task at which an agent decides its
        next one (0: at the release, as the paper's robots on arrival), plus
        the time its slowest recent upload took, so that the next mission is on
        board that long before the release.
    start_grace_s : float
        Wall seconds a vehicle with a mission may sit on the ground at the
        depot (a start from the ground takes off sooner); after that its mission
        did not take off, its tasks go back and it counts as home.
    battery_swap : {"command", "wait", "confirm"}
        How the battery comes back at the depot (:mod:`uav_bridge.turnaround`).
    swap_confirmed : callable, optional
        With ``"confirm"``: ``swap_confirmed(vehicle_id)`` is True once the operator
        confirmed the swap (:class:`~uav_bridge.turnaround.OperatorConfirmations`).
    """

    speed_km_min: float = SPEED_KM_PER_MIN
    capacity: int = PAYLOAD
    params: IncentiveParams = field(default_factory=lambda: IncentiveParams(alpha=HORIZON_MIN))
    horizon_min: float = HORIZON_MIN
    turnaround_min: float = 0.0
    method: str = "dec"
    profile: FlightProfile = field(default_factory=FlightProfile)
    depot_radius_km: float = 0.06
    beat_s: float = 1.0
    peer_timeout_s: float = 5.0
    confirm_by_progress: bool = True
    seed: int = 0
    lead_min: float = 0.0
    start_grace_s: float = 5.0
    battery_swap: str = "command"
    swap_confirmed: Callable[[int], bool] | None = None

    def __post_init__(self) -> None:
        if self.battery_swap not in SWAP_MODES:
            raise ValueError(f"battery_swap must be one of {SWAP_MODES}, got {self.battery_swap!r}")
        if not (math.isfinite(self.lead_min) and self.lead_min >= 0):
            raise ValueError(f"lead_min must be a number of minutes >= 0, got {self.lead_min}")


@dataclass
class _Flight:
    """The mission the vehicle flies now, and what it is for.

    `task` is the task whose release is awaited (`watch` gathers the vehicle's
    reports of it, from `since`, when the mission took over); `next_task` the
    one after it in the same mission (decided at the lead point). `stale` marks a mission
    that goes on to a next task given up since. `skipped` holds the seqs of a
    delivered task's items the vehicle was started past (a release reported
    there is a double release).
    """

    mission: Mission
    task: int | None
    earliest_release_min: float
    since: float
    watch: ReleaseWatch | None = None
    confirmed: bool = False
    airborne_seen: bool = False
    next_task: int | None = None
    lead_tried: bool = False
    stale: bool = False
    skipped: frozenset[int] = frozenset()

    @property
    def release(self) -> int:
        return self.mission.release_of(self.task)

    def watch_task(self, since: float, by_progress: bool) -> None:
        """Start watching for the release of :attr:`task`, on reports from `since`."""
        if self.task is None:
            self.watch = None
            return
        rel = self.release
        self.watch = ReleaseWatch(rel - 1, rel, since, by_progress)


class Agent:
    """The Dec-MRTA agent of one vehicle (see the module docs).

    Parameters
    ----------
    vehicle : uav_bridge.Vehicle
    bus : PeerBus
        Where it publishes its state and receives its peers' and the task notices.
    frame : mission.geodesy.LocalFrame
        Depot-centred frame; ``frame.origin_km`` is the depot.
    clock : MissionClock
    config : AgentConfig

    Attributes (read by the ground station for display and the summary)
    ----------
    state : str
        ``starting``, ``idle``, ``to_task``, ``returning``, ``lost``, ``retired``, ``stopped``.
    task : int or None
        Task flown to.
    next_task : int or None
        Task to fly to after `task`, already in the mission on board.
    payload : int
    stops : list of mission.metrics.Stop
    decision_ms : list of float
        Allocator compute time of each decision.
    point_to_ack_ms : list of float
        Decision point (event noticed) -> mission upload acknowledged and verified.
    track : list of (minute, x_km, y_km)
    events : list of str
    rejections : list of str
    confirmations : dict
        Deliveries confirmed by ``item_reached`` and by ``progress``.
    conflicts : int
        Release items reached for tasks a peer had already delivered.
    lead_decisions : int
        Next tasks decided at the lead point and put on board.
    release_gaps_s : list of float
        Per delivery followed by another task: mission seconds from the release
        reached to the mission to that task started (0 when it was on board).
    lead_races : int
        Releases reached while the mission with the next task was uploaded.
    double_releases : int
        Release items reported over a task already delivered by this vehicle.
    """

    def __init__(self, vehicle, bus: PeerBus, frame, clock: MissionClock, config: AgentConfig):
        self.vehicle = vehicle
        self.id = int(vehicle.sysid)
        self.bus = bus
        self.frame = frame
        self.depot = np.asarray(frame.origin_km, dtype=float)
        self.clock = clock
        self.cfg = config
        self.method = make_method(config.method)
        self.method.start(None, 0, config.seed * 1000 + self.id)  # type: ignore[arg-type]
        self.view = PeerView(self.id, peer_timeout_s=config.peer_timeout_s)
        bus.subscribe(self.view.receive)
        self._wake = threading.Event()
        self.view.on_change(self._wake.set)
        # (kind, value, perf time): "reached" seq, "text" STATUSTEXT
        self._reached: queue.Queue[tuple[str, object, float]] = queue.Queue()
        self._inbox: list[tuple[str, object, float]] = []
        vehicle.on_item_reached(self._on_reached)
        vehicle.on_statustext(self._on_text)
        self._stop = threading.Event()
        self._pub_lock = threading.RLock()
        self._thread = threading.Thread(target=self._run, name=f"agent {self.id}", daemon=True)

        self.state = "starting"
        self.status = ACTIVE
        self.task: int | None = None
        self.claim_stamp = 0
        self.next_task: int | None = None
        self.next_stamp = 0
        self.payload = config.capacity
        self.delivered: list[tuple[int, float]] = []
        self.flight: _Flight | None = None
        self.stops: list[Stop] = []
        self.decision_ms: list[float] = []
        self.point_to_ack_ms: list[float] = []
        self.track: list[tuple[float, float, float]] = []
        self.km = 0.0
        self._km_at_stop = 0.0
        self._min_at_stop = 0.0
        self.events: list[str] = []
        self.rejections: list[str] = []
        self.confirmations = {"item_reached": 0, "gripper": 0, "later_item": 0, "progress": 0}
        self.conflicts = 0
        self.yields = 0
        self.lead_decisions = 0
        self.release_gaps_s: list[float] = []
        self.lead_races = 0
        self.double_releases = 0
        self.telemetry = None
        self._seq = 0
        self._next_free = (self.depot.copy(), 0.0, 0.0, config.capacity)
        self._last_beat = 0.0
        self._idle_version: tuple | None = None
        self._ground_since: float | None = None
        self._grounded_since: float | None = None
        self._upload_s: collections.deque[float] = collections.deque(maxlen=5)
        self._excluded: set[int] = set()
        self.error: BaseException | None = None
        self._retry_at = 0.0
        self._flown = False  # since the last turn-around

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Agent:
        self._thread.start()
        threading.Thread(target=self._beat_loop, name=f"beat {self.id}", daemon=True).start()
        return self

    def stop(self, *, send_home: bool = False) -> None:
        """Stop deciding; with `send_home`, an airborne vehicle is told to return (RTL)."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        if send_home and self.state in ("to_task", "returning"):
            with contextlib.suppress(Exception):
                self.vehicle.return_to_launch()
            self._log("sent home (RTL)")
        if self.state not in ("lost", "retired"):
            self.state = "stopped" if self.state != "idle" else "idle"

    @property
    def home(self) -> bool:
        """On the ground at the depot (or out of the mission: lost or retired, landed)."""
        t = self.telemetry
        if self.state == "lost":
            return True
        return t is not None and self._landed_at_depot(t)

    def _log(self, text: str) -> None:
        self.events.append(f"{self.clock.now_min():7.2f} min  vehicle {self.id}: {text}")

    def _on_reached(self, seq: int) -> None:
        # Reader thread: note the time the decision point arrived, wake the agent.
        self._reached.put(("reached", seq, time.perf_counter()))
        self._wake.set()

    def _on_text(self, text: str) -> None:
        if GRIPPER_RELEASED.match(text.strip()):
            self._reached.put(("text", text, time.perf_counter()))
            self._wake.set()

    def _minute_at(self, perf: float) -> float:
        """The mission minute of a ``time.perf_counter()`` reading in the past."""
        return self.clock.now_min() - (time.perf_counter() - perf) * self.clock.speedup / 60.0

    # ------------------------------------------------------------------ sharing
    def _publish(self) -> None:
        with self._pub_lock:
            self._publish_locked()

    def _beat_loop(self) -> None:
        # Its own thread: a long upload on a lossy link must not make peers think
        # this agent is gone.
        while not self._stop.wait(self.cfg.beat_s / 2):
            self._beat()

    def _publish_locked(self) -> None:
        pos, free, rng, pay = self._next_free
        self._seq += 1
        active = self.status == ACTIVE
        stamp = self.bus.publish(
            PeerState(
                agent=self.id,
                seq=self._seq,
                status=self.status,
                x_km=float(pos[0]),
                y_km=float(pos[1]),
                free_min=float(free),
                range_km=float(rng),
                payload=int(pay),
                claim=self.task if active else None,
                claim_stamp=self.claim_stamp,
                delivered=tuple(self.delivered),
                next_claim=self.next_task if active else None,
                next_claim_stamp=self.next_stamp,
            )
        )
        if self.task is not None and self.claim_stamp == 0:
            self.claim_stamp = stamp
        if self.next_task is not None and self.next_stamp == 0:
            self.next_stamp = stamp
        self._last_beat = time.monotonic()

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._wake.wait(0.05)
                self._wake.clear()
                if self._stop.is_set():
                    break
                self._step()
        except Exception as exc:  # reported by the ground station; never silent
            self.error = exc
            self._log(f"agent error: {error_text(self.id, exc)}")
            self.state = "retired"
            self.status = RETIRED
            with contextlib.suppress(Exception):
                self._publish()

    def _step(self) -> None:
        t = self.vehicle.telemetry
        self.telemetry = t
        now = self.clock.now_min()
        pos = t.position_km(self.frame)
        if pos is not None:
            self._track(now, pos)
        if self.state == "retired":
            self._beat()
            return
        if t.lost:
            if self.state != "lost":
                self._lose(now)
            self._beat()
            return
        if self.state == "lost":
            self._recover(t, now)
        self._take_reached(t, now)
        if self.state == "to_task":
            self._check_yield(t, now)
        if self.state == "to_task" and pos is not None:
            self._check_lead(t, now, pos)
        f = self.flight
        if f is not None and not f.airborne_seen:
            # Telemetry still says "landed" for a moment after a start from the ground.
            f.airborne_seen = t.landed_state not in (None, "on_ground")
        # A mission that never took the vehicle up: it had landed at the depot
        # before a slow (lossy) upload finished, and the mission, built for a
        # vehicle in the air, has no take-off; the start armed it on the ground.
        # Only a start from the ground leaves a flying vehicle there, and only
        # for a moment.
        if self.state in ("to_task", "returning") and self._on_ground_at_depot(t):
            if self._grounded_since is None:
                self._grounded_since = time.perf_counter()
        else:
            self._grounded_since = None
        grounded = (
            self._grounded_since is not None
            and time.perf_counter() - self._grounded_since > self.cfg.start_grace_s
        )
        landed = (f is None or f.airborne_seen) and self._landed_at_depot(t)
        if self.state in ("to_task", "returning") and (landed or grounded):
            if self.state == "to_task" and self.flight and not self.flight.confirmed:
                self._log(
                    (
                        "on the ground at the depot, mission not taking off,"
                        if grounded
                        else "landed"
                    )
                    + f" without a report of task {self.task} released; handed back"
                    + (f" with next task {self.next_task}" if self.next_task is not None else "")
                )
                self.task = self.next_task = None
            self.state = "idle"
            self.flight = None
            self._ground_since = now
            self._grounded_since = None
            self._next_free = (self.depot.copy(), now, 0.0, self.payload)
            self._publish()
        if self.state == "starting" and pos is not None and t.remaining_range_km is not None:
            self.state = "idle" if self._landed_at_depot(t) else "returning"
            self._ground_since = now
            if self.state == "returning":
                with contextlib.suppress(Exception):
                    self.vehicle.return_to_launch()
        if self.state == "idle":
            self._idle(t, now)
        self._beat()

    def _beat(self) -> None:
        if time.monotonic() - self._last_beat >= self.cfg.beat_s:
            self._publish()

    def _track(self, now: float, pos: tuple[float, float]) -> None:
        if self.track:
            _, x, y = self.track[-1]
            step = math.hypot(pos[0] - x, pos[1] - y)
            if step < 0.02:
                return
            self.km += step
        self.track.append((now, pos[0], pos[1]))

    def _landed_at_depot(self, t) -> bool:
        return not t.armed and self._on_ground_at_depot(t)

    def _on_ground_at_depot(self, t) -> bool:
        pos = t.position_km(self.frame)
        if pos is None or t.landed_state != "on_ground":
            return False
        return math.hypot(pos[0] - self.depot[0], pos[1] - self.depot[1]) <= (
            self.cfg.depot_radius_km
        )

    # ------------------------------------------------------------------ lost / back
    def _lose(self, now: float) -> None:
        self._log(
            "lost (no heartbeat)"
            + (f"; task {self.task} handed back" if self.task is not None else "")
            + (f"; next task {self.next_task} handed back" if self.next_task is not None else "")
        )
        self.state, self.status = "lost", LOST
        self.task = self.next_task = None
        self.flight = None
        self._publish()

    def _recover(self, t, now: float) -> None:
        self.status = ACTIVE
        if self._landed_at_depot(t):
            self.state = "idle"
            self._ground_since = now
            self._log("link back, at the depot")
        else:
            self.state = "returning"
            self._log("link back; sent home (RTL) to rejoin after a refill")
            with contextlib.suppress(Exception):
                self.vehicle.return_to_launch()
        self._next_free = (self.depot.copy(), now, 0.0, self.payload)
        self._publish()

    # ------------------------------------------------------------------ deliveries
    def _drain(self) -> None:
        while True:
            try:
                self._inbox.append(self._reached.get_nowait())
            except queue.Empty:
                return

    def _take_reached(self, t, now: float) -> None:
        self._drain()
        inbox, self._inbox = self._inbox, []
        trigger = None
        for kind, value, at in inbox:
            f = self.flight
            if f is None or at < f.since:
                continue  # nothing to confirm, or a report about the mission before
            if kind == "reached" and value in f.skipped and value in f.mission.release_seq:
                tid = f.mission.release_seq[value]
                self.double_releases += 1
                self._log(f"released again over task {tid} (already delivered): double release")
                continue
            # One report may settle both tasks of a mission (the first's report lost).
            while f.task is not None and not f.confirmed and f.watch is not None:
                w = f.watch
                if not (w.reached(value, at) if kind == "reached" else w.text(value, at)):
                    break
                trigger = at
                # Booked when the victim's waypoint was reached, if that was reported.
                self._deliver(t, self._minute_at(w.reached_at or at), w.how, at)
                if self.flight is not f:
                    break
        f = self.flight
        cur = t.mission_current
        if f is None or f.confirmed or f.watch is None or cur is None:
            return
        # The release cannot be past before half the flight there: an earlier
        # MISSION_CURRENT beyond it is the mission before still being reported.
        if cur <= f.release or now >= f.earliest_release_min:
            perf = time.perf_counter()
            if f.watch.current(cur, perf):
                self._deliver(t, now, "progress", trigger or perf)

    def _deliver(self, t, now: float, how: str, trigger: float, *, decide: bool = True) -> None:
        """The vehicle reported the current task's release: book it, then fly on.

        With a next task on board it becomes the task (no upload); otherwise,
        with `decide`, the agent decides (a decision point).
        """
        f = self.flight
        assert f is not None and f.task is not None
        tid = f.task
        f.confirmed = True
        self.confirmations[how] += 1
        self.payload = max(0, self.payload - 1)
        notice = self.view.snapshot()[2].get(tid)
        deadline = min(notice.deadline_min, self.cfg.horizon_min) if notice else math.inf
        by_peer = self.view.delivered().get(tid)
        conflict = by_peer is not None
        on_time = now <= deadline + 1e-9
        if conflict:
            self.conflicts += 1
            self._log(f"reached task {tid}, already delivered by vehicle {by_peer[0]} (conflict)")
        elif on_time:
            self.delivered.append((tid, now))
        else:
            self._log(f"reached task {tid} after its deadline ({now:.1f} > {deadline:g} min)")
        self._stop_here(t, now, tid, delivered=on_time and not conflict, conflict=conflict)
        if f.next_task is not None:
            self._promote(f, now, trigger)
            return
        self.task = None
        if decide:
            self._decide_and_fly(
                t, now, airborne=True, trigger=trigger, yielded=f.stale, after_release=True
            )

    def _promote(self, f: _Flight, now: float, trigger: float) -> None:
        # The next task is on board: the vehicle is already on its way.
        a, b = self._notice(f.task), self._notice(f.next_task)
        leg = math.hypot(b.x_km - a.x_km, b.y_km - a.y_km) if a and b else 0.0
        with self._pub_lock:
            self.task, self.claim_stamp = f.next_task, self.next_stamp
            self.next_task, self.next_stamp = None, 0
            f.task, f.next_task = self.task, None
            f.confirmed = f.lead_tried = False
            # The report that settled the task may settle the next one too.
            f.watch_task(max(trigger, f.since), self.cfg.confirm_by_progress)
            f.earliest_release_min = now + 0.5 * leg / self.cfg.speed_km_min
            self._publish()
        self.release_gaps_s.append(0.0)
        self._log(f"on to task {self.task}, on board since the lead point (no upload)")

    def _notice(self, tid):
        return None if tid is None else self.view.snapshot()[2].get(tid)

    def _stop_here(self, t, now: float, task, *, delivered: bool, conflict: bool) -> None:
        pos = t.position_km(self.frame) or (float("nan"), float("nan"))
        self.stops.append(
            Stop(
                task=task,
                depart_min=self._min_at_stop,
                arrive_min=now,
                x_km=float(pos[0]),
                y_km=float(pos[1]),
                km=self.km - self._km_at_stop,
                range_left_km=float(t.remaining_range_km or 0.0),
                payload=self.payload,
                delivered=delivered,
                conflict=conflict,
            )
        )
        self._km_at_stop, self._min_at_stop = self.km, now

    def _beaten(self, task: int, stamp: int, active) -> bool:
        return task in self.view.delivered() or beaten(task, (stamp, self.id), active) is not None

    def _check_yield(self, t, now: float) -> None:
        f = self.flight
        if self.task is None or f is None or f.confirmed:
            return
        active, _, _ = self.view.snapshot()
        if self.next_task is not None and self._beaten(self.next_task, self.next_stamp, active):
            self._log(f"yields its next task {self.next_task} to a peer's earlier claim")
            self.yields += 1
            self._excluded.add(self.next_task)
            with self._pub_lock:
                self.next_task, self.next_stamp = None, 0
                # The mission on board still goes on to it: at the release the
                # agent decides again and uploads something else, if it finds
                # no new next task before.
                f.next_task, f.stale, f.lead_tried = None, True, False
                self._next_free = self._free_after(self.task, t, now)
                self._publish()
        if self._beaten(self.task, self.claim_stamp, active):
            self._log(f"yields task {self.task} to a peer's earlier claim")
            self.yields += 1
            self._excluded.add(self.task)
            pos = t.position_km(self.frame)
            if self.next_task is not None and pos is not None:
                # Skip to the next task, from here: a fresh mission to it.
                b = self._notice(self.next_task)
                with self._pub_lock:
                    self.task, self.claim_stamp = self.next_task, self.next_stamp
                    self.next_task, self.next_stamp = None, 0
                    self._publish()
                self._fly(
                    self._mission_to([b], pos, airborne=True),
                    self.task,
                    now,
                    time.perf_counter(),
                    pos,
                    math.hypot(b.x_km - pos[0], b.y_km - pos[1]),
                )
                return
            self.task = self.next_task = None
            self._decide_and_fly(t, now, airborne=True, trigger=time.perf_counter(), yielded=True)

    def _free_after(self, tid, t, now: float):
        """Next-free state after the current task `tid`, flown from here."""
        pos = t.position_km(self.frame)
        n = self._notice(tid)
        if n is None or pos is None or t.remaining_range_km is None:
            return self._next_free
        return self._after((pos, now, float(t.remaining_range_km), self.payload), n)

    def _after(self, own: tuple, notice) -> tuple:
        """The next-free state (position, free time, range, payload) after flying
        from `own`, such a state, to `notice` and releasing a kit there."""
        pos, free, rng, payload = own
        d = math.hypot(notice.x_km - pos[0], notice.y_km - pos[1])
        return (
            np.array([notice.x_km, notice.y_km]),
            free + d / self.cfg.speed_km_min + self.cfg.params.service_time,
            rng - d,
            payload - 1,
        )

    # ------------------------------------------------------------------ at the depot
    def _idle(self, t, now: float) -> None:
        if time.monotonic() < self._retry_at:
            return
        since = self._ground_since if self._ground_since is not None else now
        if self.payload < self.cfg.capacity or self._flown:
            if now - since < self.cfg.turnaround_min - 1e-9:
                return
            ask = self.cfg.swap_confirmed
            if self.cfg.battery_swap == "confirm" and not (ask is not None and ask(self.id)):
                return  # the ground crew has not said the new pack is in yet
            what = turn_around(self.vehicle, self.cfg.battery_swap)
            self._flown = False
            self.payload = self.cfg.capacity
            t = self.telemetry = self.vehicle.telemetry
            self._stop_here(t, now, None, delivered=False, conflict=False)
            self._log(f"refilled at the depot: {what}")
            self._idle_version = None
        _, _, tasks = self.view.snapshot()
        released = sum(1 for n in tasks.values() if n.release_min <= now)
        version = (self.view.version, released, t.battery_fraction)
        if version == self._idle_version:
            return
        self._idle_version = version
        self._decide_and_fly(t, now, airborne=False, trigger=time.perf_counter())

    # ------------------------------------------------------------------ decisions
    def _view_now(
        self, t, now: float, own: tuple, exclude: set[int] = frozenset()
    ) -> tuple[Robots, Tasks, list]:
        """The allocator's input from this agent's view; `own` is its own row
        (position, free time, range, payload), `exclude` tasks it may not take."""
        active, _, notices = self.view.snapshot()
        taken = set(self.view.delivered()) | {tid for tid, _ in self.delivered} | self._excluded
        taken |= {tid for p in active for tid in p.claims()}
        taken |= set(exclude)
        open_ = [
            n
            for n in notices.values()
            if n.id not in taken
            and n.release_min <= now
            and min(n.deadline_min, self.cfg.horizon_min) >= now
        ]
        rows = [(*own, self.id)]
        rows += [
            ((p.x_km, p.y_km), max(p.free_min, now), p.range_km, p.payload, p.agent) for p in active
        ]
        robots = Robots(
            np.array([r[0] for r in rows], dtype=float).reshape(-1, 2),
            np.array([r[1] for r in rows], dtype=float),
            np.array([r[2] for r in rows], dtype=float),
            np.array([r[3] for r in rows], dtype=np.int64),
            self.cfg.speed_km_min,
            self.depot,
            np.array([r[4] for r in rows], dtype=np.int64),
        )
        tasks = Tasks(
            np.array([[n.x_km, n.y_km] for n in open_], dtype=float).reshape(-1, 2),
            np.array([min(n.deadline_min, self.cfg.horizon_min) for n in open_], dtype=float),
            np.array([n.id for n in open_], dtype=np.int64),
        )
        return robots, tasks, open_

    def _choose(self, t, now: float, own: tuple, exclude: set[int] = frozenset()):
        robots, tasks, open_ = self._view_now(t, now, own, exclude)
        c0 = time.perf_counter()
        choice = None
        if len(tasks) and feasible_row(robots, 0, tasks, self.cfg.params).any():
            choice = self.method.decide(self.id, robots, tasks, self.cfg.params)
        self.decision_ms.append((time.perf_counter() - c0) * 1e3)
        notice = next((n for n in open_ if n.id == choice), None)
        return choice, notice

    def _claim(self, t, now: float, own: tuple, *, after: int | None = None):
        """Choose a task from the next-free state `own` and claim it: as the task,
        or as the next task `after` that one (then not a candidate). A claim that a
        peer's earlier claim beats is yielded and another chosen, up to 5 times.

        Returns the notice of the task kept, or None.
        """
        exclude = frozenset() if after is None else {after}
        for _ in range(5):
            tid, notice = self._choose(t, now, own, exclude)
            if tid is None:
                return None
            tid = int(tid)
            with self._pub_lock:
                if after is None:
                    self.task, self.claim_stamp = tid, 0
                else:
                    self.next_task, self.next_stamp = tid, 0
                self._next_free = self._after(own, notice)
                self._publish()
            stamp = self.claim_stamp if after is None else self.next_stamp
            if not self._beaten(tid, stamp, self.view.snapshot()[0]):
                return notice
            self._excluded.add(tid)
            self.yields += 1
            if after is None:
                self.task = None
                continue
            with self._pub_lock:  # withdraw the next claim
                self.next_task, self.next_stamp = None, 0
                self._next_free = self._free_after(after, t, now)
                self._publish()
        return None

    def _check_lead(self, t, now: float, pos) -> None:
        """Decide the next task once, `lead_min` before reaching the current one."""
        f = self.flight
        lead = self.cfg.lead_min
        if lead > 0 and self._upload_s:
            # Decide early enough that the mission with B is on board `lead_min`
            # before A, however long uploads take on this link now (lossy links
            # retransmit); the slowest of the last few, in mission minutes.
            lead += max(self._upload_s) * self.clock.speedup / 60.0
        if (
            lead <= 0
            or f is None
            or f.confirmed
            or f.task is None
            or f.next_task is not None
            or f.lead_tried
            or self.payload < 2
            or t.remaining_range_km is None
        ):
            return
        a = self._notice(f.task)
        if a is None:
            return
        d = math.hypot(a.x_km - pos[0], a.y_km - pos[1])
        eta = d / self.cfg.speed_km_min
        if eta > lead:
            return
        f.lead_tried = True
        trigger = time.perf_counter()
        # The paper's next-free state: at A, after it, with A's leg and kit spent.
        own = self._after((pos, now, float(t.remaining_range_km), self.payload), a)
        notice = self._claim(t, now, own, after=f.task)
        if notice is None:
            return  # nothing now; A's release decides again (news may come)
        self._log(f"lead point {eta:.2f} min before task {f.task}: next task {self.next_task}")
        self._fly(
            self._mission_to([a, notice], pos, airborne=True),
            f.task,
            now,
            trigger,
            pos,
            d,
            queued=self.next_task,
        )

    def _mission_to(self, notices, pos, *, airborne: bool) -> Mission:
        here = self.frame.to_wgs84(pos[0], pos[1])
        targets = []
        for n in notices:
            lat, lon = self.frame.to_wgs84(n.x_km, n.y_km)
            targets.append((float(lat), float(lon)))
        return build_mission(
            targets,
            task_ids=[n.id for n in notices],
            autopilot=self._autopilot(),
            depot=self._depot_ll(),
            position=(float(here[0]), float(here[1])),
            # What the vehicle says, not what the agent expects: a mission that may
            # start on the ground begins with a take-off.
            on_ground=not (airborne and self.vehicle.telemetry.airborne),
            profile=self.cfg.profile,
        )

    def _decide_and_fly(
        self,
        t,
        now: float,
        *,
        airborne: bool,
        trigger: float,
        yielded: bool = False,
        after_release: bool = False,
    ) -> None:
        pos = t.position_km(self.frame)
        if pos is None or t.remaining_range_km is None:
            return
        own = (pos, now, float(t.remaining_range_km), self.payload)
        notice = self._claim(t, now, own)
        if self.task is None:
            if not airborne:
                self._next_free = (
                    self.depot.copy(),
                    now,
                    float(t.remaining_range_km),
                    self.payload,
                )
                self._publish()
                return
            home_km = math.hypot(pos[0] - self.depot[0], pos[1] - self.depot[1])
            full = self.vehicle.range_model.range_from_fraction(1.0)
            back = now + home_km / self.cfg.speed_km_min + self.cfg.turnaround_min
            self._next_free = (self.depot.copy(), back, full, self.cfg.capacity)
            self.state = "returning"
            self._publish()
            if yielded:  # the mission on board still goes to the task given up
                self._fly(
                    build_mission(
                        [],
                        autopilot=self._autopilot(),
                        depot=self._depot_ll(),
                        on_ground=False,
                        profile=self.cfg.profile,
                    ),
                    None,
                    now,
                    trigger,
                    pos,
                )
            return
        d = math.hypot(notice.x_km - pos[0], notice.y_km - pos[1])
        self._fly(
            self._mission_to([notice], pos, airborne=airborne),
            self.task,
            now,
            trigger,
            pos,
            d,
            after_release=after_release,
        )

    def _autopilot(self) -> str:
        return self.vehicle.autopilot if self.vehicle.autopilot in ("px4", "ardupilot") else "px4"

    def _depot_ll(self) -> tuple[float, float]:
        return (float(self.frame.lat), float(self.frame.lon))

    def _old_release(self, old: _Flight | None) -> tuple[str, float] | None:
        """The old mission's report of its task's release, if one has come (before
        the new mission starts, every report is the old mission's)."""
        if old is None or old.task is None or old.confirmed or old.watch is None:
            return None
        self._drain()
        probe = replace(old.watch)
        for kind, value, at in self._inbox:
            hit = probe.reached(value, at) if kind == "reached" else probe.text(value, at)
            if hit:
                return probe.how, at
        # Its report lost: MISSION_CURRENT read after the divert, past the release.
        if probe.current(old_current(self.vehicle), now := time.perf_counter()):
            return probe.how, now
        return None

    def _fly(
        self,
        mission: Mission,
        task,
        now: float,
        trigger: float,
        pos,
        d: float = 0.0,
        *,
        queued: int | None = None,
        after_release: bool = False,
    ):
        """Make `mission` (for `task`, then `queued`, on board too) the one flown
        (:func:`~uav_bridge.takeover.take_over`)."""
        from uav_bridge.vehicle import ArmError, VehicleError

        old = self.flight
        race = None

        def choose() -> int:
            # A's waypoint; B's (the item after A's release) if A is done.
            nonlocal race
            race = self._old_release(old)
            seq = mission.release_of(task)
            return seq + 1 if race is not None else seq - 1

        first = 1 if mission.autopilot == "ardupilot" else 0
        try:
            report = take_over(
                self.vehicle,
                mission,
                start_seq=mission.release_of(task) - 1 if queued is not None else first,
                choose=choose if queued is not None else None,
            )
        except VehicleError as exc:
            if race is not None:
                self._deliver_raced(old, race, now)
            if self.vehicle.telemetry.lost:
                self._lose(now)
                return
            back = [k for k in (task, queued) if k is not None]
            self.task = self.next_task = None
            self.flight = None
            if isinstance(exc, ArmError) and not self.vehicle.telemetry.airborne:
                # Pre-arm checks that have not passed yet: shown, and tried again.
                reason = without_vehicle(self.id, str(exc))
                self._log(f"not ready to fly ({reason}); task(s) {back} handed back; will retry")
                self.state = "idle"
                self._retry_at = time.monotonic() + ARM_RETRY_S
                self._idle_version = None
                self._publish()
                return
            self.rejections.append(about_vehicle(self.id, str(exc)))
            refusal = without_vehicle(self.id, str(exc))
            self._log(f"mission refused ({refusal}); task(s) {back} handed back; retired")
            self.state, self.status = "retired", RETIRED
            self._publish()
            if self.telemetry is not None and not self._landed_at_depot(self.telemetry):
                with contextlib.suppress(Exception):
                    self.vehicle.return_to_launch()
            return
        self._upload_s.append(report.upload_s)
        self.point_to_ack_ms.append((report.acked - trigger) * 1e3)
        if after_release and task is not None:
            self.release_gaps_s.append((report.started - trigger) * self.clock.speedup)
        self._flown = True
        # The release cannot come sooner than half the flight there (old reports aside).
        earliest = now + 0.5 * d / self.cfg.speed_km_min
        self.flight = _Flight(mission, task, earliest, report.started, next_task=queued)
        self.flight.watch_task(report.started, self.cfg.confirm_by_progress)
        self.state = "to_task" if task is not None else "returning"
        if queued is not None:
            self.lead_decisions += 1
            if race is not None:
                self._deliver_raced(old, race, now)

    def _deliver_raced(self, old: _Flight, race: tuple[str, float], now: float) -> None:
        """The old mission released its task during the upload: that report counts."""
        how, at = race
        new = self.flight if self.flight is not old else None
        self.lead_races += 1
        # Booked at the report's mission minute, not the decision's.
        now = self.clock.now_min() - (time.perf_counter() - at) * self.clock.speedup / 60.0
        self._log(
            f"task {old.task} released during the upload of the next mission; "
            + ("started at the next task" if new else "upload failed")
        )
        if new is None:
            self.flight = old
        else:
            new.skipped = frozenset(range(new.mission.release_of(old.task) + 1))
        self._deliver(self.telemetry or self.vehicle.telemetry, now, how, at, decide=False)
