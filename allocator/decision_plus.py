"""dec-plus: one robot's decision, Dec-MRTA's matching with sortie-aware incentives and
deadline urgency gated by the fleet's load, and whole shared sorties under overload.

The decision keeps the paper's shape: a robot, at its own decision time, builds the
bigraph of the whole swarm (its own state now, its peers' next-free states as last
shared) and the open tasks it knows, solves the maximum weight matching and takes its
own match, or flies home. Only the weights differ from Eq. (1); see
:func:`decide_plus` for what, why and what it builds on.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, fields, replace
from numbers import Real

import numpy as np
from scipy.spatial import cKDTree

from .decision import CACHE_FROM, Decision, Reason, _canonical_rows, _order, _own_row, decide
from .incentive import DEFAULT_PARAMS
from .latest_start import latest_starts
from .matching import _match_positive
from .sortie_mode import SortieBook, decide_sortie
from .state import IncentiveParams, Robots, Tasks
from .weight_cache import WeightCache, _state

__all__ = ["PlusParams", "decide_plus", "plus_weights"]


@dataclass(frozen=True)
class PlusParams:
    """Settings of dec-plus beyond Eq. (1) (defaults tuned on n1000_run_1 and
    generated scenarios of seeds 0-4 only).

    Parameters
    ----------
    urgency : float, default 4
        Largest boost of a task's weights: a task about to become unreachable
        weighs up to ``1 + urgency`` times its incentive.
    urgency_scale : float, default 10
        Minutes of slack over which the boost decays by a factor e.
    load_knee : float, default 1
        Fleet load (open tasks over the deliveries the fleet can still make) at
        which the urgency boost is halved.
    load_width : float, default 0.1
        Width of the gate's logistic step around the knee.
    km_per_kit : float, optional
        Flight per delivery besides its share of the depot legs, km: the pace in
        the fleet's estimate of the deliveries it can still make. When not given,
        `hop` times the mean distance from an open task to its nearest open
        neighbour: clustered villages (neighbours 0.15 km apart) take far less
        flight per victim than the flood sets (0.6-0.9 km), and a fixed 1 km
        called a 5-robot village case overloaded that the fleet can nearly clear.
    hop : float, default 2
        Flight between two deliveries over the nearest-neighbour spacing (a sortie's
        next victim is seldom the nearest one).
    alpha : float, default 120
        Time scale of the incentive's exponential discount, minutes (Eq. (1)'s
        alpha is the mission horizon, 300).
    horizon : float, optional
        End of the mission, minutes; the latest open deadline when not given.
    capacity : float, optional
        Kits per sortie, Q; the largest payload on board when not given.
    peers_within : float, default inf
        Only peers next free within this many minutes of the deciding robot take
        part in its matching (inf: all, as in the paper). Fewer rows make the
        matching cheaper (with ``top=0``, 15 cost 1.8x dec at 100 x 1000 instead
        of 2.5x, with n1000_run_1 within 0.01); `top` is the cheaper lever.
    top : int, default 8
        With at least 4 `top` robots, the matching is first solved on the union of
        every robot's `top` best tasks, and exactly only when that leaves the
        deciding robot without a task (0: always exactly). The boost makes robots
        compete for the same urgent tasks, which made the exact solve 3x slower
        than on Eq. (1)'s weights; 8 keeps the decision at about dec's cost at
        100 x 1000, with n1000_run_1 at 50 and 100 robots unchanged.
    fallback_load : float, default 1.6
        Fleet load above which the robot takes dec's decision (Eq. (1) as in the
        paper) instead (inf: never). On the tuned 5-robot edge-depot cases (load
        1.5-1.8) the shared flight home and the shorter time scale lost up to 2 %
        to dec; from 1.6 they hold dec's figure. The price: n1000_run_1 at 10
        robots (load 2.3) is dec's 0.644 instead of 0.657.
    backward_schedule : bool, default True
        Take a task's slack from the fleet's backward schedule
        (:func:`allocator.latest_start.latest_starts`) when that schedule fits:
        then the slack is the earlier of the task's own and its latest start, and
        the load gate is open (False: the task's own slack and the gate alone).
    sortie_load : float, default 1
        Fleet load above which a robot with a :class:`allocator.sortie_mode.SortieBook`
        flies whole sorties of it (:func:`allocator.sortie_mode.decide_sortie`)
        instead of matching (inf: never). Without a book, `fallback_load` applies.
    sortie_by_deadline : bool, default True
        Compare `sortie_load` with the fleet's load by deadline too
        (:func:`_demand_load`: the tasks due by a deadline over the deliveries
        the fleet can make by then, at the worst deadline): a fleet that can serve
        its tasks by the end of the mission but not those due by minute 180 is
        overloaded until then. On the tuned cases it wins one (villages seed 3
        with 5 robots, 0.855 to 0.880) and loses none.
    sortie_neighbours : int, default 20
        Nearest tasks each task may be joined with when the book is cut
        (:func:`allocator.sorties.savings_sorties`).
    sortie_deadline_weight : float, default 0.03
        Penalty of a join per kilometre of flight between the two deadlines, km/km
        (:func:`allocator.sorties.savings_sorties`): 0.03 keeps a victim due within
        the hour out of a sortie of victims due at the end, on the tuned
        urgent-victim cases.
    """

    urgency: float = 4.0
    urgency_scale: float = 10.0
    load_knee: float = 1.0
    load_width: float = 0.1
    km_per_kit: float | None = None
    hop: float = 2.0
    alpha: float = 120.0
    horizon: float | None = None
    capacity: float | None = None
    peers_within: float = float("inf")
    top: int = 8
    fallback_load: float = 1.6
    backward_schedule: bool = True
    sortie_load: float = 1.0
    sortie_by_deadline: bool = True
    sortie_neighbours: int = 20
    sortie_deadline_weight: float = 0.03

    def __post_init__(self) -> None:
        # options come from the command line as JSON values: a word where a number
        # or a flag belongs must be named, not fail inside numpy
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("backward_schedule", "sortie_by_deadline"):
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"PlusParams.{f.name} is {v!r}; it must be true or false")
            elif not (
                (v is None and f.default is None)
                or (isinstance(v, Real) and not isinstance(v, bool))
            ):
                raise ValueError(f"PlusParams.{f.name} is {v!r}; it must be a number")
        names = ("urgency", "urgency_scale", "load_knee", "load_width", "hop", "alpha")
        for name in names:
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PlusParams.{name} is {v}; it must be a finite number >= 0")
        for name in ("fallback_load", "sortie_load"):
            if not getattr(self, name) >= 0:
                raise ValueError(
                    f"PlusParams.{name} is {getattr(self, name)}; it must be >= 0 (inf: never)"
                )
        if int(self.sortie_neighbours) != self.sortie_neighbours or self.sortie_neighbours < 1:
            raise ValueError(
                f"PlusParams.sortie_neighbours is {self.sortie_neighbours}; "
                "it must be a whole number >= 1"
            )
        w = self.sortie_deadline_weight
        if not (np.isfinite(w) and w >= 0):
            raise ValueError(f"PlusParams.sortie_deadline_weight is {w}; it must be >= 0")
        for name in ("urgency_scale", "load_width", "alpha"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PlusParams.{name} must be positive")
        if int(self.top) != self.top or self.top < 0:
            raise ValueError(f"PlusParams.top is {self.top}; it must be a whole number >= 0")
        if not self.peers_within > 0:
            raise ValueError(f"PlusParams.peers_within is {self.peers_within}; it must be positive")
        if self.km_per_kit is not None and not (
            np.isfinite(self.km_per_kit) and self.km_per_kit >= 0
        ):
            raise ValueError(f"PlusParams.km_per_kit is {self.km_per_kit}; it must be >= 0")
        for name in ("horizon", "capacity"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"PlusParams.{name} is {v}; it must be positive")


DEFAULT_PLUS = PlusParams()

# Tasks sampled for the spacing of the open tasks (_spacing): within about 10 % of the
# exact mean at a tenth of its cost on 1000 tasks.
SPACING_SAMPLE = 64
# Widths of the gate's step under its knee below which the gate is taken as 1.
GATE_OPEN = 5.0


def _fill_plus(
    robots: Robots,
    rows: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    deadline: np.ndarray,
    p: IncentiveParams,
    out: np.ndarray,
) -> None:
    """dec-plus weights of the robots at `rows` for the tasks at (x, y, deadline), into
    `out`; `p.alpha` is dec-plus's time scale. Every pass is elementwise, so a row
    computed alone has the bits of the same row of a larger array (the cache relies
    on it)."""
    pos, dep = robots.position[rows], robots.depot[rows]
    d = np.hypot(x - pos[:, 0:1], y - pos[:, 1:2])
    d0 = np.hypot(x - dep[:, 0:1], y - dep[:, 1:2])
    reserve = (robots.range_left[rows] - p.epsilon)[:, None] - d
    ok = reserve - d0 >= 0.0  # Eq. (1)'s range test: task, then home
    # the flight home is shared by the kits still on board
    kits = np.maximum(robots.payload[rows], 1.0)[:, None]
    value = reserve - d0 / kits
    finish = d / robots.speed[rows][:, None]
    finish += (robots.free_time[rows] + p.service_time)[:, None]
    ok &= finish <= deadline
    np.multiply(finish, -1.0 / p.alpha, out=out)
    np.exp(out, out=out)
    out *= value
    out *= ok


class _PlusCache(WeightCache):
    """:class:`WeightCache` of dec-plus weights; the key holds the payload, which
    they read."""

    STATE_WIDTH = 8

    def _row_state(self, robots: Robots, rows: np.ndarray) -> np.ndarray:
        s = np.empty((rows.size, self.STATE_WIDTH))
        s[:, :7] = _state(robots, rows)
        s[:, 7] = robots.payload[rows]
        return s

    def _compute(self, robots: Robots, rows: np.ndarray, out: np.ndarray) -> None:
        _fill_plus(robots, rows, self.ux, self.uy, self.udl, self.params, out)


class _Local(threading.local):
    def __init__(self) -> None:
        self.cache = _PlusCache()


_local = _Local()


def plus_weights(
    robots: Robots,
    tasks: Tasks,
    params: IncentiveParams | None = None,
    plus: PlusParams | None = None,
) -> np.ndarray:
    """dec-plus's sortie-aware incentives of all robots for all tasks, m x n, before
    the urgency boost (0 where Eq. (1) has no edge); for tests and inspection."""
    p = params if params is not None else DEFAULT_PARAMS
    q = plus if plus is not None else DEFAULT_PLUS
    out = np.empty((len(robots), len(tasks)))
    rows = np.arange(len(robots))
    _fill_plus(robots, rows, tasks.x, tasks.y, tasks.deadline, replace(p, alpha=q.alpha), out)
    out[~((robots.payload > 0) & (robots.range_left > p.epsilon))] = 0.0
    return out


def _spacing(tasks: Tasks, upper: bool = False) -> float:
    """Mean distance from an open task to its nearest open neighbour, km (0 for one
    task), sampled on at most SPACING_SAMPLE tasks taken by id, so that every robot
    holding the same tasks gets the same figure.

    With `upper`, a bound from above at a tenth of the cost: each sampled task's
    distance to the nearest of as many other sampled tasks (a nearest neighbour is
    at most that far).
    """
    n = len(tasks)
    if n < 2:
        return 0.0
    order = _order(tasks.ids)
    step = max(1, n // SPACING_SAMPLE)
    probe = np.arange(0, n, step) if order is None else order[::step]
    px, py = tasks.x[probe], tasks.y[probe]
    if upper and step >= 2:
        # the tasks half a step on: none of them is a probe
        other = np.arange(step // 2, n, step) if order is None else order[step // 2 :: step]
        dx, dy = px[:, None] - tasks.x[other], py[:, None] - tasks.y[other]
        dx *= dx
        dy *= dy
        dx += dy
        return float(np.sqrt(dx.min(axis=1)).mean())
    pts = np.column_stack([tasks.x, tasks.y])
    # an unbalanced tree builds twice as fast, and it is queried only a few dozen times
    tree = cKDTree(pts, balanced_tree=False, compact_nodes=False)
    near, _ = tree.query(np.column_stack([px, py]), k=2)
    return float(near[:, 1].mean())


def _sortie_kits(robots: Robots, q: PlusParams) -> float:
    """Q: kits per sortie, given or the fullest payload in the swarm's state."""
    return q.capacity if q.capacity is not None else max(float(robots.payload.max()), 1.0)


def _between(tasks: Tasks, q: PlusParams, upper: bool = False) -> float:
    """Flight from one delivery to the next, km: `km_per_kit`, or `hop` times the
    open tasks' spacing (its bound from above with `upper`)."""
    return q.km_per_kit if q.km_per_kit is not None else q.hop * _spacing(tasks, upper)


def _load(
    robots: Robots,
    tasks: Tasks,
    d0: np.ndarray,
    now: float,
    q: PlusParams,
    between: float | None = None,
) -> float:
    """The fleet's load: open tasks over the deliveries it can still make.

    The fleet's remaining deliveries are its robots' remaining flight time over the
    flight one delivery takes: its share of a round trip to the depot (one per
    sortie of Q kits) and the flight between victims (`between`; by default
    `km_per_kit`, or `hop` times the open tasks' spacing). With ``between=0`` it
    is a lower bound of the load, which needs no spacing.
    """
    left = np.maximum(_horizon(tasks, q) - np.maximum(robots.free_time, now), 0.0)
    if between is None:
        between = _between(tasks, q)
    per_kit = 2.0 * float(d0.mean()) / _sortie_kits(robots, q) + between
    deliverable = float((left * robots.speed).sum()) / max(per_kit, 1e-9)
    return len(tasks) / max(deliverable, 1e-9)


def _demand_load(
    robots: Robots,
    tasks: Tasks,
    d0: np.ndarray,
    now: float,
    q: PlusParams,
    between: float,
) -> float:
    """The fleet's load by deadline: the largest, over the open tasks' deadlines t,
    of the tasks due by t over the deliveries the fleet can make by t (the
    processor-demand bound, Baruah et al., 1990), among the t by which every
    robot can fly a whole sortie. A load of 0.9 with half the tasks due in the
    first third of the mission is an overload until then."""
    horizon = _horizon(tasks, q)
    t = np.sort(np.minimum(tasks.deadline, horizon))
    free = np.maximum(robots.free_time, now)
    order = np.argsort(free)
    fs, vs = free[order], robots.speed[order]
    cv, cvf = np.cumsum(vs), np.cumsum(vs * fs)
    k = np.searchsorted(fs, t, side="right")
    flight = np.where(k > 0, t * cv[k - 1] - cvf[k - 1], 0.0)
    kits = _sortie_kits(robots, q)
    per_kit = 2.0 * float(d0.mean()) / kits + between
    deliverable = flight / max(per_kit, 1e-9)
    ok = deliverable >= robots.ids.size * kits
    if not ok.any():
        return 0.0
    due = np.arange(1, t.size + 1, dtype=float)
    return float((due[ok] / deliverable[ok]).max())


def _leave(book: SortieBook | None) -> None:
    """The robot decides by matching from here: whatever sortie it flew is over."""
    if book is not None:
        book.plan.clear()


def _horizon(tasks: Tasks, q: PlusParams) -> float:
    """End of the mission: given, or the latest open deadline."""
    return q.horizon if q.horizon is not None else float(tasks.deadline.max())


def _gate(load: float, q: PlusParams) -> float:
    """1 when the fleet can still deliver every open task, falling to 0 when it cannot."""
    z = min((load - q.load_knee) / q.load_width, 50.0)
    return 1.0 / (1.0 + float(np.exp(z)))


def _settled_gate(
    robots: Robots,
    tasks: Tasks,
    d0: np.ndarray,
    now: float,
    q: PlusParams,
    upper: float | None = None,
) -> float | None:
    """1 when even the load's bound from above (:func:`_spacing` with `upper`) is
    `GATE_OPEN` widths under the knee, where the gate is 1 within 0.7 %; None when
    the exact load is needed. Mid-mission with spare robots, the usual case, this
    spares the decision the nearest-neighbour search. `upper`: the flight between
    victims on that bound, when the caller has it."""
    if q.km_per_kit is not None:
        return None
    if upper is None:
        upper = _between(tasks, q, upper=True)
    high = _load(robots, tasks, d0, now, q, between=upper)
    return 1.0 if high <= q.load_knee - GATE_OPEN * q.load_width else None


def _own_match(w: np.ndarray, k: int, top: int) -> int:
    """Row k's column in a maximum weight matching of `w` (-1: none).

    Exact when `top` is 0. Else the matching is first solved on the union of every
    row's `top` best columns (most rows then compete for few tasks, and the solver
    gets through them several times faster than on the whole array); only when row
    k is left without a column there is the exact matching solved.
    """
    m, n = w.shape
    # with few robots the exact solve is cheap, and `top` of their tasks too few
    if top <= 0 or n <= 3 * m or 4 * top > m:
        return int(_match_positive(w, presorted=True)[k])
    # each row's `top`-th largest weight, exactly: the sampled estimate of the exact
    # matching's pruning keeps most columns at this small a share
    # (on the int64 view, where positive floats keep their order and the integer
    # partition is faster; at least the least positive float, so no non-edge is kept)
    tau = np.partition(w.view(np.int64), n - top, axis=1)[:, n - top]
    np.maximum(tau, 1, out=tau)
    cols = np.flatnonzero((w >= tau.view(np.float64)[:, None]).any(axis=0))
    j = int(_match_positive(w[:, cols], presorted=True)[k])
    if j >= 0:
        return int(cols[j])
    return int(_match_positive(w, presorted=True)[k])


def decide_plus(
    robot_id: int,
    robots: Robots,
    tasks: Tasks,
    params: IncentiveParams | None = None,
    plus: PlusParams | None = None,
    *,
    reuse: bool = True,
    book: SortieBook | None = None,
) -> Decision:
    r"""The dec-plus decision of one robot at its decision time.

    As :func:`allocator.decide` (Algorithm 1 of the paper): the robot builds the
    bigraph of the swarm and the open tasks, solves the maximum weight matching and
    takes its own match, or flies home when it has no payload, no range, no feasible
    task or no match. The edge set is Eq. (1)'s (a task is feasible when it is
    reached by its deadline with the range to fly home after it), so the same
    choices are legal; the weights differ in four ways, and under overload the
    decision is made for whole sorties (item 5).

    1. *The flight home is shared by the kits on board.* Eq. (1) weighs a task by
       the range left after it and the flight home, :math:`l^r - d_{ri} - d_{i0}`,
       as if every task ended a sortie; a robot with k kits flies home once for k
       tasks, so here :math:`l^r - d_{ri} - d_{i0}/k`. The paper's form pulls a
       robot with kits to spare back towards the depot at every step (a zig-zag);
       with the share, far victims are served in one sortie. This is the cost
       allocation of a tour's fixed cost over its stops, as in savings-based
       routing (Clarke & Wright, 1964).
    2. *A shorter time scale,* :math:`\alpha = 120` min instead of the horizon, so
       that near tasks count for more than the range they leave: with (1), range
       differences are small next to the range itself.
    3. *Deadline urgency gated by the fleet's load.* Every weight of task i is
       multiplied by :math:`1 + g \kappa e^{-s_i/\tau}`, where :math:`s_i` is the
       task's slack (its deadline minus the earliest time this robot, or a robot
       leaving the depot now, can be there) and g in [0, 1] a logistic gate on the
       fleet's load (open tasks over the deliveries the fleet can still make in
       the time left, :func:`_gate`). Urgency first is least-slack / earliest
       deadline first scheduling (Liu & Layland, 1973), which is optimal when
       everything can be served and collapses under overload (Locke, 1986): with
       10 robots on the 1000-task set an ungated boost halves the tasks done. So
       when the fleet cannot serve every task, the throughput of Eq. (1) decides.
    4. *The slack of the work before a deadline.* A task's own slack ignores the
       victims due with it: a village of forty cut off at once needs forty
       deliveries' flight before then, and each victim's slack runs out only when
       that flight can no longer be made. So the fleet's work is scheduled
       backwards from the deadlines (:func:`allocator.latest_start.latest_starts`),
       and when that schedule fits (no task must have begun before now, the
       processor-demand test of earliest-deadline-first scheduling, Baruah et
       al., 1990), a task's slack is the earlier of its own and its latest start,
       and the gate is open: the fleet can serve everything, so urgency costs it
       no throughput. On the tuned village cases with 5 robots this serves the
       village cut off first whole; when the schedule does not fit, nothing changes.

    5. *Whole sorties under overload.* With a `book` and the fleet's load above
       ``sortie_load`` (over the mission, or by its worst deadline with
       ``sortie_by_deadline``: :func:`_demand_load`, the processor-demand bound of
       Baruah et al., 1990), the robot no longer matches victims one at a time: it flies
       whole sorties of the mission's savings decomposition (Clarke & Wright, 1964;
       :func:`allocator.sorties.savings_sorties`), leaving those too costly per kit
       for the fleet's remaining flight and flying the one due first of the rest
       (:func:`allocator.sortie_mode.decide_sortie`; best-effort scheduling under
       overload, Locke, 1986). A fleet that chains each victim to its last eats the
       field from the depot outwards, and its sorties end at their farthest victim:
       on n1000_run_1 with 10 robots dec flies 3.08 km per kit and a centralized
       planner 2.91, which is the whole gap between their 0.644 and 0.686 (OR-Tools,
       60 s). In sortie mode it is 0.681. Every robot cuts the same sorties from the tasks
       known at the start, so no message beyond dec's is needed: a sortie with a
       victim claimed or served is not started again. Once tasks are released
       during the mission the book is stale (robots learning of them at different
       times would cut them differently) and items 1-4 decide again.

    Everything is computed from the arguments: the communication model (what the
    robot knows of its peers and of the tasks) is the caller's, as for ``dec``.

    Parameters
    ----------
    robot_id : int
        Id of the deciding robot in ``robots.ids``.
    robots : Robots
        Its own state (now) and its peers' next-free states (as last shared);
        its free time is its decision time.
    tasks : Tasks
        Open tasks as it knows them.
    params : IncentiveParams, optional
        Eq. (1)'s epsilon and service time (its alpha is replaced by dec-plus's).
    plus : PlusParams, optional
        dec-plus's settings.
    reuse : bool, default True
        Reuse weight rows of earlier decisions in this thread, as
        :func:`allocator.decide`'s keyword of the same name.
    book : SortieBook, optional
        The robot's memory of the mission's sorties. With it, a fleet loaded
        beyond ``sortie_load`` flies whole sorties
        (:func:`allocator.sortie_mode.decide_sortie`); without it, or once tasks
        were released after the book was cut, a fleet loaded beyond
        ``fallback_load`` takes dec's decision.

    Returns
    -------
    Decision
        The task to take next (with its finish time and weight), or a return to
        the depot with the reason.

    Raises
    ------
    ValueError
        If `robot_id` is not among ``robots.ids``.

    Notes
    -----
    Weight rows are reused between decisions as by ``dec``
    (:mod:`allocator.weight_cache`, keyed here on the payload too), so a decision
    costs one or two new rows, the urgency pass and the matching. The matching is
    solved on each robot's `top` best tasks first (:class:`PlusParams`), exactly
    when that leaves the deciding robot without one; with the default the choice
    is its row of a maximum weight matching of the pruned bigraph, which on
    mid-mission states is almost always the exact one. The load costs a bound
    from below (far overloaded: dec's decision at once) and one from above (an
    open gate, the usual case with spare robots); only between them the sampled
    nearest-neighbour search. The backward schedule is one sort of the open
    deadlines and a few passes over them. At 100 x 1000 a decision costs about 1.1x dec's
    (``benchmarks/allocator.py``).

    References
    ----------
    .. [1] P. Ghassemi, D. DePauw, S. Chowdhury, "Decentralized Dynamic Task
       Allocation in Swarm Robotic Systems for Disaster Response", Algorithm 1.
    .. [2] G. Clarke, J. W. Wright, "Scheduling of vehicles from a central depot to
       a number of delivery points", Operations Research 12(4), 1964.
    .. [3] C. L. Liu, J. W. Layland, "Scheduling algorithms for multiprogramming in
       a hard-real-time environment", J. ACM 20(1), 1973.
    .. [4] C. D. Locke, "Best-effort decision making for real-time scheduling",
       PhD thesis, Carnegie Mellon University, 1986.
    .. [5] S. K. Baruah, L. E. Rosier, R. R. Howell, "Algorithms and complexity
       concerning the preemptive scheduling of periodic, real-time tasks on one
       processor", Real-Time Systems 2(4), 1990.
    """
    p = params if params is not None else DEFAULT_PARAMS
    q = plus if plus is not None else DEFAULT_PLUS
    r, idle, d0, finish = _own_row(robot_id, robots, tasks, p)
    if idle is not None:
        return idle
    now = float(robots.free_time[r])
    # (whether the book still holds is asked only when it would be used: the set
    # test costs 24 us, a twentieth of a decision at 100 x 1000)
    sorties = book is not None and not book.stale and np.isfinite(q.sortie_load)
    # the bound without the flight between victims settles a far overloaded fleet
    # without the spacing's nearest-neighbour search
    low = _load(robots, tasks, d0, now, q, between=0.0)
    low_due = low
    if sorties and q.sortie_by_deadline and low <= q.sortie_load:
        # (sorting the deadlines: 34 us at 100 x 1000, a sixteenth of a decision)
        low_due = _demand_load(robots, tasks, d0, now, q, between=0.0)
    if sorties and low_due > q.sortie_load and book.holds(tasks):
        return decide_sortie(robot_id, robots, tasks, p, book, horizon=_horizon(tasks, q))
    if low > q.fallback_load:
        _leave(book)
        return decide(robot_id, robots, tasks, p, reuse=reuse)
    # the flight between victims on the spacing's bound from above, which settles an
    # open gate without the exact spacing and then serves the backward schedule too
    between = None if q.km_per_kit is not None else _between(tasks, q, upper=True)
    g = _settled_gate(robots, tasks, d0, now, q, between)
    if sorties and q.sortie_load < q.load_knee - GATE_OPEN * q.load_width:
        g = None  # a settled gate bounds the load by less than the sortie mode's start
    if g is None:
        between = _between(tasks, q)
        load = _load(robots, tasks, d0, now, q, between=between)
        by_due = load
        if sorties and q.sortie_by_deadline and load <= q.sortie_load:
            by_due = _demand_load(robots, tasks, d0, now, q, between)
        if sorties and by_due > q.sortie_load and book.holds(tasks):
            return decide_sortie(robot_id, robots, tasks, p, book, horizon=_horizon(tasks, q))
        _leave(book)
        if load > q.fallback_load:
            return decide(robot_id, robots, tasks, p, reuse=reuse)
        g = _gate(load, q)
    _leave(book)
    rows, cols = _canonical_rows(robots, p), _order(tasks.ids)
    if np.isfinite(q.peers_within):
        rows = rows[robots.free_time[rows] <= robots.free_time[r] + q.peers_within]
    pq = replace(p, alpha=q.alpha)
    w = None
    if reuse and rows.size * len(tasks) >= CACHE_FROM:
        w = _local.cache.weights(robots, rows, tasks, cols, pq)
    if w is None:
        x, y, dl = tasks.x, tasks.y, tasks.deadline
        if cols is not None:
            x, y, dl = x[cols], y[cols], dl[cols]
        w = np.empty((rows.size, x.size))
        _fill_plus(robots, rows, x, y, dl, pq, w)
    # `w` is a scratch array (the cache's gather buffer or our own): scaled in place
    if q.urgency > 0 and g > 1e-3:
        reach = np.minimum(finish, now + d0 / robots.speed[r] + p.service_time)
        boost = np.maximum(tasks.deadline - reach, 0.0)
        if q.backward_schedule:
            starts = latest_starts(
                robots, tasks, d0, kits_per_sortie=_sortie_kits(robots, q), between_km=between
            )
            starts -= now
            if starts.min() >= 0.0:
                # the fleet can serve every open task in time: a task is as urgent
                # as the work that must be done before it, and the load need not
                # hold urgency back
                np.minimum(boost, starts, out=boost)
                g = 1.0
        boost *= -1.0 / q.urgency_scale
        np.exp(boost, out=boost)
        boost *= g * q.urgency
        boost += 1.0
        w *= boost if cols is None else boost[cols]
    k = int(np.flatnonzero(rows == r)[0])
    j = _own_match(w, k, int(q.top))
    if j < 0:
        return Decision(robot_id, None, Reason.UNMATCHED)
    i = j if cols is None else int(cols[j])
    return Decision(robot_id, int(tasks.ids[i]), Reason.MATCHED, float(finish[i]), float(w[k, j]))
