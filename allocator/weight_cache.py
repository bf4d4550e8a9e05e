"""Incremental weights of Eq. (1): recompute only the rows whose robot changed.

Between two decisions of a swarm most of the state stays as it was: one robot
took a task (its next-free state moved), that task left the open set, and every
other robot's row of Eq. (1) is the same, bit for bit. :class:`WeightCache`
keeps the weight row of each robot id over a *universe* of tasks (the open
tasks when it was last rebuilt) together with the robot state it was computed
from, and hands back the weights of a decision by recomputing the stale rows
only and gathering the rest.

Exactness: a row is reused only when the robot's position, next-free time,
range, speed and depot have the bits of the ones it was computed from, and a
task column only when its id, position and deadline do; every row is computed
by :func:`allocator.incentive._fill`, whose passes are elementwise, so a row
computed alone over the universe has the bits a row of the full array has (the
tests compare the two with ``array_equal``). The cache therefore changes the
cost of a decision, never its result.
"""

from __future__ import annotations

import threading

import numpy as np

from .incentive import _distance, _fill, _one_depot
from .state import IncentiveParams, Robots, Tasks

__all__ = ["WeightCache"]

# Largest cached array (entries); beyond it a decision computes its weights afresh
# rather than keep hundreds of megabytes alive between decisions.
MAX_ENTRIES = 2_000_000


def _state(robots: Robots, rows: np.ndarray) -> np.ndarray:
    """The inputs of a robot's row of Eq. (1): x, y, free time, range, speed, depot."""
    s = np.empty((rows.size, 7))
    s[:, 0:2] = robots.position[rows]
    s[:, 2] = robots.free_time[rows]
    s[:, 3] = robots.range_left[rows]
    s[:, 4] = robots.speed[rows]
    s[:, 5:7] = robots.depot[rows]
    return s


def _bits(a: np.ndarray) -> np.ndarray:
    # compared as bit patterns: -0.0 is not 0.0 here, so "equal" means "same bits"
    return a.view(np.int64)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool((_bits(a) == _bits(b)).all())


