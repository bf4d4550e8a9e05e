"""The bridge's threads on one CPU core, and the stubs' process on another.

The bridge runs several threads per vehicle (its link's reader, its agent, its
beat), and they take turns at one interpreter lock. When the operating system
spreads them over several cores, a thread woken on one core waits for the
lock held on another, which hands it on late and often to a thread of its own
core (the "convoy" of CPython's lock): at 100 stub vehicles, a decision's
mission ACK came a median 1340 ms after it, against 170-280 ms with this
process on one core and the stubs' process on another (``mrta demo --vehicles 100
--tasks 1000 --speedup 100 --timeout 25``, 2 cores; with the stubs' threads
in this process, 5378 ms). ``benchmarks/live.py --split`` does the same with
``taskset``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

__all__ = ["pinned", "two_cores"]


def two_cores() -> tuple[int, int] | None:
    """Two cores this process may use, (ours, the child's); None with fewer, or
    on a system without CPU affinity. This process's pid picks the pair, so that
    two runs side by side do not both take the first core."""
    get = getattr(os, "sched_getaffinity", None)
    if get is None or not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(get(0))
    if len(cores) < 2:
        return None
    k = os.getpid() % len(cores)
    return cores[k], cores[(k + 1) % len(cores)]


@contextlib.contextmanager
def pinned(core: int | None) -> Iterator[bool]:
    """The calling thread, and every thread it starts meanwhile, on `core`; its
    own affinity back on exit. Yields whether it was pinned (`core` None: no).

    Linux keeps the affinity per thread and a new thread takes its creator's:
    call this before the threads to pin are started.
    """
    if core is None:
        yield False
        return
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {core})
    except OSError:
        yield False
        return
    try:
        yield True
    finally:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, before)
