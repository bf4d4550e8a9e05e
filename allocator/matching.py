"""Maximum weight bipartite matching on a dense weight array.

The Dec-MRTA decision of every robot rests on one maximum weight matching of the
robot-task bigraph (Ghassemi, DePauw & Chowdhury, Algorithm 1, line 10).
"""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["load_solver", "matching_weight", "max_weight_matching"]

_scipy_lsa = None


def load_solver() -> None:
    """Import the assignment solver now (scipy.optimize, 0.7 s), so that a run pays
    it before its first decision, not inside it (a live agent's first upload, the
    simulator's decision times)."""
    global _scipy_lsa
    if _scipy_lsa is None:
        from scipy.optimize import linear_sum_assignment as _scipy_lsa


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scipy.optimize.linear_sum_assignment`, imported at its first call:
    scipy.optimize takes 0.7 s to import, and every ``mrta`` command imports this
    package, most of them to decide nothing (``mrta status``, ``upload``...). A
    module-level name, so that benchmarks can wrap the solver to time it."""
    if _scipy_lsa is None:
        load_solver()
    return _scipy_lsa(cost)


def _validated(weights: ArrayLike) -> np.ndarray:
    try:
        w = np.asarray(weights, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"weights must be a numeric array: {exc}") from None
    if w.ndim != 2:
        raise ValueError(f"weights must be a 2-D array (robots x tasks), got shape {w.shape}")
    if w.size and not np.isfinite(w).all():
        bad = np.argwhere(~np.isfinite(w))[0]
        kind = "NaN" if np.isnan(w[tuple(bad)]) else "inf"
        raise ValueError(f"weights[{bad[0]}, {bad[1]}] is {kind}; weights must be finite")
    return w


def max_weight_matching(weights: ArrayLike) -> np.ndarray:
    r"""Maximum weight matching of a bipartite graph given by its weight array.

    Rows are robots, columns are tasks. An entry :math:`w_{ri} > 0` is an edge of
    weight :math:`w_{ri}`; an entry :math:`\le 0` means *no edge* (the task is not
    feasible for the robot, Eq. (1) of the paper gives it no incentive).

    Parameters
    ----------
    weights : array_like, shape (m, n)
        Finite weights. Entries ``<= 0`` are not edges.

    Returns
    -------
    match : ndarray of int, shape (m,)
        ``match[r]`` is the column matched to row ``r``, or ``-1`` when the row is
        unmatched. Only real edges (positive entries) are ever used, each column at
        most once, and the total weight is the maximum over all matchings.

    Raises
    ------
    ValueError
        If `weights` is not a 2-D numeric array or holds NaN or infinity.

    Notes
    -----
    With non-edges set to zero, a maximum weight *full* (rectangular) assignment
    has the same weight as a maximum weight matching: any matching extends to a
    full assignment of the complete bigraph with zero-weight pairs, and dropping
    the zero pairs of an optimal assignment leaves a matching of equal weight. The
    assignment is solved with :func:`scipy.optimize.linear_sum_assignment`
    (shortest augmenting paths, Crouse 2016) on the rows and columns that have at
    least one edge, which is Algorithm 1's bigraph over the union of feasible
    tasks (lines 5-9). The reference implementation kept the zero pairs and could
    hand a robot a task it has no edge to; here they are dropped.

    The result is a deterministic function of the array: equal input gives equal
    output, so robots that share a state agree on one conflict-free assignment.

    References
    ----------
    .. [1] P. Ghassemi, D. DePauw, S. Chowdhury, "Decentralized Dynamic Task
       Allocation in Swarm Robotic Systems for Disaster Response", Algorithm 1.
    .. [2] D. F. Crouse, "On implementing 2D rectangular assignment algorithms",
       IEEE Trans. Aerospace and Electronic Systems 52(4), 2016.

    Examples
    --------
    >>> max_weight_matching([[3.0, 1.0], [2.0, 0.0]]).tolist()
    [1, 0]
    """
    w = _validated(weights)
    match = np.full(w.shape[0], -1, dtype=np.intp)
    if w.size == 0:
        return match
    rows = np.flatnonzero(w.max(axis=1) > 0)
    # rows without an edge would only loosen the column pruning
    match[rows] = _match_positive(w[rows] if rows.size < w.shape[0] else w)
    return match


class _Scratch(threading.local):
    """Reused buffers for the column selection and the cost array of the solver.

    A fresh array of 100 x 1000 floats costs a page fault per 4 KiB on first
    touch (see incentive._Scratch); so does scipy's own negation when asked to
    maximize, which is why the cost is negated here into a reused buffer.
    """

    def __init__(self) -> None:
        self.by_col = np.empty(0)
        self.cost = np.empty(0)
        self.keep = np.zeros(0, dtype=bool)

    def take(self, m: int, cols: int) -> np.ndarray:
        """An m x cols buffer for the selected columns."""
        if self.by_col.size < m * cols:
            self.by_col = np.empty(2 * m * cols)
        return self.by_col[: m * cols].reshape(m, cols)

    def cost_buffer(self, rows: int, cols: int) -> np.ndarray:
        if self.cost.size < rows * cols:
            self.cost = np.empty(2 * rows * cols)
        return self.cost[: rows * cols].reshape(rows, cols)

    def mask(self, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """An m x n mask, and its rows as whole uint64 words (padded with False)."""
        words = -(-n // 8)
        if self.keep.size < m * words * 8:
            self.keep = np.zeros(2 * m * words * 8, dtype=bool)
        full = self.keep[: m * words * 8].reshape(m, words * 8)
        full[:, n:] = False
        return full[:, :n], full.view(np.uint64)


_scratch = _Scratch()


def _top_columns(w: np.ndarray) -> np.ndarray:
    """Columns that hold an optimal matching: the union of every row's K best.

    With K rows, row r can always be matched within its K best columns: at most
    K - 1 other rows occupy some of them, and moving r to a free one loses
    nothing. So the union of the rows' top-K sets contains a maximum weight
    matching. When tasks far outnumber robots this union is a fraction of the
    columns and the solver, whose cost grows with them, gains more than the
    selection costs. Rows without edges only make K larger than it need be.
    """
    k, n = w.shape
    # On the int64 view, positive floats keep their order and every float <= 0
    # is <= 0 (negative ones in reverse, which no threshold here distinguishes);
    # integer partitions and comparisons skip the float ones' NaN handling.
    bits = w.view(np.int64)
    # The K-th largest of each row, estimated on a strided sample of the columns
    # (an exact partition of all of them costs as much as the solve it saves),
    # then checked: a row whose threshold leaves fewer than K columns gets the
    # exact one. Thresholds stay at or above the least positive float (1 as
    # int64), so non-edges are never selected.
    stride = max(1, n // k)
    sample = bits[:, ::stride]
    # aim 1.5 K columns above the threshold, so that few rows fall short
    q = k if stride == 1 else min(sample.shape[1], -(-3 * k // (2 * stride)))
    tau = np.partition(sample, sample.shape[1] - q, axis=1)[:, sample.shape[1] - q]
    np.maximum(tau, 1, out=tau)
    keep, words = _scratch.mask(k, n)
    # The same test on the floats (tau >= 1 is a positive float, above which the
    # two orders agree and no float <= 0 lies): the float comparison is faster.
    np.greater_equal(w, tau.view(np.float64)[:, None], out=keep)
    # Each True is one set bit of a word: a popcount of 1/8 of the row beats
    # count_nonzero, which casts every bool.
    short = np.flatnonzero((np.bitwise_count(words).sum(axis=1) < k) & (tau > 1))
    if short.size:
        exact = np.partition(bits[short], n - k, axis=1)[:, n - k]
        keep[short] = bits[short] >= np.maximum(exact, 1)[:, None]
    return np.flatnonzero(keep.any(axis=0))


def _match_positive(w: np.ndarray, *, presorted: bool = False) -> np.ndarray:
    """max_weight_matching without validation; entries <= 0 are no edge and `w` is
    not modified. Every row counts towards the pruning bound of
    :func:`_top_columns`: callers drop rows known to have no edge.

    The solver augments one row at a time, and taking the rows with the richest
    edges first keeps its augmenting paths short (about 4x faster on mid-mission
    flood states); rows are so ordered here unless the caller has `presorted`
    them (a decision orders robots by their incentive bound before it builds the
    array). Either way the result is a function of the array alone.
    """
    m, n = w.shape
    match = np.full(m, -1, dtype=np.intp)
    if w.size == 0:
        return match
    if n > 3 * m and m > 1:
        cols = _top_columns(w)
        if presorted:
            rows = np.arange(m)
            cost = _scratch.cost_buffer(m, cols.size)
            # mode="clip": with `out`, the default mode buffers the whole gather
            np.take(w, cols, axis=1, out=cost, mode="clip")
        else:
            by_col = _scratch.take(m, cols.size)
            np.take(w, cols, axis=1, out=by_col, mode="clip")
            best = by_col.max(axis=1)  # a row's maximum is always among its selected columns
            rows = np.flatnonzero(best > 0)
            rows = rows[np.argsort(-best[rows], kind="stable")]
            cost = _scratch.cost_buffer(rows.size, cols.size)
            np.take(by_col, rows, axis=0, out=cost, mode="clip")
    else:
        best = w.max(axis=1)
        rows = np.flatnonzero(best > 0)
        if not presorted:
            rows = rows[np.argsort(-best[rows], kind="stable")]
        if presorted and rows.size == m:
            # every row has an edge (the usual decision): the same array as below,
            # gathered in one pass instead of a row copy and a 2-D fancy index
            cols = np.flatnonzero((w > 0).any(axis=0))
            cost = _scratch.cost_buffer(m, cols.size)
            np.take(w, cols, axis=1, out=cost, mode="clip")
        else:
            cols = np.flatnonzero((w[rows] > 0).any(axis=0))
            cost = w[np.ix_(rows, cols)]
    if rows.size == 0 or cols.size == 0:
        return match
    np.negative(cost, out=cost)
    # Non-edges (cost >= 0) to 0: on the int64 view of finite floats, positive
    # ones stay positive and negative ones negative, and the integer minimum
    # runs several times faster than the float one, which checks for NaN.
    bits = cost.view(np.int64)
    np.minimum(bits, 0, out=bits)
    r, c = linear_sum_assignment(cost)
    real = cost[r, c] < 0
    match[rows[r[real]]] = cols[c[real]]
    return match


def matching_weight(weights: ArrayLike, match: ArrayLike) -> float:
    """Total weight of a matching given as the row-to-column array of
    :func:`max_weight_matching`; raises ``ValueError`` if it is not a matching on
    real edges."""
    w = _validated(weights)
    m = np.asarray(match, dtype=np.intp)
    if m.shape != (w.shape[0],):
        raise ValueError(f"match must have shape ({w.shape[0]},), got {m.shape}")
    rows = np.flatnonzero(m >= 0)
    cols = m[rows]
    if cols.size and cols.max() >= w.shape[1]:
        raise ValueError(f"match uses column {cols.max()} but weights has {w.shape[1]} columns")
    if np.unique(cols).size != cols.size:
        raise ValueError("match uses a column twice")
    vals = w[rows, cols]
    if (vals <= 0).any():
        r = rows[np.argmax(vals <= 0)]
        raise ValueError(f"match pairs row {r} with column {m[r]}, which is not an edge")
    return float(vals.sum())
