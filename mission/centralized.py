"""Centralized baselines as simulator methods: the paper's ILP and the OR-Tools VRP.

Both plan every robot's sorties once, at the mission start, from the tasks known
then; the simulator flies the plan and checks every deadline, range and payload
limit on its own clock, so completion is measured exactly as for Dec-MRTA.
"""

from __future__ import annotations

from numbers import Real
from typing import Any, ClassVar

import numpy as np

from allocator import Tasks
from allocator.ilp import IlpStatus, RoutingInstance, solve_ilp

from .domain import Scenario
from .methods import DEPOT, Method, Plan

__all__ = ["IlpMethod", "VrpMethod", "routing_instance"]


def routing_instance(scenario: Scenario) -> RoutingInstance:
    """The static routing problem of a scenario: the tasks known at the start
    (release 0), deadlines capped at the horizon, one depot, the fleet's limits."""
    sc = scenario
    if sc.depot.shape[0] != 1:
        raise ValueError(
            f"the centralized planners take one depot; the scenario has {sc.depot.shape[0]}"
        )
    known = sc.tasks.release <= 0.0
    tasks = Tasks(
        sc.tasks.position[known],
        np.minimum(sc.tasks.deadline[known], sc.horizon),
        sc.tasks.ids[known],
    )
    f = sc.fleet
    return RoutingInstance(
        tasks,
        n_robots=f.size,
        depot=sc.depot[0],
        speed=f.speed,
        capacity=f.capacity,
        full_range=f.full_range,
        service_time=sc.params.service_time,
        turnaround=f.turnaround,
    )


def _flatten(routes: list[list[list[int]]], m: int) -> list[list[int]]:
    out: list[list[int]] = []
    for r in range(m):
        seq: list[int] = []
        for tour in routes[r] if r < len(routes) else []:
            if not tour:
                continue
            if seq:
                seq.append(DEPOT)
            seq.extend(int(t) for t in tour)
        out.append(seq)
    return out


def _number(
    method: str, name: str, value: Any, *, whole: bool = False, optional: bool = False
) -> Any:
    """An option given on the command line (a JSON value), checked to be a number
    (or None when `optional`): float("abc") would say nothing of which option it was."""
    if value is None and optional:
        return None
    kind = int if whole else float
    if isinstance(value, bool) or not isinstance(value, Real) or (whole and value != int(value)):
        what = "a whole number" if whole else "a number"
        raise ValueError(f"{method}: {name} is {value!r}; it must be {what}")
    return kind(value)


class IlpMethod(Method):
    """The appendix ILP (Eqs. 2-9, deadlines as arrival-time constraints), HiGHS.

    Parameters
    ----------
    time_limit : float, default 600
        Seconds for HiGHS; the best plan found is flown when it strikes.
    mip_gap : float, optional
        Relative gap at which HiGHS stops.
    tours : int, optional
        Tours per robot (default ``ceil(n / (m Q)) + 1``).
    """

    name: ClassVar[str] = "ilp"
    centralized: ClassVar[bool] = True

    def __init__(
        self, *, time_limit: float = 600.0, mip_gap: float | None = None, tours: int | None = None
    ) -> None:
        self.time_limit = _number("ilp", "time_limit", time_limit)
        self.mip_gap = _number("ilp", "mip_gap", mip_gap, optional=True)
        self.tours = _number("ilp", "tours", tours, whole=True, optional=True)

    def plan(self, scenario: Scenario) -> Plan:
        res = solve_ilp(
            routing_instance(scenario),
            tours=self.tours,
            time_limit=self.time_limit,
            mip_gap=self.mip_gap,
        )
        if res.status in (IlpStatus.INFEASIBLE, IlpStatus.NO_SOLUTION):
            raise ValueError(f"ilp: {res.status.value} after {res.solve_time_s:.1f} s")
        info: dict[str, Any] = {
            "status": res.status.value,
            "objective": res.objective,
            "bound": res.bound,
            "solve_time_s": res.solve_time_s,
            "time_limit_s": self.time_limit,
        }
        return Plan(_flatten(res.routes, scenario.fleet.size), info)


class VrpMethod(Method):
    """Multi-trip VRP with time windows, capacity and range, OR-Tools routing.

    Parameters
    ----------
    time_limit : float, default 60
        Seconds for the search (guided local search runs until it).
    """

    name: ClassVar[str] = "vrp"
    centralized: ClassVar[bool] = True

    def __init__(self, *, time_limit: float = 60.0) -> None:
        self.time_limit = _number("vrp", "time_limit", time_limit)

    def plan(self, scenario: Scenario) -> Plan:
        from .vrp import plan_vrp  # OR-Tools loads only when asked for

        res = plan_vrp(routing_instance(scenario), time_limit=self.time_limit)
        if res.violations:
            raise RuntimeError(f"vrp: the plan breaks constraints: {res.violations[0]}")
        info = {
            "tasks_planned": res.tasks_planned,
            "solve_time_s": res.solve_time_s,
            "time_limit_s": res.time_limit_s,
            "reloads_binding": res.reloads_binding,
        }
        return Plan(_flatten(res.routes, scenario.fleet.size), info)
