"""The fleet's latest start of every open task: a backward schedule over deadlines.

A victim's own slack (its deadline less the earliest time a robot can be there)
says nothing of the victims around it: forty victims of a village cut off at
minute 180 need some forty sorties' worth of flight before then, and a fleet that
waits until each one's own slack runs out serves a few of them. The schedule
here puts the fleet's work as late as every deadline allows, latest deadline
first, and reads off when the work on each task must begin.
"""

from __future__ import annotations

import numpy as np

from .state import Robots, Tasks

__all__ = ["latest_starts"]


def latest_starts(
    robots: Robots,
    tasks: Tasks,
    depot_km: np.ndarray,
    *,
    kits_per_sortie: float,
    between_km: float,
) -> np.ndarray:
    r"""Latest time at which the fleet must begin each open task, minutes.

    The fleet is taken as one machine of ``len(robots)`` robots' worth of flight
    time; task :math:`i` takes :math:`p_i = (2 d_{i0} / Q + b) / (v m)` of it,
    its share of a sortie's round trip to the depot and the flight from the
    previous victim. Scheduled as late as possible, latest deadline first
    (earliest deadline first run backwards), task :math:`k` of the tasks ordered
    by deadline must begin by

    .. math:: S_k = \min_{j \ge k} \Big(\delta_j - \sum_{i=k+1}^{j} p_i\Big) - p_k .

    Tasks of equal deadline (a village cut off at once) share the earliest start
    of their group. The fleet can serve every task in time, by this estimate,
    exactly when no start lies before now: the processor-demand test of
    earliest-deadline-first scheduling (Baruah, Rosier & Howell, 1990).

    Parameters
    ----------
    robots : Robots
        The swarm (its size and mean speed are used).
    tasks : Tasks
        Open tasks.
    depot_km : ndarray, shape (n,)
        Each task's distance to the depot, km.
    kits_per_sortie : float
        Q, the kits a robot carries out on one sortie.
    between_km : float
        b, flight from one victim to the next, km.

    Returns
    -------
    ndarray, shape (n,)
        The latest start of each task, in the tasks' order.

    References
    ----------
    .. [1] S. K. Baruah, L. E. Rosier, R. R. Howell, "Algorithms and complexity
       concerning the preemptive scheduling of periodic, real-time tasks on one
       processor", Real-Time Systems 2(4), 1990.
    .. [2] J. R. Jackson, "Scheduling a production line to minimize maximum
       tardiness", Research Report 43, UCLA, 1955 (earliest due date first).
    """
    n = len(tasks)
    if n == 0:
        return np.empty(0)
    order = np.argsort(tasks.deadline, kind="stable")
    dl = tasks.deadline[order]
    pace = float(robots.speed.mean()) * len(robots)
    work = (2.0 * depot_km[order] / kits_per_sortie + between_km) / pace
    # from_k[k]: the work of task k and every task after it in deadline order, so
    # S_k = min_{j >= k} (dl_j + from_k[j + 1]) - from_k[k]
    from_k = np.append(np.cumsum(work[::-1])[::-1], 0.0)
    start = np.minimum.accumulate((dl + from_k[1:])[::-1])[::-1] - from_k[:-1]
    # a group of equal deadlines begins with its first task, which S orders first
    first = np.flatnonzero(np.concatenate(([True], dl[1:] != dl[:-1])))
    start = np.repeat(start[first], np.diff(np.append(first, n)))
    out = np.empty(n)
    out[order] = start
    return out