class WeightCache:
    """Weight rows of Eq. (1) per robot id over a universe of tasks, reused while
    neither the robot's state nor the task has changed.

    Attributes
    ----------
    computed_rows : int
        Rows of Eq. (1) computed so far (over the universe), for tests and
        benchmarks: a decision after one robot moved computes one row.
    """

    # Columns of a robot's state in the cache key (see :meth:`_row_state`).
    STATE_WIDTH = 7

    def __init__(self) -> None:
        self.params: IncentiveParams | None = None
        self.uid = np.empty(0, dtype=np.int64)  # universe task ids, ascending
        self.ux = self.uy = self.udl = np.empty(0)
        self.rid = np.empty(0, dtype=np.int64)  # robot ids with a slot, ascending
        self.state = np.empty((0, self.STATE_WIDTH))
        self.valid = np.zeros(0, dtype=bool)
        self.rows = np.empty((0, 0))  # slot x universe weights
        self.computed_rows = 0
        self._gather = np.empty(0)
        self._table = np.empty(0)
        self._fresh = np.empty(0)
        self._excess = np.empty(0)
        self._on_time = np.empty(0, dtype=bool)

    def clear(self) -> None:
        """Forget every row and the universe, and free the buffers."""
        self.__init__()

    def invalidate(self) -> None:
        """Mark every row stale (as if every robot had moved); buffers are kept."""
        self.valid[:] = False

    # ---------------------------------------------------------------- tasks
    def _columns(self, ids: np.ndarray, x: np.ndarray, y: np.ndarray, dl: np.ndarray):
        """Universe positions of the given tasks (ids ascending), or None when some
        task is not in the universe as it is now."""
        u = self.uid.size
        if u == 0 or ids.size == 0 or ids.size * 2 < u:
            return None  # empty, or mostly gone: rebuild on the tasks of now
        if ids.size == u:
            if (ids == self.uid).all() and _same(x, self.ux) and _same(y, self.uy):
                if _same(dl, self.udl):
                    return slice(None)
            return None
        pos = np.searchsorted(self.uid, ids)
        if pos[-1] >= u:
            return None
        if not (self.uid[pos] == ids).all():
            return None
        if not (_same(self.ux[pos], x) and _same(self.uy[pos], y) and _same(self.udl[pos], dl)):
            return None
        return pos

    def _new_universe(self, ids, x, y, dl) -> None:
        self.uid, self.ux, self.uy, self.udl = ids.copy(), x.copy(), y.copy(), dl.copy()
        self.valid[:] = False
        # every row is stale: the table's memory is reused, not its contents
        self.rows = self._buffer("_table", self.rid.size * ids.size).reshape(
            self.rid.size, ids.size
        )

    # ---------------------------------------------------------------- robots
    def _slots(self, robots: Robots, rows: np.ndarray) -> np.ndarray:
        ids = robots.ids[rows]
        if self.rid.size:
            pos = np.minimum(np.searchsorted(self.rid, ids), self.rid.size - 1)
            if (self.rid[pos] == ids).all():
                return pos
        # a robot never seen: slots for the union of the ids known and these, unless
        # the known ones are mostly other robots (a new swarm): then these alone
        union = np.union1d(self.rid, robots.ids)
        if union.size > 2 * robots.ids.size:
            self.rid = np.empty(0, dtype=np.int64)
            self.state = np.empty((0, self.STATE_WIDTH))
            self.valid = np.zeros(0, dtype=bool)
            self.rows = np.empty((0, self.uid.size))
            union = np.unique(robots.ids)
        old = np.searchsorted(union, self.rid)
        state = np.full((union.size, self.STATE_WIDTH), np.nan)
        valid = np.zeros(union.size, dtype=bool)
        table = np.empty((union.size, self.uid.size))
        state[old], valid[old], table[old] = self.state, self.valid, self.rows
        self.rid, self.state, self.valid, self.rows = union, state, valid, table
        return np.searchsorted(self.rid, ids)

    # ---------------------------------------------------------------- weights
    def weights(
        self,
        robots: Robots,
        rows: np.ndarray,
        tasks: Tasks,
        order: np.ndarray | None,
        p: IncentiveParams,
    ) -> np.ndarray | None:
        """The weights of Eq. (1) for the robots at `rows` and the tasks in `order`
        (ascending id; all, as given, when None); None when the array would be too
        large to cache. The result is valid until the next call.

        Bit for bit the array :func:`allocator.incentive._swarm_weights` gives.
        """
        ids, x, y, dl = tasks.ids, tasks.x, tasks.y, tasks.deadline
        if order is not None:
            ids, x, y, dl = ids[order], x[order], y[order], dl[order]
        if max(robots.ids.size, 1) * max(ids.size, self.uid.size) > MAX_ENTRIES:
            return None
        if p != self.params:
            self.clear()
            self.params = p
        slots = self._slots(robots, rows)
        cols = self._columns(ids, x, y, dl)
        if cols is None:
            self._new_universe(ids, x, y, dl)
            cols = slice(None)
        state = self._row_state(robots, rows)
        stale = ~self.valid[slots] | (_bits(self.state[slots]) != _bits(state)).any(axis=1)
        k, n, u = slots.size, ids.size, self.uid.size
        out = self._buffer("_gather", k * n).reshape(k, n)
        if 2 * np.count_nonzero(stale) > k:
            # most rows new (a first decision, a swarm that mostly moved): all of them
            # computed into the result on the tasks of now and copied into the table,
            # which costs one copy more than computing without a cache
            if not isinstance(cols, slice):
                self._new_universe(ids, x, y, dl)
            self._compute(robots, rows, out)
            self._store(slots, out, state)
            return out
        if stale.any():
            s = np.flatnonzero(stale)
            fresh = self._buffer("_fresh", s.size * u).reshape(s.size, u)
            self._compute(robots, rows[s], fresh)
            self._store(slots[s], fresh, state[s])
        if isinstance(cols, slice):
            np.take(self.rows, slots, axis=0, out=out, mode="clip")
        else:
            np.take(self.rows[slots], cols, axis=1, out=out, mode="clip")
        return out

    def _row_state(self, robots: Robots, rows: np.ndarray) -> np.ndarray:
        """The key of each row: the robot inputs its weights depend on (a subclass
        whose weights read more of the state widens it, with STATE_WIDTH)."""
        return _state(robots, rows)

    def _buffer(self, name: str, size: int) -> np.ndarray:
        """A reused flat buffer (a fresh one pays a page fault per 4 KiB)."""
        buf = getattr(self, name)
        if buf.size < size:
            buf = np.empty(2 * size, dtype=buf.dtype)
            setattr(self, name, buf)
        return buf[:size]

    def _compute(self, robots: Robots, rows: np.ndarray, out: np.ndarray) -> None:
        """Rows of Eq. (1) over the universe for the robots at `rows`, into `out`."""
        shape = out.shape
        excess = self._buffer("_excess", out.size).reshape(shape)
        on_time = self._buffer("_on_time", out.size).reshape(shape)
        ref = _one_depot(robots.depot[rows])
        d0 = None if ref is None else _distance(self.ux, self.uy, ref[0], ref[1])
        _fill(robots, rows, self.ux, self.uy, self.udl, self.params, out, excess, on_time, d0=d0)

    def _store(self, slots: np.ndarray, weights: np.ndarray, state: np.ndarray) -> None:
        self.rows[slots] = weights
        self.state[slots] = state
        self.valid[slots] = True
        self.computed_rows += slots.size


class _Local(threading.local):
    def __init__(self) -> None:
        self.cache = WeightCache()


_local = _Local()


def thread_cache() -> WeightCache:
    """This thread's cache, which :func:`allocator.decide` uses."""
    return _local.cache
