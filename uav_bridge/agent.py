"""One agent per vehicle: its state and its loop; the jobs are parts of their own.

An :class:`Agent` is the Dec-MRTA robot of Ghassemi, DePauw & Chowdhury
(Sec. III, Algorithm 1) bound to one MAVLink vehicle. At each of its decision
points it runs the allocator on what it would have on board, and nothing else:

- its own vehicle's telemetry: position, battery -> ``l^r`` (the bridge's
  :class:`~uav_bridge.battery.RangeModel`), and the payload it counts itself
  (kits released at reached release items; full again after a refill);
- its peers' last shared :class:`~uav_bridge.peers.PeerState` (next-free
  position, time, range, payload, claim) and the tasks announced, as its own
  :class:`~uav_bridge.peers.PeerView` received them.

Decision points: a lead time before reaching its task (``AgentConfig.lead_min``);
the release item of its task reached, unless the next task is already on board;
back at the depot and refilled; news while idle at the depot (new tasks, a
peer's claim, delivery or loss).

The jobs, one module each, are mixed into :class:`Agent`:

- :mod:`uav_bridge.agent_claims`: its state published, the allocator's input,
  claims made and yielded;
- :mod:`uav_bridge.agent_flight`: the lead point, missions built, uploaded and
  started (take-over in flight), refusals;
- :mod:`uav_bridge.agent_delivery`: the vehicle's release reports, deliveries
  and stops booked;
- :mod:`uav_bridge.silent`: the vehicle gone silent and back;
- :mod:`uav_bridge.agent_wakes`: when the loop steps.

This module keeps the state and the loop: one step per telemetry change or
report, and what happens at the depot (turn-around, decisions while idle).
"""

from __future__ import annotations

import collections
import contextlib
import math
import queue
import sqlite3
import threading
import time

import numpy as np

from mission.methods import make_method
from mission.metrics import Stop
from uav_bridge.agent_claims import ClaimsMixin
from uav_bridge.agent_config import ARM_RETRY_S, AgentConfig, MissionClock
from uav_bridge.agent_delivery import DeliveryMixin
from uav_bridge.agent_flight import FlightMixin, _Flight
from uav_bridge.agent_wakes import WakesMixin
from uav_bridge.journal import JournalError
from uav_bridge.naming import error_text
from uav_bridge.peers import ACTIVE, RETIRED, PeerBus, PeerState
from uav_bridge.silent import SilentMixin
from uav_bridge.turnaround import turn_around

__all__ = ["ARM_RETRY_S", "Agent", "AgentConfig", "MissionClock"]


