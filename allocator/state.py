"""What a robot knows when it decides: the swarm's next-free states and the open tasks.

Both are small dataclasses over numpy arrays (one row per robot or task), so the
incentive of Eq. (1) is computed for all robots x tasks at once. Units throughout
the allocator: kilometres, minutes, km/min.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["IncentiveParams", "Robots", "Tasks"]


def _vector(name: str, value: ArrayLike, n: int, owner: str, *, dtype=float) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 0:
        arr = np.full(n, arr, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"{owner}.{name} must have shape ({n},), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{owner}.{name}[{i}] is {arr[i]}; it must be finite")
    return arr


def _points(name: str, value: ArrayLike, owner: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1 and arr.shape == (2,) and n is not None:
        arr = np.broadcast_to(arr, (n, 2))
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2 or (n is not None and arr.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(k, 2)"
        raise ValueError(f"{owner}.{name} must have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        i = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise ValueError(f"{owner}.{name}[{i}] is not finite")
    return arr


def _ids(value: ArrayLike | None, n: int, owner: str) -> np.ndarray:
    if value is None:
        return np.arange(n, dtype=np.int64)
    ids = _vector("ids", value, n, owner, dtype=np.int64)
    # ascending ids (the usual case) are unique without the sort of np.unique
    if not (ids[1:] > ids[:-1]).all() and np.unique(ids).size != n:
        raise ValueError(f"{owner}.ids must be unique")
    return ids


@dataclass(frozen=True, eq=False)
class Robots:
    """Next-free state of every robot (the robot state of Algorithm 1).

    A robot busy with a task is described by where and when it will be free: the
    task's location, the time it finishes it, and the range and payload it will
    have left then. An idle robot is free now, where it is.

    Parameters
    ----------
    position : array_like, shape (m, 2)
        Next-free position, km.
    free_time : array_like, shape (m,)
        Global time at which the robot is next free, minutes.
    range_left : array_like, shape (m,)
        Remaining flight range :math:`l^r` at that time, km.
    payload : array_like, shape (m,)
        Survival kits left at that time.
    speed : float or array_like, shape (m,)
        Cruise speed, km/min (40 km/h is 2/3).
    depot : array_like, shape (2,) or (m, 2)
        Depot of each robot, km.
    ids : array_like of int, shape (m,), optional
        Stable robot identifiers (default ``0..m-1``); they fix the order in which
        ties are broken, so every robot computing on the same state agrees.
    """

    position: np.ndarray
    free_time: np.ndarray
    range_left: np.ndarray
    payload: np.ndarray
    speed: np.ndarray
    depot: np.ndarray
    ids: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        pos = _points("position", self.position, "Robots")
        m = pos.shape[0]
        set_ = object.__setattr__
        set_(self, "position", pos)
        set_(self, "free_time", _vector("free_time", self.free_time, m, "Robots"))
        set_(self, "range_left", _vector("range_left", self.range_left, m, "Robots"))
        set_(self, "payload", _vector("payload", self.payload, m, "Robots"))
        speed = _vector("speed", self.speed, m, "Robots")
        if (speed <= 0).any():
            i = int(np.flatnonzero(speed <= 0)[0])
            raise ValueError(f"Robots.speed[{i}] is {speed[i]}; it must be positive")
        set_(self, "speed", speed)
        set_(self, "depot", _points("depot", self.depot, "Robots", m))
        set_(self, "ids", _ids(self.ids, m, "Robots"))

    def __len__(self) -> int:
        return self.position.shape[0]


@dataclass(frozen=True, eq=False)
class Tasks:
    """Open tasks: location and deadline :math:`\\delta_i` of each.

    Parameters
    ----------
    position : array_like, shape (n, 2)
        Task (victim) location, km.
    deadline : array_like, shape (n,)
        Latest global time at which the task may be done, minutes.
    ids : array_like of int, shape (n,), optional
        Stable task identifiers (default ``0..n-1``).
    """

    position: np.ndarray
    deadline: np.ndarray
    ids: np.ndarray = field(default=None)  # type: ignore[assignment]
    x: np.ndarray = field(init=False, repr=False)
    y: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pos = _points("position", self.position, "Tasks")
        n = pos.shape[0]
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "deadline", _vector("deadline", self.deadline, n, "Tasks"))
        object.__setattr__(self, "ids", _ids(self.ids, n, "Tasks"))
        # contiguous coordinates: the incentive's outer differences run ~40% faster
        object.__setattr__(self, "x", np.ascontiguousarray(pos[:, 0]))
        object.__setattr__(self, "y", np.ascontiguousarray(pos[:, 1]))

    def __len__(self) -> int:
        return self.position.shape[0]

    def subset(self, index: ArrayLike) -> Tasks:
        """The tasks at `index` (boolean mask or integer positions)."""
        idx = np.asarray(index)
        return Tasks(self.position[idx], self.deadline[idx], self.ids[idx])


@dataclass(frozen=True)
class IncentiveParams:
    """Parameters of the incentive model, Eq. (1) of the paper.

    Parameters
    ----------
    epsilon : float, default 0
        Range margin :math:`\\epsilon` (km) a robot keeps after the task and the
        flight back to the depot.
    alpha : float, default 300
        Time scale :math:`\\alpha` (minutes) of the exponential discount; the
        reference implementation uses the mission horizon, 300 minutes.
    service_time : float, default 0
        Time spent at a task (hover and drop), minutes, added to the finish time.
    """

    epsilon: float = 0.0
    alpha: float = 300.0
    service_time: float = 0.0

    def __post_init__(self) -> None:
        for name in ("epsilon", "alpha", "service_time"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"IncentiveParams.{name} is {v}; it must be finite")
        if self.alpha <= 0:
            raise ValueError(f"IncentiveParams.alpha is {self.alpha}; it must be positive")
        if self.epsilon < 0:
            raise ValueError(f"IncentiveParams.epsilon is {self.epsilon}; it must be >= 0")
        if self.service_time < 0:
            raise ValueError(
                f"IncentiveParams.service_time is {self.service_time}; it must be >= 0"
            )
