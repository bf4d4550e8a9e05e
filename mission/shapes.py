"""Seeded scenario shapes that the paper's flood sets lack.

The flood sets scatter victims over the whole area, with the depot near its middle
and a third of the deadlines inside the horizon, set by a smooth flood rise. Users
meet other shapes, on which a method tuned to the flood sets may fail:

``villages``
    Victims in clustered villages, all victims of a village sharing one deadline
    (the time at which the water cuts the village off).
``edge``
    The flood model of :func:`mission.generator.generate`, with the depot on the
    edge of the area (a base camp outside the flooded zone), so sorties are long.
``urgent``
    Mostly late deadlines, with a share of very urgent victims whose deadline is a
    little longer than the direct flight from the depot.

``flood`` is the default generator itself. Every shape is seeded: equal seeds give
equal scenarios, and every random choice comes from one generator of the seed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .domain import AREA_KM, DEPOT_KM, HORIZON_MIN, Fleet, Scenario, TaskSet
from .generator import DEFAULT_DEPOT_LATLON, generate
from .geodesy import LocalFrame

__all__ = ["SHAPES", "generate_shape"]

# Villages are a few hundred metres to a couple of kilometres across.
_VILLAGE_SPREAD_KM = (0.3, 1.5)
# Victims per village on average: a town is some tens of households.
_VICTIMS_PER_VILLAGE = 40
# Urgent victims: deadline = direct flight from the depot + this many minutes.
_URGENT_SPARE_MIN = (5.0, 30.0)


def _scenario(
    points: np.ndarray,
    deadline: np.ndarray,
    depot: np.ndarray,
    fleet: Fleet | None,
    horizon: float,
    name: str,
) -> Scenario:
    frame = LocalFrame(*DEFAULT_DEPOT_LATLON, origin_km=(float(depot[0]), float(depot[1])))
    return Scenario(
        tasks=TaskSet(points, np.clip(np.floor(deadline), 1.0, horizon)),
        depot=depot,
        fleet=fleet if fleet is not None else Fleet(),
        horizon=horizon,
        name=name,
        frame=frame,
    )


def _villages(n: int, seed: int, fleet: Fleet | None, horizon: float) -> Scenario:
    rng = np.random.default_rng(seed)
    w, h = AREA_KM
    k = min(n, max(3, round(n / _VICTIMS_PER_VILLAGE)))
    centres = rng.uniform((1.0, 1.0), (w - 1.0, h - 1.0), size=(k, 2))
    spread = rng.uniform(*_VILLAGE_SPREAD_KM, size=k)
    # A third of the villages are never cut off within the mission (as the flood sets'
    # third of binding deadlines, the other way round); the rest between 40 min and the end.
    cut_off = np.where(rng.random(k) < 1.0 / 3.0, horizon, rng.uniform(40.0, horizon, size=k))
    # Village sizes vary: Dirichlet shares, every village at least one victim.
    sizes = 1 + rng.multinomial(n - k, rng.dirichlet(np.full(k, 2.0)))
    village = np.repeat(np.arange(k), sizes)
    points = centres[village] + rng.normal(size=(n, 2)) * spread[village, None] / 2.0
    points = np.clip(points, (0.0, 0.0), AREA_KM)
    return _scenario(
        points,
        cut_off[village],
        np.asarray(DEPOT_KM, dtype=float),
        fleet,
        horizon,
        f"villages n={n} seed={seed} ({k} villages)",
    )


def _edge(n: int, seed: int, fleet: Fleet | None, horizon: float) -> Scenario:
    rng = np.random.default_rng([seed, 1])
    w, h = AREA_KM
    # A point on the perimeter, uniform by length.
    s = rng.uniform(0.0, 2.0 * (w + h))
    if s < w:
        depot = (s, 0.0)
    elif s < w + h:
        depot = (w, s - w)
    elif s < 2 * w + h:
        depot = (2 * w + h - s, h)
    else:
        depot = (0.0, 2.0 * (w + h) - s)
    sc = generate(n, seed, fleet=fleet, depot=depot, horizon=horizon)
    name = f"edge depot n={n} seed={seed} (depot {depot[0]:.1f}, {depot[1]:.1f} km)"
    return _scenario(sc.tasks.position, sc.tasks.deadline, np.asarray(depot), fleet, horizon, name)


def _urgent(n: int, seed: int, fleet: Fleet | None, horizon: float, share: float = 0.2) -> Scenario:
    rng = np.random.default_rng(seed)
    speed = (fleet if fleet is not None else Fleet()).speed
    depot = np.asarray(DEPOT_KM, dtype=float)
    points = rng.uniform((0.0, 0.0), AREA_KM, size=(n, 2))
    # late: half at the horizon, half in its last third
    late = np.where(rng.random(n) < 0.5, horizon, rng.uniform(2 * horizon / 3, horizon, size=n))
    flight = np.hypot(*(points - depot).T) / speed
    urgent_deadline = np.ceil(flight + rng.uniform(*_URGENT_SPARE_MIN, size=n))
    urgent = rng.random(n) < share
    return _scenario(
        points,
        np.where(urgent, urgent_deadline, late),
        depot,
        fleet,
        horizon,
        f"urgent mix n={n} seed={seed} ({int(urgent.sum())} urgent)",
    )


def _flood(n: int, seed: int, fleet: Fleet | None, horizon: float) -> Scenario:
    return generate(n, seed, fleet=fleet, horizon=horizon)


SHAPES: dict[str, Callable[[int, int, Fleet | None, float], Scenario]] = {
    "flood": _flood,
    "villages": _villages,
    "edge": _edge,
    "urgent": _urgent,
}
"""Shape name -> generator ``(n, seed, fleet, horizon) -> Scenario``."""


def generate_shape(
    shape: str,
    n: int,
    seed: int = 0,
    *,
    fleet: Fleet | None = None,
    horizon: float = HORIZON_MIN,
) -> Scenario:
    """A seeded scenario of `n` victims of the given shape.

    Parameters
    ----------
    shape : str
        A name in :data:`SHAPES`: ``flood`` (the default generator), ``villages``,
        ``edge`` or ``urgent``.
    n : int
        Number of victims, >= 1.
    seed : int
        Seed of every random choice.
    fleet : Fleet, optional
        The robots (default: the reference UAV, 10 of them).
    horizon : float
        Mission length, minutes.

    Returns
    -------
    Scenario
        Whole-minute deadlines in ``[1, horizon]``, release 0.

    Raises
    ------
    ValueError
        On an unknown shape or a bad `n`.
    """
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r}; choose from {', '.join(SHAPES)}")
    if int(n) != n or n < 1:
        raise ValueError(f"generate_shape: n is {n}; it must be a whole number >= 1")
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"generate_shape: horizon is {horizon}; it must be positive")
    return SHAPES[shape](int(n), int(seed), fleet, float(horizon))
