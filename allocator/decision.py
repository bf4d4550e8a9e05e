"""One robot's Dec-MRTA decision (Algorithm 1 of the paper)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from .incentive import (
    DEFAULT_PARAMS,
    IncentiveGraph,
    _active,
    _row,
    _shared_depot_distance,
    _swarm_weights,
    incentive_graph,
)
from .matching import _match_positive
from .state import IncentiveParams, Robots, Tasks
from .weight_cache import thread_cache

__all__ = ["Allocation", "Decision", "Reason", "allocate", "decide"]

# Robots x tasks from which a decision reuses weight rows (allocator.weight_cache):
# at 10 x 100 computing them afresh is faster, at 50 x 500 reusing them is.
CACHE_FROM = 10_000


class Reason(StrEnum):
    """Why a decision came out as it did."""

    MATCHED = "matched"
    NO_PAYLOAD = "no_payload"
    NO_RANGE = "no_range"
    NO_FEASIBLE_TASK = "no_feasible_task"
    UNMATCHED = "unmatched"
    SORTIE = "sortie"  # dec-plus under overload: the next victim of its sortie


@dataclass(frozen=True)
class Decision:
    """What robot `robot_id` does next.

    ``task_id is None`` means: return to the depot (or stay there), refill the
    payload and the battery, and decide again.
    """

    robot_id: int
    task_id: int | None
    reason: Reason
    finish_time: float = float("nan")
    incentive: float = 0.0

    @property
    def returns_to_depot(self) -> bool:
        return self.task_id is None


@dataclass(frozen=True, eq=False)
class Allocation:
    """A maximum weight matching of the whole robot-task bigraph.

    Attributes
    ----------
    task_index : ndarray of int, shape (m,)
        Position in the `tasks` given to :func:`allocate` of each robot's task,
        or -1; robots in the order given.
    graph : IncentiveGraph
        The bigraph it was computed on.
    """

    task_index: np.ndarray
    graph: IncentiveGraph

    @property
    def total_weight(self) -> float:
        rows = np.flatnonzero(self.task_index >= 0)
        return float(self.graph.weights[rows, self.task_index[rows]].sum())


def _order(ids: np.ndarray) -> np.ndarray | None:
    if ids.size < 2 or (ids[1:] > ids[:-1]).all():
        return None
    return np.argsort(ids, kind="stable")


def _canonical_rows(robots: Robots, p: IncentiveParams) -> np.ndarray:
    """The robots that take part, in the order in which the matching takes them.

    That order is a function of the shared state alone, never of the order in
    which a robot happens to hold its peers and tasks, so that all robots
    computing on one state break ties alike: by the bound of Eq. (1) with
    d = 0, (l^r − ε)·exp(−t^r/α), largest first, and then by id. Richest rows
    first is also what keeps the solver's augmenting paths short.
    """
    rows = np.flatnonzero(_active(robots, p))
    order = _order(robots.ids[rows])
    if order is not None:
        rows = rows[order]
    bound = (robots.range_left[rows] - p.epsilon) * np.exp(
        (robots.free_time[rows] + p.service_time) * (-1.0 / p.alpha)
    )
    return rows[np.argsort(-bound, kind="stable")]


def allocate(robots: Robots, tasks: Tasks, params: IncentiveParams | None = None) -> Allocation:
    """Maximum weight matching of all robots to the open tasks (Algorithm 1, lines 5-10).

    Parameters
    ----------
    robots : Robots
        Next-free states of the swarm as the deciding robot knows them.
    tasks : Tasks
        Open tasks.
    params : IncentiveParams, optional
        Incentive parameters of Eq. (1).

    Returns
    -------
    Allocation
        The matching (robot -> task position or -1) and the graph it was solved on.

    Notes
    -----
    The bigraph holds every robot that takes part and the union of their feasible
    tasks; edge weights are the incentives of Eq. (1) (:func:`incentive_graph`).
    The matching is exact (:func:`max_weight_matching`) and uses only real edges.
    Ties are broken by a fixed order of robots (largest incentive bound first,
    then id) and by task id, so any robot that computes on the same state gets
    the same assignment; this includes the mission start, when all robots stand
    at the depot (the reference code's start-up sort is not used).
    """
    p = params if params is not None else DEFAULT_PARAMS
    graph = incentive_graph(robots, tasks, p)
    rows, cols = _canonical_rows(robots, p), _order(tasks.ids)
    w = graph.weights[rows] if cols is None else graph.weights[np.ix_(rows, cols)]
    canon = _match_positive(w, presorted=True)
    match = np.full(len(robots), -1, dtype=np.intp)
    hit = canon >= 0
    match[rows[hit]] = canon[hit] if cols is None else cols[canon[hit]]
    return Allocation(match, graph)


def _own_row(
    robot_id: int, robots: Robots, tasks: Tasks, p: IncentiveParams
) -> tuple[int, Decision | None, np.ndarray | None, np.ndarray | None]:
    """The deciding robot's index; its decision when it has nothing to match (no
    payload, no range, no feasible task of positive incentive); the tasks' depot
    distances and its finish time at each (None without payload or range).

    Its own row first: a robot with no edge of positive incentive need not
    build the m x n graph of the whole swarm.
    """
    where = np.flatnonzero(robots.ids == robot_id)
    if where.size == 0:
        raise ValueError(f"robot_id {robot_id} is not among robots.ids")
    r = int(where[0])
    if robots.payload[r] <= 0:
        return r, Decision(robot_id, None, Reason.NO_PAYLOAD), None, None
    if robots.range_left[r] <= p.epsilon:
        return r, Decision(robot_id, None, Reason.NO_RANGE), None, None
    d0 = _shared_depot_distance(robots, tasks)
    finish, excess = _row(robots, r, tasks, p, d0)
    in_time = finish <= tasks.deadline
    if not (in_time & (excess > 0)).any():
        why = Reason.NO_RANGE if in_time.any() else Reason.NO_FEASIBLE_TASK
        return r, Decision(robot_id, None, why), d0, finish
    return r, None, d0, finish


def decide(
    robot_id: int,
    robots: Robots,
    tasks: Tasks,
    params: IncentiveParams | None = None,
    *,
    reuse: bool = True,
) -> Decision:
    """The Dec-MRTA decision of one robot at its decision time (Algorithm 1).

    The robot builds the bigraph of the whole swarm and the open tasks, solves the
    maximum weight matching, and takes its own match. It returns to the depot
    when it has no payload, no range to spare, no feasible task, or when the
    matching gives all its feasible tasks to others.

    Parameters
    ----------
    robot_id : int
        Id of the deciding robot in ``robots.ids``.
    robots : Robots
        Its own state (now) and its peers' next-free states (as last shared).
    tasks : Tasks
        Open tasks as it knows them.
    params : IncentiveParams, optional
        Incentive parameters of Eq. (1).
    reuse : bool, default True
        Reuse weight rows of earlier decisions in this thread (Notes). A caller
        whose thread decides a few times with mostly new rows (a live agent)
        passes False: the cache would hold memory and save no time.

    Returns
    -------
    Decision
        The task to take next (with its finish time and incentive), or a return
        to the depot with the reason.

    Raises
    ------
    ValueError
        If `robot_id` is not among ``robots.ids``.

    Notes
    -----
    Successive decisions share work: the weight row of a robot whose state
    (position, next-free time, range, speed, depot) and tasks are as at an
    earlier decision in the same thread is reused, not recomputed
    (:mod:`allocator.weight_cache`); it is the same row bit for bit, so the
    decision is a function of its arguments alone. The matching is solved on the
    rows that take part and the columns that can hold a maximum weight matching.

    References
    ----------
    .. [1] P. Ghassemi, D. DePauw, S. Chowdhury, "Decentralized Dynamic Task
       Allocation in Swarm Robotic Systems for Disaster Response", Algorithm 1.
    """
    p = params if params is not None else DEFAULT_PARAMS
    r, idle, d0, finish = _own_row(robot_id, robots, tasks, p)
    if idle is not None:
        return idle
    rows, cols = _canonical_rows(robots, p), _order(tasks.ids)
    # Rows of robots whose state is as at an earlier decision are reused (exactly);
    # on small arrays the bookkeeping costs more than the arithmetic it saves.
    w = None
    if reuse and rows.size * len(tasks) >= CACHE_FROM:
        w = thread_cache().weights(robots, rows, tasks, cols, p)
    if w is None:
        w = _swarm_weights(robots, rows, tasks, cols, p, d0)
    k = int(np.flatnonzero(rows == r)[0])
    j = int(_match_positive(w, presorted=True)[k])
    if j < 0:
        return Decision(robot_id, None, Reason.UNMATCHED)
    i = j if cols is None else int(cols[j])
    return Decision(robot_id, int(tasks.ids[i]), Reason.MATCHED, float(finish[i]), float(w[k, j]))
