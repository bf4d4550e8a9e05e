"""Incentive model and feasibility of Dec-MRTA (Eq. (1) and ``getFeasibleTask``)."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .state import IncentiveParams, Robots, Tasks

__all__ = ["IncentiveGraph", "feasible_row", "incentive_graph"]


@dataclass(frozen=True, eq=False)
class IncentiveGraph:
    """The weighted robot-task bigraph of one decision, as dense arrays.

    Attributes
    ----------
    weights : ndarray, shape (m, n)
        :math:`w_{ri}` of Eq. (1); 0 where there is no edge.
    finish_time : ndarray, shape (m, n)
        :math:`t_i^r`, the global time at which robot r would finish task i if it
        took it next, minutes.
    range_margin : ndarray, shape (m, n)
        :math:`\\Delta_r = l^r - (d_{ri} + d_{i0})`, the range left after the task
        and the flight back to the depot, km.
    feasible : ndarray of bool, shape (m, n)
        The edge set: the robot takes part, :math:`t_i^r \\le \\delta_i` and
        :math:`\\Delta_r \\ge \\epsilon`.
    active : ndarray of bool, shape (m,)
        Robots that take part at all (payload left and range to spare).
    """

    weights: np.ndarray
    finish_time: np.ndarray
    range_margin: np.ndarray
    feasible: np.ndarray
    active: np.ndarray


class _Scratch(threading.local):
    """Reusable m x n buffers for the decision hot path.

    Fresh arrays of this size come from mmap and pay a page fault per 4 KiB on
    first touch, which made a 100 x 1000 decision three times slower than the
    arithmetic itself. One set per thread keeps decisions reentrant.
    """

    def __init__(self) -> None:
        self.floats = np.empty((2, 0))
        self.flags = np.empty(0, dtype=bool)

    def take(self, m: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = m * n
        if self.floats.shape[1] < k:
            self.floats = np.empty((2, max(k, 2 * self.floats.shape[1])))
            self.flags = np.empty(self.floats.shape[1], dtype=bool)
        f = self.floats[:, :k].reshape(2, m, n)
        return f[0], f[1], self.flags[:k].reshape(m, n)


_scratch = _Scratch()
DEFAULT_PARAMS = IncentiveParams()


def _one_depot(depot: np.ndarray) -> np.ndarray | None:
    """The depot these robots share (the usual case), or None when they differ."""
    if len(depot) and not (depot == depot[0]).all():
        return None
    return depot[0] if len(depot) else np.zeros(2)


def _depot_distance(robots: Robots, rows: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d_i0 for the robots at `rows`: an n-vector when they share one depot, else a
    len(rows) x n array."""
    depot = robots.depot[rows]
    ref = _one_depot(depot)
    if ref is None:
        return _distance(x, y, depot[:, 0:1], depot[:, 1:2])
    return _distance(x, y, ref[0], ref[1])


def _distance(x: np.ndarray, y: np.ndarray, x0, y0) -> np.ndarray:
    """Planar distance from (x0, y0), as the reference implementation measures it;
    as sqrt(dx² + dy²) rather than hypot, which is several times slower."""
    dx = x - x0
    dx *= dx
    dy = y - y0
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


def _shared_depot_distance(robots: Robots, tasks: Tasks) -> np.ndarray | None:
    """d_i0 of every task when all robots share one depot, else None."""
    ref = _one_depot(robots.depot) if len(robots) else None
    return None if ref is None else _distance(tasks.x, tasks.y, ref[0], ref[1])


