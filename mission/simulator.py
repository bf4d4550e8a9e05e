"""Event-driven, asynchronous simulation of a flood-response mission.

Each robot decides when it becomes free (on reaching its task, or a lead time
before), with the chosen method, on what it knows then: its own state now, and
its peers' next-free states and the open tasks as they were `latency` minutes
ago. A robot with no task flies home, where its payload is refilled and its range
reset (after an optional turnaround), and decides again; one idle at the depot
waits for news (a peer's new plan or newly released tasks). The mission ends at
the horizon: legs in flight are completed and every robot flies home.

A task counts as done only when a robot reaches it by its deadline on the
simulation clock. With latency two robots may go for the same task; the second
to arrive finds it done, keeps its kit and decides again (a *conflict*).

The reference implementation's faults are not reproduced: only tasks the robot
has a feasible edge to are taken (any other choice is an error), tasks are
released without gaps, idle robots' clocks advance with the mission, and the
distance includes legs still in flight at the end.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from allocator import Robots, Tasks, feasible_row

from .domain import Scenario
from .methods import DEPOT, Method, Plan, make_method
from .metrics import Result, Stop

__all__ = ["simulate", "snapshot"]

_TOL = 1e-9

# Event priorities at equal times: news first, then arrivals, then decisions.
_VISIBLE, _ARRIVE, _DECIDE = 0, 1, 2
# What an idle robot at the depot waits for.
_AWAKE, _WAIT_RELEASE, _WAIT_NEWS = 0, 1, 2


def _at(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.allclose(a, b)`` for two points, without its per-call overhead (one call
    per decision)."""
    pairs = zip(a.tolist(), b.tolist(), strict=True)
    return all(abs(p - q) <= 1e-8 + 1e-5 * abs(q) for p, q in pairs)


@dataclass
class _Leg:
    task: int  # task index, or DEPOT
    start: np.ndarray
    end: np.ndarray
    depart: float
    arrive: float
    km: float
    range_after: float  # range on arrival
    payload_after: int  # kits after the (predicted) drop


