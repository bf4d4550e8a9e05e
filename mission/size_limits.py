"""How large a generated scenario may be: refused early, with the memory it would take.

``mrta simulate --generate 10000000`` used to grow to 5 GB without a word
before anything was simulated (about 0.5 kB per generated task, plus the
robots × tasks matrices of each decision). :func:`check_scenario_size`
refuses, before any generation, a task count above the limit
(:data:`DEFAULT_MAX_TASKS`, raised with ``--max-tasks``) or an estimated
memory above what the machine has free.
"""

from __future__ import annotations

import os

__all__ = ["DEFAULT_MAX_TASKS", "check_scenario_size", "estimate_bytes"]

#: Tasks a scenario may have unless ``--max-tasks`` says otherwise (the paper's
#: largest case is 1000).
DEFAULT_MAX_TASKS = 100_000

# Measured: generation keeps ~0.5 kB per task (terrain samples, arrays, ids);
# a decision holds a few robots x tasks float64 matrices (finish times, ranges,
# weights, feasibility).
_BYTES_PER_TASK = 600
_MATRICES = 6


def estimate_bytes(tasks: int, robots: int) -> int:
    """Memory a scenario of `tasks` flown by `robots` takes, roughly (bytes)."""
    return tasks * _BYTES_PER_TASK + _MATRICES * 8 * tasks * robots


def _available_bytes() -> int | None:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _size(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n / 1e3:.0f} kB"


def check_scenario_size(
    tasks: int, robots: int, *, max_tasks: int = DEFAULT_MAX_TASKS, option: str = "--generate"
) -> None:
    """Refuse a scenario too large to build, before building it.

    Parameters
    ----------
    tasks, robots : int
    max_tasks : int
        The limit (``--max-tasks``).
    option : str
        The option that asked for `tasks`, for the message.

    Raises
    ------
    ValueError
        One line naming the limit, the estimated memory and ``--max-tasks``.
    """
    need = estimate_bytes(tasks, robots)
    if tasks > max_tasks:
        raise ValueError(
            f"{option} {tasks}: more than the {max_tasks} tasks allowed (it would take about "
            f"{_size(need)} of memory); raise the limit with --max-tasks N"
        )
    free = _available_bytes()
    if free is not None and need > free:
        raise ValueError(
            f"{option} {tasks} with {robots} robots needs about {_size(need)} of memory, "
            f"more than the {_size(free)} free; use fewer tasks or robots"
        )