class Agent(ClaimsMixin, FlightMixin, DeliveryMixin, SilentMixin, WakesMixin):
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
    down : str or None
        Why the vehicle left the mission away from the depot (landed there).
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
    late : list of (task, minute)
        Releases confirmed after the task's deadline: a kit fell, and the task
        is not counted as done.
    holds : dict
        While its vehicle is silent: task -> :class:`~uav_bridge.silent.Hold`
        (the claims it keeps until its expected arrival plus the margin).
    silences : list of [lost_min, back_min or None]
        Every time its vehicle went silent, and came back.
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
        # 100 agent threads each deciding about 12 times a run, on mostly new rows: a
        # weight cache per thread saved no CPU and held 125 MB (benchmarks/live.py at
        # 100 vehicles: peak RSS 542 -> 417 MB, decision CPU median 3.48 -> 3.36 ms)
        self.method.reuse = False
        self.method.start(None, 0, config.seed * 1000 + self.id)  # type: ignore[arg-type]
        self.view = bus.view(self.id, peer_timeout_s=config.peer_timeout_s)
        bus.on_peer_lost(self._peer_lost)
        self._wake = threading.Event()
        self.view.on_change(self._nudge, wants=self._news_for_me)
        # (kind, value, perf time): "reached" seq, "text" STATUSTEXT
        self._reached: queue.Queue[tuple[str, object, float]] = queue.Queue()
        self._inbox: list[tuple[str, object, float]] = []
        vehicle.on_item_reached(self._on_reached)
        vehicle.on_statustext(self._on_text)
        vehicle.on_change(self._on_vehicle_change)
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
        self._journal_failed = False
        self.rejections: list[str] = []
        self._down_since: float | None = None
        #: Why the vehicle left the mission in the field (None: it did not).
        self.down: str | None = None
        self.confirmations = {
            "item_reached": 0,
            "gripper": 0,
            "later_item": 0,
            "progress": 0,
            "after_silence": 0,
        }
        self.conflicts = 0
        self.yields = 0
        self.lead_decisions = 0
        self.release_gaps_s: list[float] = []
        self.lead_races = 0
        self.double_releases = 0
        self.late: list[tuple[int, float]] = []
        self.telemetry = None
        self._seq = 0
        self._next_free = (self.depot.copy(), 0.0, 0.0, config.capacity)
        self._last_beat = 0.0
        self._idle_version: tuple | None = None
        # (open-task ids, anything feasible) of the last decision; and, after an
        # idle decision that found nothing feasible, (its version but the view's,
        # those ids): see _idle
        self._seen: tuple[np.ndarray, bool] | None = None
        self._told_mission = False  # the method was given the tasks known at the start
        self._idle_nothing: tuple[tuple, np.ndarray] | None = None
        self._ground_since: float | None = None
        self._grounded_since: float | None = None
        self._upload_s: collections.deque[float] = collections.deque(maxlen=5)
        self.error: BaseException | None = None
        self._retry_at = 0.0
        self.upload_failures = 0  # take-overs failed in a row on the link (agent_flight)
        self._flown = False  # since the last turn-around
        self.holds: dict = {}  # task -> silent.Hold, while the vehicle is silent
        self._expected: dict[int, float] = {}  # task -> expected arrival, while silent
        self.silences: list[list] = []  # [lost at, back at or None], mission minutes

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

    def _peer_lost(self, agent: int) -> None:
        """A peer's process gone (a network carrier sees it): its vehicle flies on, so
        its claims are held as a silent vehicle's are, and open again once the hold
        runs out."""
        self.view.lose(agent, self.cfg.silent_margin_min)

    def _log(self, text: str) -> None:
        self.events.append(f"{self.clock.now_min():7.2f} min  vehicle {self.id}: {text}")

    def _record(self, kind: str, **data) -> None:
        """One journal event of this vehicle (no journal: nothing)."""
        journal = self.cfg.journal
        if journal is None:
            return
        try:
            journal.record(
                kind,
                mission_min=self.clock.now_min(),
                vehicle=self.id,
                durable=kind != "decision",  # a decision only tells; it precedes no action
                **data,
            )
        except (OSError, sqlite3.Error, JournalError) as exc:
            # The vehicle flies on without its record; said once, not at every event.
            # (A ValueError of its own, an unknown kind, is a bug and is not hidden.)
            if not self._journal_failed:
                self._journal_failed = True
                self._log(f"journal not written any more ({exc})")

    def _nudge(self) -> None:
        # Every publish of the swarm reaches here for each agent it may concern,
        # often while the agent's wake is still set from the last one: Event.set()
        # takes its condition's lock and notifies even then (a fifth of a
        # publish's fan-out to 100 views, benchmarks/fanout.py). The loop clears
        # the event before it looks at the view, so news that finds it set is
        # seen by that look.
        if not self._wake.is_set():
            self._wake.set()

    def _news_for_me(self, msg) -> bool:
        """Whether a peer's news may change what this agent does now (on the
        sender's thread). Flying home, none can (it decides at the depot, from the
        view as it is then); flying to a task, only a claim or a delivery of one of
        its tasks can (a yield); anything else waits for the next poll of the loop."""
        if self.state == "returning":
            return False
        if self.state != "to_task" or not isinstance(msg, PeerState):
            return True
        # The view has booked msg's deliveries before calling: a lookup, where
        # scanning the message's own list cost each of N agents its whole length.
        for tid in (self.task, self.next_task):
            if tid is not None and (
                tid == msg.claim or tid == msg.next_claim or self.view.was_delivered(tid)
            ):
                return True
        return False

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        try:
            self._first_step()
            while not self._stop.is_set():
                self._wake.wait(self._wait_s())
                self._wake.clear()
                if self._stop.is_set():
                    break
                self._due = math.inf  # the step says what is due next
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
        # last_heartbeat 0: the first HEARTBEAT is still being handled, not a loss.
        if t.lost and t.last_heartbeat > 0:
            if self.state != "lost":
                self._lose(now)
            self._expire_holds(now)
            if self.holds:  # the next hold to run out
                self._soon_min(min(h.until_min for h in self.holds.values()) - now)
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
            self._soon(self._grounded_since + self.cfg.start_grace_s - time.perf_counter())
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
        if self._down_in_the_field(t, f):
            self._leave_the_mission(t)
        if self.state == "starting" and pos is not None and t.remaining_range_km is not None:
            self.state = "idle" if self._landed_at_depot(t) else "returning"
            self._ground_since = now
            if self.state == "returning":
                with contextlib.suppress(Exception):
                    self.vehicle.return_to_launch()
        if self.state == "idle":
            self._idle(t, now)
        self._beat()

    def _down_in_the_field(self, t, f) -> bool:
        """Landed and disarmed away from the depot after its flight took off (a
        battery failsafe lands where the vehicle is; seen in ``mrta demo`` at 20 %
        loss: two vehicles down, and the run waiting for them for ever)."""
        if self.state not in ("to_task", "returning") or f is None or not f.airborne_seen:
            self._down_since = None
            return False
        if t.armed or t.landed_state != "on_ground" or self._on_ground_at_depot(t):
            self._down_since = None
            return False
        if self._down_since is None:
            self._down_since = time.perf_counter()
        self._soon(self._down_since + self.cfg.start_grace_s - time.perf_counter())
        # A moment's grace: the landed state and the position come in different messages.
        return time.perf_counter() - self._down_since > self.cfg.start_grace_s

    def _leave_the_mission(self, t) -> None:
        f = self.flight
        held = [k for k in (self.task, self.next_task) if k is not None]
        if f is not None and f.confirmed and held and held[0] == f.task:
            held = held[1:]  # delivered before it came down
        battery = "?" if t.battery_fraction is None else f"{100 * t.battery_fraction:.0f} %"
        why = f"landed away from the depot (battery {battery})"
        self._log(
            f"{why}; " + (f"task(s) {held} handed back; " if held else "") + "out of the mission"
        )
        self.down = f"vehicle {self.id}: {why}"
        self.task = self.next_task = None
        self.flight = None
        self.state, self.status = "retired", RETIRED
        self._down_since = None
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

    # ------------------------------------------------------------------ at the depot
    def _idle(self, t, now: float) -> None:
        if time.monotonic() < self._retry_at:
            self._soon(self._retry_at - time.monotonic())
            return
        since = self._ground_since if self._ground_since is not None else now
        if self.payload < self.cfg.capacity or self._flown:
            if now - since < self.cfg.turnaround_min - 1e-9:
                self._soon_min(self.cfg.turnaround_min - (now - since))
                return
            ask = self.cfg.swap_confirmed
            if self.cfg.battery_swap == "confirm" and not (ask is not None and ask(self.id)):
                return  # the ground crew has not said the new pack is in yet
            what = turn_around(self.vehicle, self.cfg.battery_swap)
            self._record("battery_swap", how=self.cfg.battery_swap, result=str(what))
            self._flown = False
            self.payload = self.cfg.capacity
            t = self.telemetry = self.vehicle.telemetry
            self._stop_here(t, now, None, delivered=False, conflict=False)
            self._log(f"refilled at the depot: {what}")
            self._idle_version = self._idle_nothing = None
        _, gone, _ = self.view.snapshot()
        release = self.view.task_arrays().release_min
        released = int(np.count_nonzero(release <= now))
        later = release[release > now]  # announced, released later (dynamic tasks)
        if later.size:
            self._soon_min(float(later.min()) - now)
        # A lost peer's hold running out is news too: a peer whose process is gone
        # says nothing when it does.
        held = tuple(sorted(k for p in gone if p.holds_at(now) for k in p.claims()))
        version = (self.view.version, released, t.battery_fraction, held)
        if version == self._idle_version:
            return
        nothing = self._idle_nothing
        if nothing is not None and nothing[0] == (*version[1:], self.payload):
            # Nothing was feasible from here. A peer's news (a claim, a delivery)
            # only takes tasks away; the agent's own state is the same and time
            # only brings deadlines nearer. So only a task open now that was not
            # then can change that: in a swarm of N, each claim had every idle
            # agent decide again.
            if self._no_new_open_task(nothing[1], now):
                self._idle_version = version
                return
        self._idle_version = version
        self._seen = None
        self._decide_and_fly(t, now, airborne=False, trigger=time.perf_counter())
        seen = self._seen
        found_nothing = seen is not None and not seen[1] and self.task is None
        self._idle_nothing = ((*version[1:], self.payload), seen[0]) if found_nothing else None
