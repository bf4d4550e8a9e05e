"""Task-allocation methods the simulator can run: the interface, Dec-MRTA and RND-Feas.

A *decentralized* method answers one robot's question at its decision time:
given its own state, its peers' last known next-free states and the open tasks
it knows of, which task next (or home)? A *centralized* method plans the routes
of all robots once, at the start; the simulator then flies and checks them.
Adding a method (the ILP or OR-Tools planners of the centralized baselines) is
one subclass of :class:`Method` and one entry in :data:`METHODS`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

import allocator
from allocator import IncentiveParams, Robots, Tasks
from allocator.matching import load_solver

from .domain import Scenario

__all__ = [
    "DEPOT",
    "METHODS",
    "DecMRTA",
    "DecPlus",
    "Method",
    "Plan",
    "RndFeas",
    "make_method",
]

DEPOT = -1
"""Route item meaning: fly back to the depot (refill payload, reset range)."""


@dataclass(frozen=True)
class Plan:
    """Routes computed by a centralized method.

    Attributes
    ----------
    routes : list of list of int
        For each robot (in fleet order), the task ids to visit in order, with
        :data:`DEPOT` where it flies home to refill. A final return home is
        implied.
    info : dict
        Solver details (status, objective, bound, ...) reported with the result.
    """

    routes: list[list[int]]
    info: dict[str, Any] = field(default_factory=dict)


class Method:
    """A task-allocation method.

    Subclasses set :attr:`name` and override :meth:`decide` (decentralized) or set
    :attr:`centralized` and override :meth:`plan`.
    """

    name: ClassVar[str] = "method"
    centralized: ClassVar[bool] = False
    reuse: bool = True
    """Whether decisions reuse weight rows of earlier decisions in the same thread
    (the allocator's `reuse` keyword). A live agent sets it False: its thread
    decides a few times a run, mostly on new rows, so a cache per thread costs
    memory and saves no time."""

    def start(self, scenario: Scenario, robots: int, seed: int) -> None:
        """Called once before a run (reset state, seed random choices)."""

    def decide(
        self, robot_id: int, robots: Robots, tasks: Tasks, params: IncentiveParams
    ) -> int | None:
        """The next task id of robot `robot_id`, or ``None`` to fly home.

        `robots` holds the deciding robot's own state now and its peers' next-free
        states as it knows them; `tasks` the open tasks as it knows them (released,
        not yet taken, deadline not passed). The simulator calls this only when the
        robot has at least one feasible task, and rejects an infeasible choice.
        """
        raise NotImplementedError(f"{type(self).__name__} is not a decentralized method")

    def know_mission(
        self, tasks: Tasks, depot: np.ndarray, capacity: int, speed: float, horizon: float
    ) -> None:
        """Called by a live agent, once, with the tasks every robot is given at the
        start (the simulator passes them in :meth:`start`'s scenario)."""

    def plan(self, scenario: Scenario) -> Plan:
        """Routes for the whole fleet (centralized methods only)."""
        raise NotImplementedError(f"{type(self).__name__} is not a centralized method")


class DecMRTA(Method):
    """Dec-MRTA: each robot solves the maximum weight matching of the swarm's
    robot-task bigraph (Eq. (1) incentives) and takes its own match
    (:func:`allocator.decide`, Algorithm 1 of Ghassemi, DePauw & Chowdhury)."""

    name = "dec"

    def decide(
        self, robot_id: int, robots: Robots, tasks: Tasks, params: IncentiveParams
    ) -> int | None:
        return allocator.decide(robot_id, robots, tasks, params, reuse=self.reuse).task_id


class DecPlus(Method):
    """dec-plus: Dec-MRTA's per-robot matching with deadline urgency gated by the
    fleet's load, and whole sorties of a shared decomposition under overload
    (:func:`allocator.decision_plus.decide_plus`, where it departs from the paper
    and why). Options are the fields of :class:`allocator.decision_plus.PlusParams`.

    Each robot keeps its own :class:`allocator.sortie_mode.SortieBook`. The book is
    cut once from the tasks known at the start, which every robot is given alike
    (so all cut the same sorties, and the cut is made once for all of them); a
    live agent passes them in :meth:`know_mission` (without that, the book is cut
    from the robot's first view, which its peers' first claims may already lack).
    """

    name = "dec-plus"

    def __init__(self, **options: float) -> None:
        from allocator.decision_plus import PlusParams

        self.plus = PlusParams(**options)
        self._first: Any = None  # the book cut from the tasks known at the start
        self._books: dict[int, Any] = {}

    def start(self, scenario: Scenario | None, robots: int, seed: int) -> None:
        self._first, self._books = None, {}
        if scenario is None:
            # A live agent (uav_bridge.agent) has no Scenario: decide_plus then
            # takes the horizon from the open deadlines (capped at the horizon)
            # and the sortie size from the fullest payload in the swarm's state.
            return
        t = scenario.tasks
        known = t.release <= 0.0
        self.know_mission(
            Tasks(t.position[known], t.deadline[known], t.ids[known]),
            np.asarray(scenario.depot, dtype=float).reshape(-1, 2)[0],
            scenario.fleet.capacity,
            scenario.fleet.speed,
            scenario.horizon,
        )

    def know_mission(
        self, tasks: Tasks, depot: np.ndarray, capacity: int, speed: float, horizon: float
    ) -> None:
        from dataclasses import replace

        # the mission's horizon and sortie size, which a robot knows before it starts
        if self.plus.horizon is None:
            self.plus = replace(self.plus, horizon=float(horizon))
        if self.plus.capacity is None:
            self.plus = replace(self.plus, capacity=float(capacity))
        if self._first is None:
            self._first = self._cut(tasks, depot, capacity, speed)

    def _cut(self, tasks: Tasks, depot: np.ndarray, capacity: float, speed: float) -> Any:
        from allocator.sortie_mode import SortieBook

        return SortieBook.cut(
            tasks,
            depot,
            max(int(capacity), 1),
            speed=speed,
            neighbours=int(self.plus.sortie_neighbours),
            deadline_weight=self.plus.sortie_deadline_weight,
        )

    def decide(
        self, robot_id: int, robots: Robots, tasks: Tasks, params: IncentiveParams
    ) -> int | None:
        from allocator.decision_plus import decide_plus

        book = self._books.get(robot_id)
        if book is None:
            if self._first is None:
                r = int(np.flatnonzero(robots.ids == robot_id)[0])
                kits = self.plus.capacity or float(robots.payload.max())
                self._first = self._cut(tasks, robots.depot[r], kits, float(robots.speed[r]))
            book = self._books[robot_id] = self._first.for_robot()
        decision = decide_plus(
            robot_id, robots, tasks, params, self.plus, reuse=self.reuse, book=book
        )
        return decision.task_id


class RndFeas(Method):
    """RND-Feas: a uniform random choice among the robot's feasible tasks (seeded),
    the random baseline of the paper."""

    name = "rnd"

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def start(self, scenario: Scenario, robots: int, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def decide(
        self, robot_id: int, robots: Robots, tasks: Tasks, params: IncentiveParams
    ) -> int | None:
        r = int(np.flatnonzero(robots.ids == robot_id)[0])
        options = np.flatnonzero(allocator.feasible_row(robots, r, tasks, params))
        if options.size == 0:
            return None
        return int(tasks.ids[options[self._rng.integers(options.size)]])


METHODS: dict[str, str | type[Method]] = {
    "dec": DecMRTA,
    "dec-plus": DecPlus,
    "rnd": RndFeas,
    "ilp": "mission.centralized:IlpMethod",
    "vrp": "mission.centralized:VrpMethod",
}
"""Method name -> class, or ``"module:Class"`` imported on first use."""


def make_method(method: str | Method, **options: Any) -> Method:
    """A method instance from its name in :data:`METHODS` (or the instance itself)."""
    load_solver()  # before the run: its first decision would pay the import otherwise
    if isinstance(method, Method):
        return method
    entry = METHODS.get(method)
    if entry is None:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    if isinstance(entry, str):
        module, _, cls = entry.partition(":")
        entry = getattr(importlib.import_module(module), cls)
    try:
        return entry(**options)
    except TypeError as exc:
        raise ValueError(f"method {method!r}: bad option ({exc})") from None
