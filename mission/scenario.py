"""Building a scenario from any source, and the paper's dynamic-release schedule."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from .domain import Fleet, Scenario, TaskSet

__all__ = ["dynamic_release", "load_scenario"]


def dynamic_release(
    scenario: Scenario, *, initial: int = 500, batch: int = 13, every: float = 13.0
) -> Scenario:
    """The paper's dynamic case: some tasks known at the start, the rest released in batches.

    The `initial` tasks with the earliest deadlines are known at time 0; the others
    are released in deadline order, `batch` at a time, one batch every `every`
    minutes (the first at `every`). Every task is released exactly once, in order
    (the reference scripts intend 13 every 13 minutes but skip one task); batches
    due after the horizon are never released but the tasks still count.

    Parameters
    ----------
    scenario : Scenario
    initial : int
        Tasks known at the start (all of them if there are fewer).
    batch : int
        Tasks per release, >= 1.
    every : float
        Minutes between releases, > 0.
    """
    if int(initial) != initial or initial < 0:
        raise ValueError(f"initial is {initial}; it must be a whole number >= 0")
    if int(batch) != batch or batch < 1:
        raise ValueError(f"batch is {batch}; it must be a whole number >= 1")
    if not (np.isfinite(every) and every > 0):
        raise ValueError(f"every is {every}; it must be positive")
    t = scenario.tasks
    order = np.lexsort((t.ids, t.deadline))
    release = np.zeros(len(t))
    later = order[initial:]
    release[later] = (np.arange(later.size) // batch + 1) * float(every)
    tasks = TaskSet(t.position, t.deadline, release, t.ids)
    name = f"{scenario.name}, dynamic ({initial} known, {batch} every {every:g} min)"
    return replace(scenario, tasks=tasks, name=name)


def load_scenario(
    *,
    dataset: str | os.PathLike | None = None,
    generate: int | None = None,
    tasks_file: str | os.PathLike | None = None,
    depot_latlon: tuple[float, float] | None = None,
    seed: int = 0,
    fleet: Fleet | None = None,
    horizon: float | None = None,
    shape: str = "flood",
) -> Scenario:
    """One scenario from exactly one source: a ``.mat`` data set, the seeded
    generator (`generate` tasks of `shape`, :mod:`mission.shapes`), or a GeoJSON/CSV
    task file with a geographic depot."""
    given = [x is not None for x in (dataset, generate, tasks_file)]
    if sum(given) != 1:
        raise ValueError("give exactly one of a data set, a number of tasks to generate, or a file")
    extra = {} if horizon is None else {"horizon": horizon}
    if dataset is not None:
        from .datasets import load_mat

        return load_mat(dataset, fleet=fleet, **extra)
    if shape != "flood" and generate is None:
        raise ValueError(f"shape {shape!r} goes with a number of tasks to generate")
    if generate is not None:
        if shape != "flood":
            from .shapes import generate_shape

            return generate_shape(shape, generate, seed, fleet=fleet, **extra)
        from .generator import generate as gen

        return gen(generate, seed, fleet=fleet, **extra)
    from .geoinput import load_tasks

    return load_tasks(tasks_file, depot_latlon=depot_latlon, fleet=fleet, **extra)