def _outer_difference(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out[r, j] = a[j] - b[r].

    On large arrays as the rank-2 product [1, -b] @ [a; 1]: both products are
    exact (by 1) and a single sum is rounded, so it is the correctly rounded
    difference, bit for bit what ``a - b[:, None]`` gives, and BLAS writes it
    about three times as fast as numpy's broadcasting loop. Small arrays do not
    repay the call.
    """
    if out.size < 8192:
        np.subtract(a, b[:, None], out=out)
        return
    left = np.empty((len(b), 2))
    left[:, 0] = 1.0
    np.negative(b, out=left[:, 1])
    right = np.empty((2, len(a)))
    right[0] = a
    right[1] = 1.0
    np.matmul(left, right, out=out)


def _fill(
    robots: Robots,
    rows: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    deadline: np.ndarray,
    p: IncentiveParams,
    finish: np.ndarray,
    excess: np.ndarray,
    on_time: np.ndarray,
    weights: np.ndarray | None = None,
    d0: np.ndarray | None = None,
) -> None:
    """Eq. (1) for the robots at `rows` and the tasks at (x, y, deadline).

    Writes t_i^r into `finish`, Δ_r − ε into `excess`, t_i^r <= δ_i into
    `on_time`, and exp(−t/α)·(Δ − ε)·[on time] into `weights`; by default the
    weights overwrite `finish`, one m x n pass fewer on the hot path. Entries with
    Δ < ε come out negative: the matching reads entries <= 0 as no edge, and
    :func:`incentive_graph` masks them. Every pass is an elementwise operation
    or an exact outer difference (:func:`_outer_difference`), so a row computed
    here agrees with :func:`_row` to the last bit, whatever the array's size.
    """
    pos = robots.position[rows]
    _outer_difference(x, pos[:, 0], finish)
    finish *= finish
    _outer_difference(y, pos[:, 1], excess)  # dy² in the excess buffer, for now
    excess *= excess
    finish += excess
    np.sqrt(finish, out=finish)  # d_ri
    reserve = robots.range_left[rows] - p.epsilon
    if d0 is None:
        d0 = _depot_distance(robots, rows, x, y)
    if d0.ndim == 1:
        _outer_difference(-d0, -reserve, excess)  # l^r − ε − d_i0
    else:
        np.subtract(reserve[:, None], d0, out=excess)
    excess -= finish
    speed = robots.speed[rows]
    # one speed for all (the usual case) makes this a scalar pass, about twice as fast
    if len(speed) and (speed == speed[0]).all():
        finish *= 1.0 / speed[0]
    else:
        finish *= (1.0 / speed)[:, None]
    finish += (robots.free_time[rows] + p.service_time)[:, None]
    np.less_equal(finish, deadline, out=on_time)
    w = finish if weights is None else weights
    np.multiply(finish, -1.0 / p.alpha, out=w)
    np.exp(w, out=w)
    w *= excess
    w *= on_time


def _row(
    robots: Robots, r: int, tasks: Tasks, p: IncentiveParams, d0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """t_i^r and Δ_r − ε of robot row `r` alone (`d0`: the tasks' shared depot
    distances, when known), with the arithmetic of :func:`_fill`, so that a row
    checked here agrees with the graph to the last bit."""
    d = _distance(tasks.x, tasks.y, robots.position[r, 0], robots.position[r, 1])
    if d0 is None:
        d0 = _distance(tasks.x, tasks.y, robots.depot[r, 0], robots.depot[r, 1])
    excess = (robots.range_left[r] - p.epsilon) - d0
    excess -= d
    finish = d * (1.0 / robots.speed[r])
    finish += robots.free_time[r] + p.service_time
    return finish, excess


def feasible_row(
    robots: Robots,
    r: int,
    tasks: Tasks,
    params: IncentiveParams | None = None,
    *,
    tol: float = 0.0,
) -> np.ndarray:
    r"""The edge set of Eq. (1) for one robot: the tasks it can take next.

    Task i is feasible for robot row `r` when the robot takes part (payload left,
    range beyond :math:`\epsilon`), :math:`t_i^r \le \delta_i` and
    :math:`\Delta_r \ge \epsilon` (Algorithm 1, ``getFeasibleTask``); the same
    test as :func:`incentive_graph`, for 1 x n instead of m x n.

    Parameters
    ----------
    robots : Robots
    r : int
        Row of the robot in `robots` (a position, not an id).
    tasks : Tasks
    params : IncentiveParams, optional
    tol : float, default 0
        Slack on both inequalities (minutes and km), for checking a choice
        made earlier against rounding.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    p = params if params is not None else DEFAULT_PARAMS
    if robots.payload[r] <= 0 or robots.range_left[r] <= p.epsilon or len(tasks) == 0:
        return np.zeros(len(tasks), dtype=bool)
    finish, excess = _row(robots, r, tasks, p)
    return (finish <= tasks.deadline + tol) & (excess >= -tol)


def _active(robots: Robots, p: IncentiveParams) -> np.ndarray:
    return (robots.payload > 0) & (robots.range_left > p.epsilon)


def _swarm_weights(
    robots: Robots,
    rows: np.ndarray,
    tasks: Tasks,
    order: np.ndarray | None,
    p: IncentiveParams,
    d0: np.ndarray | None = None,
) -> np.ndarray:
    """The weights of Eq. (1) for the robots at `rows` and the tasks in `order` (all,
    as given, when None), into thread-local buffers valid until the next call.

    This is the decision's hot path: only robots that take part, and only the
    weights (entries <= 0 are no edge), so that one decision costs about a dozen
    passes over the array.
    """
    x, y, deadline = tasks.x, tasks.y, tasks.deadline
    if order is not None:
        x, y, deadline = x[order], y[order], deadline[order]
        d0 = None if d0 is None else d0[order]
    finish, excess, on_time = _scratch.take(len(rows), len(x))
    _fill(robots, rows, x, y, deadline, p, finish, excess, on_time, d0=d0)
    return finish


def incentive_graph(
    robots: Robots, tasks: Tasks, params: IncentiveParams | None = None
) -> IncentiveGraph:
    r"""Incentives of all robots for all open tasks, Eq. (1) of the paper.

    .. math::

        w_{ri} = \max(0, \Delta_r - \epsilon)\, e^{-t_i^r/\alpha}
        \quad\text{if } t_i^r \le \delta_i \text{ and } \Delta_r \ge \epsilon,
        \qquad \Delta_r = l^r - (d_{ri} + d_{i0}),

    and no edge otherwise. :math:`d_{ri}` runs from the robot's next-free position
    to task i and :math:`d_{i0}` from the task to the robot's depot (planar
    Euclidean, as in the reference implementation); :math:`t_i^r` is the robot's
    next-free time plus :math:`d_{ri}` over its speed plus the service time.
    Only robots with payload > 0 and range beyond :math:`\epsilon` take part
    (Algorithm 1, ``getFeasibleTask``).

    Parameters
    ----------
    robots : Robots
        Next-free states of the m robots.
    tasks : Tasks
        The n open tasks.
    params : IncentiveParams, optional
        :math:`\epsilon`, :math:`\alpha` and the service time; the paper's
        defaults (0, 300 minutes, 0) when omitted.

    Returns
    -------
    IncentiveGraph
        Weights, finish times, range margins and the feasibility mask, m x n.

    References
    ----------
    .. [1] P. Ghassemi, D. DePauw, S. Chowdhury, "Decentralized Dynamic Task
       Allocation in Swarm Robotic Systems for Disaster Response", Eq. (1) and
       Algorithm 1.
    """
    p = params if params is not None else DEFAULT_PARAMS
    m, n = len(robots), len(tasks)
    finish, excess, weights = np.empty((3, m, n))
    feasible = np.empty((m, n), dtype=bool)
    _fill(
        robots, np.arange(m), tasks.x, tasks.y, tasks.deadline, p, finish, excess, feasible, weights
    )
    active = _active(robots, p)
    feasible &= excess >= 0
    feasible &= active[:, None]
    weights[~feasible] = 0.0
    excess += p.epsilon
    return IncentiveGraph(weights, finish, excess, feasible, active)