class _Run:
    """The state of one simulation; arrays indexed by robot row and task index."""

    def __init__(
        self,
        scenario: Scenario,
        method: Method,
        m: int,
        seed: int,
        latency: float,
        lead_time: float,
        time_step: float | None,
        progress: Callable[[float], None] | None,
    ) -> None:
        self.sc, self.method, self.m = scenario, method, m
        self.latency, self.lead, self.step = latency, lead_time, time_step
        self.progress = progress
        fleet = scenario.fleet
        self.speed, self.full_range, self.capacity = fleet.speed, fleet.full_range, fleet.capacity
        self.turnaround = fleet.turnaround
        self.params = scenario.params
        self.horizon = scenario.horizon
        t = scenario.tasks
        self.n = len(t)
        self.tpos, self.release, self.tids = t.position, t.release, t.ids
        # Nothing is delivered after the mission ends: the horizon caps every deadline.
        self.deadline = np.minimum(t.deadline, self.horizon)
        self.depot = scenario.robot_depots(m)
        # next-free state (truth)
        self.pos = self.depot.copy()
        self.free = np.zeros(m)
        self.rng_left = np.full(m, float(self.full_range))
        self.pay = np.full(m, int(self.capacity), dtype=np.int64)
        # what the others know of each robot (delayed by the latency)
        self.vpos, self.vfree = self.pos.copy(), self.free.copy()
        self.vrange, self.vpay = self.rng_left.copy(), self.pay.copy()
        # tasks
        self.claimed = np.zeros(self.n, dtype=bool)  # truth: someone committed to it
        self.vclaimed = np.zeros(self.n, dtype=bool)  # as the swarm knows it
        self.vreleased = self.release <= 0.0
        self.own_claims: list[list[int]] = [[] for _ in range(m)]
        self.done_by = np.full(self.n, -1, dtype=np.int64)
        self.done_time = np.full(self.n, np.nan)
        # robots
        self.legs: list[list[_Leg]] = [[] for _ in range(m)]
        self.routes: list[list[Stop]] = [[] for _ in range(m)]
        self.waiting = np.zeros(m, dtype=np.int8)
        self.compute = np.zeros(m)
        self.decision_ms: list[float] = []
        self.conflicts = 0
        self.plan: list[list[int]] | None = None
        self.cursor = [0] * m
        self.plan_info: dict = {}
        self.plan_time = 0.0
        self.heap: list[tuple[float, int, int, tuple]] = []
        self.seq = 0
        self.now = 0.0
        self.id_to_index = {int(i): k for k, i in enumerate(self.tids)}
        method.start(scenario, m, seed)

    # ---------------------------------------------------------------- events
    def _snap(self, t: float) -> float:
        if self.step is None:
            return t
        return math.ceil(t / self.step - 1e-9) * self.step

    def _push(self, t: float, prio: int, event: tuple) -> None:
        self.seq += 1
        heapq.heappush(self.heap, (t, prio, self.seq, event))

    def _broadcast(self, r: int, task: int) -> None:
        row = (self.pos[r].copy(), self.free[r], self.rng_left[r], self.pay[r])
        self._push(self._snap(self.now + self.latency), _VISIBLE, ("row", r, row, task))

    def run(self, until: float | None = None) -> None:
        stop = self.horizon if until is None else min(until, self.horizon)
        later = np.unique(self.release[self.release > 0.0])
        for t in later:
            if t < self.horizon:
                idx = np.flatnonzero(self.release == t)
                self._push(self._snap(t + self.latency), _VISIBLE, ("release", idx))
        if self.method.centralized:
            t0 = time.perf_counter()
            plan = self.method.plan(self.sc.with_robots(self.m))
            self.plan_time = time.perf_counter() - t0
            self._load_plan(plan)
        for r in range(self.m):
            self._push(0.0, _DECIDE, ("decide", r))
        next_report = 0.0
        while self.heap:
            t, prio, _, ev = self.heap[0]
            if until is not None and t > stop:
                break
            if prio != _ARRIVE and t >= self.horizon:
                heapq.heappop(self.heap)
                continue
            heapq.heappop(self.heap)
            self.now = t
            kind = ev[0]
            if kind == "decide":
                self._decide(ev[1])
            elif kind == "arrive":
                self._arrive(ev[1])
            elif kind == "row":
                self._see_row(*ev[1:])
            else:
                self._see_release(ev[1])
            if self.progress is not None and t >= next_report:
                self.progress(min(t, self.horizon) / self.horizon)
                next_report = t + self.horizon / 100
        if until is None:
            self._finish()

    # ---------------------------------------------------------------- news
    def _see_row(self, r: int, row: tuple, task: int) -> None:
        self.vpos[r], self.vfree[r], self.vrange[r], self.vpay[r] = row
        if task >= 0:
            self.vclaimed[task] = True
        self._wake(self.waiting == _WAIT_NEWS, exclude=r)

    def _see_release(self, idx: np.ndarray) -> None:
        self.vreleased[idx] = True
        self._wake(self.waiting != _AWAKE)

    def _wake(self, mask: np.ndarray, exclude: int = -1) -> None:
        if exclude >= 0:
            mask[exclude] = False
        for r in np.flatnonzero(mask):
            self.waiting[r] = _AWAKE
            self._push(self.now, _DECIDE, ("decide", int(r)))

    # ---------------------------------------------------------------- arrival
    def _arrive(self, r: int) -> None:
        leg = self.legs[r].pop(0)
        delivered = conflict = False
        if leg.task != DEPOT:
            j = leg.task
            if self.done_by[j] >= 0:
                conflict = True
                self.conflicts += 1
            elif leg.arrive <= self.deadline[j] + _TOL and leg.arrive <= self.horizon + _TOL:
                delivered = True
                self.done_by[j] = r
                self.done_time[j] = leg.arrive
            if not delivered:
                # The kit stays on board: the payload predicted for the legs already
                # planned after this one (up to a refill) was one short.
                refilled = False
                for later in self.legs[r]:
                    later.payload_after += 1
                    if later.task == DEPOT:
                        refilled = True
                        break
                if not refilled:
                    self.pay[r] += 1
        self.routes[r].append(
            Stop(
                task=None if leg.task == DEPOT else int(self.tids[leg.task]),
                depart_min=leg.depart,
                arrive_min=leg.arrive,
                x_km=float(leg.end[0]),
                y_km=float(leg.end[1]),
                km=leg.km,
                range_left_km=leg.range_after,
                payload=leg.payload_after + (0 if delivered or leg.task == DEPOT else 1),
                delivered=delivered,
                conflict=conflict,
            )
        )

    # ---------------------------------------------------------------- decision
    def _view(self, r: int, t: float) -> tuple[Robots, Tasks, np.ndarray]:
        free = np.maximum(self.vfree, t)
        free[r] = max(self.free[r], t)
        pos = self.vpos.copy()
        pos[r] = self.pos[r]
        rng_left = self.vrange.copy()
        rng_left[r] = self.rng_left[r]
        pay = self.vpay.copy()
        pay[r] = self.pay[r]
        # ids default to the row index, which is the robot id here
        robots = Robots(pos, free, rng_left, pay, self.speed, self.depot)
        open_ = self.vreleased & ~self.vclaimed & (self.deadline >= t)
        if self.own_claims[r]:
            open_[self.own_claims[r]] = False
        idx = np.flatnonzero(open_)
        tasks = Tasks(self.tpos[idx], self.deadline[idx], self.tids[idx])
        return robots, tasks, idx

    def _decide(self, r: int) -> None:
        t = self.now
        free = max(self.free[r], t)
        if self.plan is not None:
            self._follow_plan(r, free)
            return
        robots, tasks, idx = self._view(r, t)
        # The robot's own row first, as the allocator would (Eq. (1) edge set).
        t0 = time.perf_counter()
        feasible = feasible_row(robots, r, tasks, self.params)
        choice: int | None = None
        if feasible.any():
            c0 = time.perf_counter()
            tid = self.method.decide(r, robots, tasks, self.params)
            spent = time.perf_counter() - c0
            if tid is not None:
                k = np.flatnonzero(tasks.ids == tid)
                if k.size == 0 or not feasible_row(robots, r, tasks, self.params, tol=_TOL)[k[0]]:
                    raise RuntimeError(
                        f"method {self.method.name!r} gave robot {r} task {tid} at "
                        f"t={t:.2f} min, which is not open and feasible for it"
                    )
                choice = int(idx[k[0]])
        else:
            spent = time.perf_counter() - t0
        self.compute[r] += spent
        self.decision_ms.append(spent * 1e3)
        if choice is not None:
            self._go(r, choice, free)
        elif _at(self.pos[r], self.depot[r]) and self.pay[r] == self.capacity:
            # idle at the depot: wait for news rather than re-deciding every minute
            self.free[r] = free
            self.waiting[r] = _WAIT_NEWS if feasible.any() else _WAIT_RELEASE
        else:
            self._go(r, DEPOT, free)

    def _go(self, r: int, j: int, depart: float) -> None:
        if depart >= self.horizon:
            return
        start = self.pos[r].copy()
        end = self.depot[r] if j == DEPOT else self.tpos[j]
        km = float(np.hypot(*(end - start)))
        arrive = depart + km / self.speed
        range_after = float(self.rng_left[r] - km)
        if j == DEPOT:
            payload_after = int(self.pay[r])
            self.pos[r] = end
            self.free[r] = arrive + self.turnaround
            self.rng_left[r] = self.full_range
            self.pay[r] = self.capacity
        else:
            payload_after = int(self.pay[r] - 1)
            self.pos[r] = end
            self.free[r] = arrive + self.params.service_time
            self.rng_left[r] = range_after
            self.pay[r] = payload_after
            self.claimed[j] = True
            self.own_claims[r].append(j)
        self.legs[r].append(
            _Leg(j, start, end.copy(), depart, arrive, km, range_after, payload_after)
        )
        self._push(arrive, _ARRIVE, ("arrive", r))
        self._push(self._snap(max(self.free[r] - self.lead, self.now)), _DECIDE, ("decide", r))
        self._broadcast(r, j)

    # ---------------------------------------------------------------- plans
    def _load_plan(self, plan: Plan) -> None:
        if len(plan.routes) != self.m:
            raise RuntimeError(
                f"method {self.method.name!r} planned {len(plan.routes)} routes for {self.m} robots"
            )
        seen: set[int] = set()
        routes = []
        for r, route in enumerate(plan.routes):
            out = []
            for tid in route:
                if tid == DEPOT:
                    out.append(DEPOT)
                    continue
                if tid not in self.id_to_index:
                    raise RuntimeError(f"plan: robot {r} visits unknown task {tid}")
                if tid in seen:
                    raise RuntimeError(f"plan: task {tid} is visited twice")
                seen.add(tid)
                out.append(self.id_to_index[tid])
            routes.append(out)
        self.plan, self.plan_info = routes, dict(plan.info)
        self.compute[:] = self.plan_time
        self.decision_ms.append(self.plan_time * 1e3)

    def _follow_plan(self, r: int, free: float) -> None:
        k = self.cursor[r]
        route = self.plan[r] if self.plan is not None else []
        if k >= len(route):
            if not _at(self.pos[r], self.depot[r]):
                self._go(r, DEPOT, free)
            return
        self.cursor[r] = k + 1
        j = route[k]
        if j == DEPOT:
            self._go(r, DEPOT, free)
            return
        depart = max(free, float(self.release[j]))
        d = float(np.hypot(*(self.tpos[j] - self.pos[r])))
        finish = depart + d / self.speed + self.params.service_time
        margin = self.rng_left[r] - d - float(np.hypot(*(self.depot[r] - self.tpos[j])))
        tid = int(self.tids[j])
        if self.pay[r] <= 0:
            raise RuntimeError(f"plan: robot {r} has no kit left for task {tid}")
        if finish > self.deadline[j] + _TOL:
            raise RuntimeError(
                f"plan: robot {r} reaches task {tid} at {finish:.2f} min, after its "
                f"deadline {self.deadline[j]:g}"
            )
        if margin < -_TOL:
            raise RuntimeError(f"plan: robot {r} lacks the range for task {tid} and home")
        self._go(r, j, depart)

    # ---------------------------------------------------------------- end
    def _finish(self) -> None:
        while self.heap:  # legs still in flight at the horizon
            _, _, _, ev = heapq.heappop(self.heap)
            if ev[0] == "arrive":
                self.now = max(self.now, self.legs[ev[1]][0].arrive)
                self._arrive(ev[1])
        for r in range(self.m):
            if not _at(self.pos[r], self.depot[r]):
                depart = max(self.free[r], self.horizon)
                end = self.depot[r]
                km = float(np.hypot(*(end - self.pos[r])))
                self.routes[r].append(
                    Stop(
                        None,
                        depart,
                        depart + km / self.speed,
                        float(end[0]),
                        float(end[1]),
                        km,
                        float(self.rng_left[r] - km),
                        int(self.pay[r]),
                    )
                )

    def result(self, wall: float, seed: int) -> Result:
        done = self.done_by >= 0
        expired = ~done & (self.sc.tasks.deadline < self.horizon)
        centralized = self.method.centralized
        total = self.plan_time if centralized else float(self.compute.sum())
        return Result(
            method=self.method.name,
            robots=self.m,
            seed=seed,
            scenario=self.sc.name,
            tasks_total=self.n,
            tasks_released=int((self.release < self.horizon).sum()),
            tasks_done=int(done.sum()),
            tasks_open=int((~done & ~expired).sum()),
            tasks_expired=int(expired.sum()),
            completion_rate=float(done.mean()) if self.n else 1.0,
            total_distance_km=float(sum(s.km for route in self.routes for s in route)),
            decisions=1 if centralized else len(self.decision_ms),
            decision_time_ms_median=float(np.median(self.decision_ms)) if self.decision_ms else 0.0,
            compute_time_s_per_robot=self.plan_time if centralized else float(self.compute.mean()),
            compute_time_s_total=total,
            conflicts=self.conflicts,
            wall_time_s=wall,
            latency_min=self.latency,
            time_step_min=self.step,
            lead_time_min=self.lead,
            horizon_min=self.horizon,
            plan_info=self.plan_info,
            routes=self.routes,
            done_by=self.done_by.copy(),
            done_time=self.done_time.copy(),
        )


