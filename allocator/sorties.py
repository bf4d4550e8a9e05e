"""Sorties: the open tasks cut into depot round trips, and the order to fly one in.

An overloaded fleet delivers as many kits as its flight time allows, so what it
saves per kit is what it gains in victims. A robot that chains its next victim to
its last eats the task field from the depot outwards: each sortie starts at the
inner edge of what is left and ends farther out, and the flight home from there is
the longest leg (on n1000_run_1 with 10 robots, 6.8 km home against 5.5 km out).
Savings-based routing (Clarke & Wright, 1964) instead joins victims that lie on a
common loop from the depot: a sortie goes out along one side and comes back along
the other, and the field is served at every radius at once.

Both functions are deterministic: every robot that holds the same tasks cuts them
into the same sorties, which is what lets robots share the sorties without a word
(:mod:`allocator.sortie_mode`).
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["best_orders", "savings_sorties"]

# Members up to which the best visiting order is found by trying every order
# (6! = 720 orders); a longer sortie keeps its savings order.
EXACT_ORDER = 6


def savings_sorties(
    position: np.ndarray,
    deadline: np.ndarray,
    depot: np.ndarray,
    capacity: int,
    *,
    speed: float,
    neighbours: int = 20,
    deadline_weight: float = 0.03,
) -> list[np.ndarray]:
    r"""Cut tasks into sorties of at most `capacity` victims by Clarke-Wright savings.

    Every task starts as its own round trip from the depot; two trips are joined
    end to end, best saving first, while the joined trip holds at most `capacity`
    victims. Joining task :math:`i` to task :math:`j` saves

    .. math:: s_{ij} = d_{i0} + d_{j0} - d_{ij} - \mu v |\delta_i - \delta_j|

    kilometres: one flight home and one flight out fewer, one hop more, less a
    penalty of :math:`\mu` km per kilometre of flight (:math:`v` km/min) between
    their deadlines. Without the penalty (:math:`\mu = 0`) a sortie can join a
    victim due within the hour to four due at the end of the mission, and the
    urgent one then waits for the whole sortie's turn.

    Parameters
    ----------
    position : ndarray, shape (n, 2)
        Task positions, km.
    deadline : ndarray, shape (n,)
        Task deadlines, minutes.
    depot : ndarray, shape (2,)
        Where every sortie starts and ends, km.
    capacity : int
        Victims per sortie, Q (>= 1).
    speed : float
        Flight speed, km/min (> 0); scales the deadline penalty.
    neighbours : int, default 20
        Joins are considered between each task and this many nearest tasks
        (savings between far-apart tasks are rarely positive and never first).
    deadline_weight : float, default 0.03
        :math:`\mu`, the penalty per kilometre of flight between two deadlines
        (tuned on n1000_run_1 and generated scenarios of seeds 0-4).

    Returns
    -------
    list of ndarray of int
        Task indices of each sortie in flying order (either direction), in a
        deterministic order; every task is in exactly one sortie.

    Raises
    ------
    ValueError
        If the shapes disagree or a parameter is out of range.

    References
    ----------
    .. [1] G. Clarke, J. W. Wright, "Scheduling of vehicles from a central depot to
       a number of delivery points", Operations Research 12(4), 1964.
    """
    pos = np.asarray(position, dtype=float)
    dl = np.asarray(deadline, dtype=float)
    dep = np.asarray(depot, dtype=float).reshape(-1)
    if pos.ndim != 2 or pos.shape[1:] != (2,):
        raise ValueError(f"position has shape {pos.shape}; it must be (n, 2)")
    n = pos.shape[0]
    if dl.shape != (n,):
        raise ValueError(f"deadline has shape {dl.shape}; it must be ({n},)")
    if dep.shape != (2,):
        raise ValueError(f"depot has shape {dep.shape}; it must be (2,)")
    if int(capacity) != capacity or capacity < 1:
        raise ValueError(f"capacity is {capacity}; it must be a whole number >= 1")
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed is {speed}; it must be positive")
    if int(neighbours) != neighbours or neighbours < 1:
        raise ValueError(f"neighbours is {neighbours}; it must be a whole number >= 1")
    if not (np.isfinite(deadline_weight) and deadline_weight >= 0):
        raise ValueError(f"deadline_weight is {deadline_weight}; it must be >= 0")
    if n == 0:
        return []
    capacity = int(capacity)
    if capacity == 1 or n == 1:
        return [np.array([i]) for i in range(n)]
    d0 = np.hypot(pos[:, 0] - dep[0], pos[:, 1] - dep[1])
    k = min(int(neighbours) + 1, n)
    near, idx = cKDTree(pos).query(pos, k=k)
    i = np.repeat(np.arange(n), k - 1)
    j = idx[:, 1:].ravel()
    # each pair once, whichever side found it
    a, b = np.minimum(i, j), np.maximum(i, j)
    _, once = np.unique(a.astype(np.int64) * n + b, return_index=True)
    a, b, dab = a[once], b[once], near[:, 1:].ravel()[once]
    saving = d0[a] + d0[b] - dab - deadline_weight * speed * np.abs(dl[a] - dl[b])
    good = saving > 0
    a, b, saving = a[good], b[good], saving[good]
    # best saving first; ties by task index, so the cut depends on the tasks only
    order = np.lexsort((b, a, -saving))
    pairs = zip(a[order].tolist(), b[order].tolist(), strict=True)
    trip = list(range(n))  # trip of each task (its key in `trips`)
    trips: dict[int, list[int]] = {t: [t] for t in range(n)}
    for u, w in pairs:
        tu, tw = trip[u], trip[w]
        if tu == tw:
            continue
        first, second = trips[tu], trips[tw]
        if len(first) + len(second) > capacity:
            continue
        # only ends of trips join: a victim inside a trip has both its neighbours
        if first[-1] != u:
            if first[0] != u:
                continue
            first = first[::-1]
        if second[0] != w:
            if second[-1] != w:
                continue
            second = second[::-1]
        trips[tu] = first + second
        del trips[tw]
        for t in second:
            trip[t] = tu
    return [np.array(trips[key]) for key in sorted(trips)]


@cache
def _orders(m: int) -> np.ndarray:
    return np.array(list(itertools.permutations(range(m))), dtype=np.intp).reshape(-1, m)


def best_orders(
    members: np.ndarray,
    position: np.ndarray,
    deadline: np.ndarray,
    start: np.ndarray,
    depot: np.ndarray,
    *,
    now: float,
    speed: float,
    service_time: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The shortest order to visit each sortie's members from `start` and fly home,
    every member reached by its deadline; several sorties of as many members at once.

    Up to ``EXACT_ORDER`` members every order is tried; a longer sortie is flown
    in the order given or reversed, whichever is shorter and on time.

    Parameters
    ----------
    members : ndarray of int, shape (s, m)
        Each row a sortie's task indices into `position` and `deadline`.
    position : ndarray, shape (n, 2)
    deadline : ndarray, shape (n,)
    start : ndarray, shape (2,)
        Where the robot is when it sets out, km.
    depot : ndarray, shape (2,)
    now : float
        When it sets out, minutes.
    speed : float
        km/min.
    service_time : float, default 0
        Minutes spent at each victim; a victim counts as reached when its
        service ends, as in Eq. (1)'s edge test.

    Returns
    -------
    order : ndarray of int, shape (s, m)
        Each sortie's members in flying order.
    km : ndarray, shape (s,)
        Each flight's length, km, from `start` through every member and home;
        inf where no order reaches all in time.
    """
    members = np.asarray(members, dtype=np.intp)
    s, m = members.shape
    if m <= EXACT_ORDER:
        tries = members[:, _orders(m)]  # s x orders x m
    else:
        tries = np.stack([members, members[:, ::-1]], axis=1)
    px, py = position[tries, 0], position[tries, 1]
    first = np.hypot(px[..., 0] - start[0], py[..., 0] - start[1])
    hops = np.hypot(np.diff(px, axis=-1), np.diff(py, axis=-1))
    legs = np.concatenate([first[..., None], hops], axis=-1)
    arrive = now + np.cumsum(legs, axis=-1) / speed + service_time * np.arange(1, m + 1)
    on_time = (arrive <= deadline[tries]).all(axis=-1)
    km = legs.sum(axis=-1) + np.hypot(px[..., -1] - depot[0], py[..., -1] - depot[1])
    km[~on_time] = np.inf
    best = np.argmin(km, axis=1)
    rows = np.arange(s)
    return tries[rows, best], km[rows, best]
