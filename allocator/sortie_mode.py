"""dec-plus's overload mode: a robot's book of the mission's sorties, and its choice.

When the fleet cannot serve every victim, what it serves is set by the flight each
kit takes (:mod:`allocator.sorties`). So an overloaded robot does not chain one
victim to the next: it flies whole sorties of a decomposition that every robot
computes alike from the mission's task list (savings-based, as a planner would),
and chooses among them as a best-effort real-time scheduler does under overload
(Locke, 1986): sorties too costly per kit for the fleet's remaining flight are
left, and of the others the one due first is flown (earliest deadline first, Liu &
Layland, 1973).

Robots share the sorties without a word beyond dec's: a sortie one of whose victims
is claimed or served is no longer whole, and nobody else starts it. Robots that
start a sortie at the same time (at the mission's start, or within the latency of
each other's news) take the first, second, ... of the same list, in an order each
of them derives alike from the swarm's state (:func:`decide_sortie`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from .decision import Decision, Reason
from .incentive import feasible_row
from .sorties import EXACT_ORDER, best_orders, savings_sorties
from .state import IncentiveParams, Robots, Tasks

__all__ = ["SortieBook", "decide_sortie"]

# A robot this close to its depot (km) is there: a live vehicle's position is
# measured, and the bridge takes one landed within 60 m as landed at the depot.
AT_DEPOT_KM = 0.1


@dataclass
class SortieBook:
    """One robot's memory in sortie mode.

    Attributes
    ----------
    sorties : tuple of ndarray of int
        Task ids of each sortie (in flying order) of the decomposition; the same
        for every robot that cut the same tasks.
    known : frozenset of int
        Ids of the tasks it was cut from.
    plan : list of int
        Ids of the robot's sortie still to fly, after the task it took last.
    picks : int
        Sorties the robot has started.
    stale : bool
        Tasks were released after the cut: robots that learn of them at different
        times would cut them differently, so the book is no longer shared, and
        the robot decides as dec-plus does without it.
    """

    sorties: tuple[np.ndarray, ...]
    known: frozenset[int]
    plan: list[int] = field(default_factory=list)
    picks: int = 0
    stale: bool = False

    @classmethod
    def cut(
        cls,
        tasks: Tasks,
        depot: np.ndarray,
        capacity: int,
        *,
        speed: float,
        neighbours: int = 20,
        deadline_weight: float = 0.03,
    ) -> SortieBook:
        """The book of `tasks` cut into sorties (:func:`allocator.sorties.savings_sorties`)."""
        cut = savings_sorties(
            tasks.position,
            tasks.deadline,
            depot,
            capacity,
            speed=speed,
            neighbours=neighbours,
            deadline_weight=deadline_weight,
        )
        return cls(tuple(tasks.ids[c] for c in cut), frozenset(tasks.ids.tolist()))

    def for_robot(self) -> SortieBook:
        """A fresh copy for one more robot: the same sorties, no plan."""
        return SortieBook(self.sorties, self.known)

    def holds(self, tasks: Tasks) -> bool:
        """Whether the book still applies to `tasks` (marks it stale if not)."""
        if not self.stale and not self.known.issuperset(tasks.ids.tolist()):
            self.stale = True
            self.plan.clear()
        return not self.stale


def decide_sortie(
    robot_id: int,
    robots: Robots,
    tasks: Tasks,
    params: IncentiveParams,
    book: SortieBook,
    *,
    horizon: float,
) -> Decision:
    """The sortie-mode decision of one robot with at least one feasible task.

    At the depot the robot starts a sortie of its book. Of the whole sorties (every
    victim still open: none claimed or served by a peer), with their victims
    feasible for it by Eq. (1)'s edge test (a victim nobody reaches in time does
    not hold its sortie-mates back), it keeps
    those whose flight per kit the fleet can afford: sorted by that cost, the
    sorties up to where their flight adds up to the fleet's remaining flight
    (each robot's speed times the time to `horizon`). Of those it flies the one
    with the earliest deadline, in its shortest on-time order
    (:func:`allocator.sorties.best_orders`); a sortie that no order flies on time
    as a whole (most, near the horizon) counts with its largest part that does.
    Peers idle at the depot in its view
    may have chosen before it, in the latency of their news: at the mission's
    start all choose at once and take the list's places by id; later the robot
    takes the place after all of them. With no whole sortie left that it can fly
    (even in part) in time, it takes the open victim nearest the depot.

    Away from the depot it flies on with what is open of its sortie, in the
    shortest on-time order from where it is; with its sortie gone (taken by
    peers, or too late) and kits left, it takes the victim that lengthens its
    way home least.

    Parameters
    ----------
    robot_id : int
        Id of the deciding robot in ``robots.ids``.
    robots : Robots
        Its own state and its peers' as it knows them.
    tasks : Tasks
        Open tasks as it knows them; every id in ``book.known``.
    params : IncentiveParams
        Eq. (1)'s epsilon and service time (the edge set is Eq. (1)'s).
    book : SortieBook
        The robot's book; its plan is updated.
    horizon : float
        End of the mission, minutes.

    Returns
    -------
    Decision
        The next task (reason ``SORTIE``), or a return to the depot when no task
        is feasible.
    """
    r = int(np.flatnonzero(robots.ids == robot_id)[0])
    feasible = feasible_row(robots, r, tasks, params)
    if not feasible.any():
        book.plan.clear()
        return Decision(robot_id, None, Reason.NO_FEASIBLE_TASK)
    pos, depot = robots.position[r], robots.depot[r]
    now, speed = float(robots.free_time[r]), float(robots.speed[r])
    if np.hypot(*(pos - depot)) > AT_DEPOT_KM:
        # the plan's few ids only: a map of every open task costs 0.16 ms at 1000
        at = np.flatnonzero(np.isin(tasks.ids, book.plan))
        where = {int(tasks.ids[i]): int(i) for i in at}
        left = [where[t] for t in book.plan if t in where and feasible[where[t]]]
        if left:
            order, km = best_orders(
                np.array([left]), tasks.position, tasks.deadline, pos, depot,
                now=now, speed=speed, service_time=params.service_time,
            )  # fmt: skip
            if np.isfinite(km[0]):
                book.plan = [int(tasks.ids[i]) for i in order[0, 1:]]
                return _take(robot_id, robots, r, tasks, int(order[0, 0]), params)
        book.plan = []
        d = np.hypot(tasks.x - pos[0], tasks.y - pos[1])
        home = np.hypot(tasks.x - depot[0], tasks.y - depot[1])
        detour = np.where(feasible, d + home, np.inf)
        return _take(robot_id, robots, r, tasks, int(np.argmin(detour)), params)
    return _start_sortie(robot_id, robots, r, tasks, params, book, feasible, horizon)


def _start_sortie(
    robot_id: int,
    robots: Robots,
    r: int,
    tasks: Tasks,
    params: IncentiveParams,
    book: SortieBook,
    feasible: np.ndarray,
    horizon: float,
) -> Decision:
    where = {int(t): i for i, t in enumerate(tasks.ids.tolist())}
    pos, depot = robots.position[r], robots.depot[r]
    now, speed = float(robots.free_time[r]), float(robots.speed[r])
    kits = int(robots.payload[r])
    groups: dict[int, list[list[int]]] = {}
    for sortie in book.sorties:
        present = [where[t] for t in sortie.tolist() if t in where]
        # a sortie a peer has begun is left to it; one with a victim this robot
        # cannot reach in time is still whole (nobody has that victim)
        if len(present) != sortie.size:
            continue
        members = [i for i in present if feasible[i]][:kits]
        if members:
            groups.setdefault(len(members), []).append(members)
    flights, km = [], []
    for size in sorted(groups):
        order, length = best_orders(
            np.array(groups[size]), tasks.position, tasks.deadline, pos, depot,
            now=now, speed=speed, service_time=params.service_time,
        )  # fmt: skip
        on_time = np.isfinite(length)
        flights += list(order[on_time])
        km += length[on_time].tolist()
        # too late as a whole (late in the mission, most are): as much of it as fits
        for late in np.flatnonzero(~on_time):
            got = _trimmed(order[late], tasks, pos, depot, now, speed, params.service_time)
            if got is not None:
                flights.append(got[0])
                km.append(got[1])
    due = [float(tasks.deadline[f].min()) for f in flights]
    if not flights:
        # no whole sortie left that it can fly in time: the open victim nearest home
        home = np.hypot(tasks.x - depot[0], tasks.y - depot[1])
        book.plan = []
        return _take(
            robot_id, robots, r, tasks, int(np.argmin(np.where(feasible, home, np.inf))), params
        )
    km_a = np.array(km)
    per_kit = km_a / np.array([f.size for f in flights])
    # the fleet's remaining flight, km, and the costliest sortie per kit it reaches
    left = np.maximum(horizon - np.maximum(robots.free_time, now), 0.0)
    budget = float((left * robots.speed).sum())
    cheap = np.argsort(per_kit, kind="stable")
    reach = min(int(np.searchsorted(np.cumsum(km_a[cheap]), budget)), cheap.size - 1)
    afford = per_kit <= per_kit[cheap[reach]]
    ranked = np.flatnonzero(afford)
    ranked = ranked[np.lexsort((per_kit[ranked], np.array(due)[ranked]))]
    chosen = ranked[min(_place(robots, r, book), ranked.size - 1)]
    flight = flights[int(chosen)]
    book.plan = [int(tasks.ids[i]) for i in flight[1:]]
    book.picks += 1
    return _take(robot_id, robots, r, tasks, int(flight[0]), params)


def _trimmed(
    members: np.ndarray,
    tasks: Tasks,
    pos: np.ndarray,
    depot: np.ndarray,
    now: float,
    speed: float,
    service_time: float,
) -> tuple[np.ndarray, float] | None:
    """The largest part of a sortie that can be flown on time, in its shortest order.

    Near the end of the mission few whole sorties fit before the horizon; without
    this a robot would fly single victims nearest home while a sortie's first
    three still fit. Every subset is tried up to ``EXACT_ORDER`` members; a longer
    sortie is cut short at either end.
    """
    m = members.size
    for size in range(m - 1, 0, -1):
        if m <= EXACT_ORDER:
            subsets = np.array([members[list(c)] for c in itertools.combinations(range(m), size)])
        else:  # too many subsets to try: the sortie cut short at either end
            subsets = np.array([members[:size], members[::-1][:size]])
        order, length = best_orders(
            subsets, tasks.position, tasks.deadline, pos, depot,
            now=now, speed=speed, service_time=service_time,
        )  # fmt: skip
        if np.isfinite(length).any():
            b = int(np.argmin(length))
            return order[b], float(length[b])
    return None


def _place(robots: Robots, r: int, book: SortieBook) -> int:
    """How many peers idle at the depot go before this robot in the sortie list.

    A peer's free time in the view is at least now (a robot idle since minute 27
    and one arriving at 27.5 look alike at 27.5), so order in time cannot be read
    from it. At the start all robots choose together and go by id; after that a
    peer idle at the depot in this robot's view has, as far as it can tell,
    already chosen, in news it has not heard yet.
    """
    depot = robots.depot[r]
    at = np.hypot(robots.position[:, 0] - depot[0], robots.position[:, 1] - depot[1])
    idle = (at <= AT_DEPOT_KM) & (robots.free_time <= robots.free_time[r]) & (robots.payload > 0)
    idle[r] = False
    if book.picks == 0:
        return int((idle & (robots.ids < robots.ids[r])).sum())
    return int(idle.sum())


def _take(
    robot_id: int, robots: Robots, r: int, tasks: Tasks, i: int, params: IncentiveParams
) -> Decision:
    d = float(np.hypot(*(tasks.position[i] - robots.position[r])))
    finish = float(robots.free_time[r] + d / robots.speed[r] + params.service_time)
    return Decision(robot_id, int(tasks.ids[i]), Reason.SORTIE, finish)