def _check(
    scenario: Scenario, robots: int | None, latency: float, lead_time: float, step: float | None
) -> int:
    m = scenario.fleet.size if robots is None else robots
    if int(m) != m or m < 1:
        raise ValueError(f"robots is {m}; it must be a whole number >= 1")
    if not (np.isfinite(latency) and latency >= 0):
        raise ValueError(f"latency is {latency}; it must be >= 0 minutes")
    if not (np.isfinite(lead_time) and lead_time >= 0):
        raise ValueError(f"lead_time is {lead_time}; it must be >= 0 minutes")
    if step is not None and not (np.isfinite(step) and step > 0):
        raise ValueError(f"time_step is {step}; it must be positive")
    return int(m)


def simulate(
    scenario: Scenario,
    method: str | Method = "dec",
    *,
    robots: int | None = None,
    seed: int = 0,
    latency: float = 0.0,
    lead_time: float = 0.0,
    time_step: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> Result:
    """Fly a mission in simulation with one allocation method.

    Parameters
    ----------
    scenario : Scenario
        Tasks (with release times for the dynamic case), depot, fleet, horizon.
    method : str or Method
        ``"dec"`` (Dec-MRTA), ``"rnd"`` (RND-Feas), another name in
        :data:`mission.methods.METHODS`, or an instance.
    robots : int, optional
        Number of robots (default ``scenario.fleet.size``).
    seed : int
        Seed of the method's random choices.
    latency : float
        Communication latency L, minutes: a deciding robot sees its peers' states,
        the tasks they took and the released tasks as they were L minutes ago.
    lead_time : float
        A robot decides this many minutes before it reaches its current task.
    time_step : float, optional
        Decide only at multiples of this step (minutes), like the reference
        implementation's fixed 1-minute loop; event-driven when omitted.
    progress : callable, optional
        Called with the fraction of the horizon simulated so far.

    Returns
    -------
    Result
        The metrics and each robot's route.

    Raises
    ------
    ValueError
        On a bad option value or an unknown method.
    RuntimeError
        If a method picks a task that is not open and feasible for the robot, or
        a centralized plan breaks a deadline, range or payload limit.
    """
    m = _check(scenario, robots, latency, lead_time, time_step)
    t0 = time.perf_counter()
    run = _Run(scenario, make_method(method), m, seed, latency, lead_time, time_step, progress)
    run.run()
    return run.result(time.perf_counter() - t0, seed)


def snapshot(
    scenario: Scenario,
    *,
    robots: int | None = None,
    at_min: float,
    method: str | Method = "dec",
    seed: int = 0,
) -> tuple[Robots, Tasks]:
    """Mid-mission state of a run: robots' next-free states and the open tasks at `at_min`.

    Runs the mission (Dec-MRTA by default, no latency) up to `at_min` minutes and
    returns what a robot deciding then would see: every robot's next-free state
    (free time no earlier than `at_min`) and the tasks released, not yet taken and
    whose deadline has not passed. Useful to benchmark a decision on a realistic
    state.
    """
    m = _check(scenario, robots, 0.0, 0.0, None)
    if not (np.isfinite(at_min) and 0 <= at_min <= scenario.horizon):
        raise ValueError(f"at_min is {at_min}; it must be within [0, {scenario.horizon:g}]")
    run = _Run(scenario, make_method(method), m, seed, 0.0, 0.0, None, None)
    run.run(until=at_min)
    robots_ = Robots(
        run.pos.copy(),
        np.maximum(run.free, at_min),
        run.rng_left.copy(),
        run.pay.copy(),
        run.speed,
        run.depot,
    )
    open_ = (run.release <= at_min) & ~run.claimed & (run.deadline >= at_min)
    idx = np.flatnonzero(open_)
    return robots_, Tasks(run.tpos[idx], run.deadline[idx], run.tids[idx])
