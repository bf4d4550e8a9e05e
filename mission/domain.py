"""Tasks, the fleet and the scenario of a flood-response mission.

Units: kilometres in a local planar frame (x east, y north), minutes after the
mission start, km/min. Defaults are those of the reference implementation of
Ghassemi, DePauw & Chowdhury: 40 km/h, 140 km of range, 5 survival kits per
UAV, a 300-minute mission, the depot at (10, 14) km of the 30 x 20 km flood area.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from allocator import IncentiveParams

from .geodesy import LocalFrame

__all__ = [
    "AREA_KM",
    "DEPOT_KM",
    "HORIZON_MIN",
    "PAYLOAD",
    "RANGE_KM",
    "SPEED_KM_PER_MIN",
    "Fleet",
    "Scenario",
    "TaskSet",
]

AREA_KM = (30.0, 20.0)
DEPOT_KM = (10.0, 14.0)
SPEED_KM_PER_MIN = 40.0 / 60.0
RANGE_KM = 140.0
PAYLOAD = 5
HORIZON_MIN = 300.0


def _vec(name: str, value: ArrayLike, n: int, *, dtype=float) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 0:
        arr = np.full(n, arr, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"TaskSet.{name} must have shape ({n},), got {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        i = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"TaskSet.{name}[{i}] is {arr[i]}; it must be finite")
    return arr


@dataclass(frozen=True, eq=False)
class TaskSet:
    """All tasks of a mission (victims that each need one survival kit).

    Parameters
    ----------
    position : array_like, shape (n, 2)
        Location, km.
    deadline : array_like, shape (n,)
        Latest time at which the kit helps, minutes after the start (>= 0).
    release : array_like, shape (n,), optional
        Time at which the task becomes known (dynamic case); 0 by default.
    ids : array_like of int, shape (n,), optional
        Unique task ids (default ``0..n-1``).
    """

    position: np.ndarray
    deadline: np.ndarray
    release: np.ndarray = field(default=None)  # type: ignore[assignment]
    ids: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=float)
        if pos.size == 0:
            pos = pos.reshape(0, 2)
        if pos.ndim != 2 or pos.shape[1] != 2:
            raise ValueError(f"TaskSet.position must have shape (n, 2), got {pos.shape}")
        if not np.isfinite(pos).all():
            i = int(np.argwhere(~np.isfinite(pos))[0, 0])
            raise ValueError(f"TaskSet.position[{i}] is not finite")
        n = pos.shape[0]
        deadline = _vec("deadline", self.deadline, n)
        if (deadline < 0).any():
            i = int(np.flatnonzero(deadline < 0)[0])
            raise ValueError(f"TaskSet.deadline[{i}] is {deadline[i]}; it must be >= 0")
        release = _vec("release", 0.0 if self.release is None else self.release, n)
        if (release < 0).any():
            i = int(np.flatnonzero(release < 0)[0])
            raise ValueError(f"TaskSet.release[{i}] is {release[i]}; it must be >= 0")
        ids = np.arange(n) if self.ids is None else _vec("ids", self.ids, n, dtype=np.int64)
        if np.unique(ids).size != n:
            raise ValueError("TaskSet.ids must be unique")
        for name, value in (("position", pos), ("deadline", deadline), ("release", release)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "ids", ids.astype(np.int64))

    def __len__(self) -> int:
        return self.position.shape[0]


@dataclass(frozen=True)
class Fleet:
    """The UAVs: how many, and what each can do.

    Parameters
    ----------
    size : int
        Number of robots, m >= 1.
    speed : float
        Cruise speed, km/min (40 km/h = 2/3).
    full_range : float
        Flight range on a full battery, km.
    capacity : int
        Survival kits carried per sortie, Q.
    turnaround : float
        Minutes spent at the depot to swap the battery and reload, 0 by default
        (the reference implementation refills at once).
    """

    size: int = 10
    speed: float = SPEED_KM_PER_MIN
    full_range: float = RANGE_KM
    capacity: int = PAYLOAD
    turnaround: float = 0.0

    def __post_init__(self) -> None:
        if int(self.size) != self.size or self.size < 1:
            raise ValueError(f"Fleet.size is {self.size}; it must be a whole number >= 1")
        for name in ("speed", "full_range"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"Fleet.{name} is {v}; it must be positive")
        if int(self.capacity) != self.capacity or self.capacity < 1:
            raise ValueError(f"Fleet.capacity is {self.capacity}; it must be a whole number >= 1")
        if not (np.isfinite(self.turnaround) and self.turnaround >= 0):
            raise ValueError(f"Fleet.turnaround is {self.turnaround}; it must be >= 0")


@dataclass(frozen=True, eq=False)
class Scenario:
    """One mission: the tasks, the depot(s), the fleet, the horizon and Eq. (1)'s parameters.

    Parameters
    ----------
    tasks : TaskSet
    depot : array_like, shape (2,) or (k, 2)
        Depot location(s), km; with k depots robot r is based at depot ``r % k``.
    fleet : Fleet
    horizon : float
        End of the mission, minutes.
    params : IncentiveParams
        Incentive parameters of Eq. (1) (epsilon, alpha, service time).
    name : str
        Where the scenario comes from (file name or generator settings).
    frame : LocalFrame, optional
        The geographic frame of the km coordinates, if the scenario has one.
    """

    tasks: TaskSet
    depot: np.ndarray = field(default_factory=lambda: np.array(DEPOT_KM))
    fleet: Fleet = field(default_factory=Fleet)
    horizon: float = HORIZON_MIN
    params: IncentiveParams = field(default_factory=lambda: IncentiveParams(alpha=HORIZON_MIN))
    name: str = ""
    frame: LocalFrame | None = None

    def __post_init__(self) -> None:
        depot = np.asarray(self.depot, dtype=float)
        if depot.shape == (2,):
            depot = depot[None, :]
        if depot.ndim != 2 or depot.shape[1] != 2 or depot.shape[0] < 1:
            raise ValueError(f"Scenario.depot must have shape (2,) or (k, 2), got {depot.shape}")
        if not np.isfinite(depot).all():
            raise ValueError("Scenario.depot is not finite")
        object.__setattr__(self, "depot", depot)
        if not (np.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"Scenario.horizon is {self.horizon}; it must be positive")

    def robot_depots(self, m: int | None = None) -> np.ndarray:
        """Depot of each robot, shape (m, 2): robot r is based at depot ``r % k``."""
        m = self.fleet.size if m is None else m
        return self.depot[np.arange(m) % self.depot.shape[0]]

    def with_robots(self, m: int) -> Scenario:
        """The same scenario with `m` robots."""
        return replace(self, fleet=replace(self.fleet, size=m))
