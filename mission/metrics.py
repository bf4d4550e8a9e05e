"""What a simulated mission achieved: completion, distance, compute time, conflicts, routes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = ["Result", "Stop"]


@dataclass(frozen=True)
class Stop:
    """One leg of a robot's route, ending at a task or at the depot.

    Attributes
    ----------
    task : int or None
        Task id reached, or None for the depot.
    depart_min, arrive_min : float
        Departure from the previous stop and arrival here, minutes.
    x_km, y_km : float
        Where the leg ends.
    km : float
        Length of the leg.
    range_left_km : float
        Range left on arrival (before a refill at the depot).
    payload : int
        Kits on board after the stop (after the drop; before a refill).
    delivered : bool
        The kit was delivered here by the task's deadline (counts as done).
    conflict : bool
        Another robot had already done the task (latency conflict).
    """

    task: int | None
    depart_min: float
    arrive_min: float
    x_km: float
    y_km: float
    km: float
    range_left_km: float
    payload: int
    delivered: bool = False
    conflict: bool = False


@dataclass
class Result:
    """Metrics of one simulated mission (keys of ``mrta simulate --json``).

    ``tasks_done`` counts tasks reached by a robot by their deadline on the
    simulation clock; every task ends exactly one of done, open (deadline not yet
    passed at the horizon) or expired. ``compute_time_s_per_robot`` is the mean
    over robots of their cumulative decision time and ``compute_time_s_total`` all
    of it added up; for a centralized method both are its planning time.
    ``total_distance_km`` includes every leg flown, those still in flight at the
    horizon, and each robot's flight home at the end.

    Robots are numbered from 1, as vehicles' MAVLink system ids are:
    ``robot_ids`` (``None``: 1..robots) names the robot of each route, in the
    summary and the JSON; a live run gives its vehicles' ids.
    """

    method: str
    robots: int
    seed: int
    scenario: str
    tasks_total: int
    tasks_released: int
    tasks_done: int
    tasks_open: int
    tasks_expired: int
    completion_rate: float
    total_distance_km: float
    decisions: int
    decision_time_ms_median: float
    compute_time_s_per_robot: float
    compute_time_s_total: float
    conflicts: int
    wall_time_s: float
    latency_min: float = 0.0
    time_step_min: float | None = None
    lead_time_min: float = 0.0
    horizon_min: float = 300.0
    plan_info: dict[str, Any] = field(default_factory=dict)
    routes: list[list[Stop]] = field(default_factory=list)
    robot_ids: list[int] | None = None
    #: Mission minute a run was stopped at before its end (interrupted, timed out), else None.
    stopped_min: float | None = None
    # Per task (in scenario order), for checks: robot that did it (-1) and when (NaN).
    done_by: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64), repr=False)
    done_time: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)

    def to_dict(self, *, routes: bool = True) -> dict[str, Any]:
        """JSON-ready dictionary; the routes under ``routes`` (one list of stops per robot)."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k in ("routes", "done_by", "done_time"):
                continue
            out[k] = v
        out["robot_ids"] = self.numbered()
        if routes:
            out["routes"] = [[asdict(s) for s in route] for route in self.routes]
        return out

    def numbered(self) -> list[int]:
        """The id of each robot (route), from 1."""
        if self.robot_ids is not None:
            return [int(i) for i in self.robot_ids]
        return list(range(1, max(self.robots, len(self.routes)) + 1))

    def summary(self) -> str:
        """A readable multi-line summary."""
        lines = [
            f"Mission: {self.scenario}",
            f"  method {self.method}, {self.robots} robots, seed {self.seed}, "
            f"horizon {self.horizon_min:g} min"
            + (f", latency {self.latency_min:g} min" if self.latency_min else "")
            + (f", time step {self.time_step_min:g} min" if self.time_step_min else "")
            + (f", lead time {self.lead_time_min:g} min" if self.lead_time_min else ""),
            f"  tasks done      {self.tasks_done:>6} / {self.tasks_total}  "
            f"({100 * self.completion_rate:.1f} %)",
            f"  tasks expired   {self.tasks_expired:>6}   (deadline passed, not reached)",
            f"  tasks open      {self.tasks_open:>6}   "
            + (
                "(still open at the horizon)"
                if self.stopped_min is None
                else f"(open when stopped at {self.stopped_min:.1f} min)"
            ),
        ]
        if self.tasks_released != self.tasks_total:
            lines.append(f"  tasks released  {self.tasks_released:>6}   (known before the horizon)")
        trips = sum(1 for route in self.routes for s in route if s.task is None)
        lines += [
            f"  distance flown  {self.total_distance_km:>9.1f} km  ({trips} returns to the depot)",
            f"  decisions       {self.decisions:>6}   "
            f"median {self.decision_time_ms_median:.2f} ms, "
            f"{self.compute_time_s_per_robot:.3f} s per robot, "
            f"{self.compute_time_s_total:.3f} s in all",
            f"  conflicts       {self.conflicts:>6}",
            f"  wall time       {self.wall_time_s:>9.2f} s",
        ]
        if self.routes:
            lines.append("  per robot:  delivered  sorties   km")
            shown = self.routes if len(self.routes) <= 12 else self.routes[:10]
            for r, route in zip(self.numbered(), shown, strict=False):
                done = sum(s.delivered for s in route)
                sorties = sum(1 for s in route if s.task is None)
                km = sum(s.km for s in route)
                lines.append(f"    robot {r:>3}  {done:>9}  {sorties:>7}  {km:>6.1f}")
            if len(shown) < len(self.routes):
                lines.append(f"    ... {len(self.routes) - len(shown)} more robots (--json)")
        return "\n".join(lines)
