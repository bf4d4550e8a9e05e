"""max_weight_matching against networkx (an independent oracle) and brute force."""

from itertools import permutations

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocator import matching_weight, max_weight_matching


def networkx_weight(w: np.ndarray) -> float:
    g = nx.Graph()
    rows, cols = np.nonzero(w > 0)
    g.add_weighted_edges_from(
        (("r", int(r)), ("t", int(c)), float(w[r, c])) for r, c in zip(rows, cols, strict=True)
    )
    return float(sum(g[u][v]["weight"] for u, v in nx.max_weight_matching(g)))


def check_against_oracle(w: np.ndarray) -> None:
    match = max_weight_matching(w)
    assert match.shape == (w.shape[0],)
    assert match.dtype.kind == "i"
    ours = matching_weight(w, match)  # also checks: a matching, real edges only
    oracle = networkx_weight(w)
    assert ours == pytest.approx(oracle, rel=1e-9, abs=1e-12)


def weights(draw, m, n, density):
    w = draw(arrays(np.float64, (m, n), elements=st.floats(0.001, 1000.0)))
    mask = draw(arrays(np.bool_, (m, n), elements=st.booleans())) if density is None else None
    if density is not None:
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        mask = rng.random((m, n)) < density
    return np.where(mask, w, draw(st.sampled_from([0.0, -1.0])))


@st.composite
def instances(draw):
    m = draw(st.integers(0, 9))
    n = draw(st.integers(0, 9))
    density = draw(st.sampled_from([None, 0.1, 0.3, 1.0]))
    return weights(draw, m, n, density)


@settings(max_examples=300, deadline=None)
@given(instances())
def test_same_weight_as_networkx(w):
    check_against_oracle(w)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([(5, 40), (40, 5), (30, 30)]),
    st.sampled_from([0.05, 0.5, 1.0]),
)
def test_larger_random_instances(seed, shape, density):
    rng = np.random.default_rng(seed)
    w = rng.random(shape) * 100 * (rng.random(shape) < density)
    check_against_oracle(w)


def brute_force(w: np.ndarray) -> float:
    m, n = w.shape
    best = 0.0
    cols = list(range(n)) + [-1] * m
    for perm in set(permutations(cols, m)):
        total = sum(w[r, c] for r, c in enumerate(perm) if c >= 0 and w[r, c] > 0)
        best = max(best, total)
    return best


@pytest.mark.parametrize("seed", range(30))
def test_brute_force_tiny(seed):
    rng = np.random.default_rng(seed)
    m, n = rng.integers(1, 4), rng.integers(1, 5)
    w = np.round(rng.random((m, n)) * 10, 1) * (rng.random((m, n)) < 0.6)
    match = max_weight_matching(w)
    assert matching_weight(w, match) == pytest.approx(brute_force(w))


def test_never_uses_a_missing_edge():
    # Robot 1 has no edge at all; the reference code would still hand it a column.
    w = np.array([[5.0, 4.0], [0.0, 0.0], [3.0, 0.0]])
    match = max_weight_matching(w)
    assert match[1] == -1
    assert matching_weight(w, match) == pytest.approx(7.0)
    assert match.tolist() == [1, -1, 0]


def test_negative_entries_are_not_edges():
    assert max_weight_matching([[-5.0, -1.0]]).tolist() == [-1]


def test_all_zero_and_empty():
    assert max_weight_matching(np.zeros((3, 4))).tolist() == [-1, -1, -1]
    assert max_weight_matching(np.zeros((0, 4))).tolist() == []
    assert max_weight_matching(np.zeros((2, 0))).tolist() == [-1, -1]


def test_does_not_modify_input():
    w = np.array([[1.0, -2.0], [3.0, 4.0]])
    before = w.copy()
    max_weight_matching(w)
    np.testing.assert_array_equal(w, before)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ([[1.0, np.nan]], r"weights\[0, 1\] is NaN"),
        ([[1.0], [np.inf]], r"weights\[1, 0\] is inf"),
        ([1.0, 2.0], "2-D"),
        (np.zeros((2, 2, 2)), "2-D"),
        ([["a", "b"]], "numeric"),
    ],
)
def test_bad_input_is_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        max_weight_matching(bad)


def test_matching_weight_rejects_non_matchings():
    w = np.array([[1.0, 2.0], [3.0, 0.0]])
    with pytest.raises(ValueError, match="twice"):
        matching_weight(w, [0, 0])
    with pytest.raises(ValueError, match="not an edge"):
        matching_weight(w, [0, 1])


@pytest.mark.parametrize("seed", range(6))
def test_many_more_tasks_than_robots_with_ties(seed):
    # n >> m takes the column-pruning path; small integer weights make ties and
    # thresholds that fall between equal values.
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 15))
    w = rng.integers(0, 4, (m, 300)).astype(float)
    w[rng.random(m) < 0.3] = 0.0  # some robots without any edge
    check_against_oracle(w)


def test_pruning_keeps_a_row_whose_only_edges_are_poor():
    # Row 0 likes only column 0, which every other row likes best too.
    w = np.zeros((4, 50))
    w[:, 0] = [1.0, 9.0, 9.0, 9.0]
    w[1:, 1:] = np.linspace(5.0, 1.0, 49)
    check_against_oracle(w)


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(1, 12),
    n_per_m=st.integers(1, 3),
    ties=st.booleans(),
)
def test_presorted_rows_with_edges_solve_the_array_they_always_did(seed, m, n_per_m, ties):
    # The decision's path when every row has an edge and tasks are at most 3x the
    # robots gathers the cost in one pass; the solver must see the very array that
    # w[np.ix_(rows, cols)] gave, so that ties (equal rows, small integers) are
    # broken as before.
    from scipy.optimize import linear_sum_assignment

    from allocator.matching import _match_positive

    rng = np.random.default_rng(seed)
    n = m * n_per_m
    w = rng.integers(0, 4, (m, n)).astype(float) if ties else rng.random((m, n))
    w[rng.random((m, n)) < 0.3] = 0.0
    w[:, 0] = np.maximum(w[:, 0], 0.5)  # every row has an edge
    if ties and m > 1:
        w[1] = w[0]
    rows = np.arange(m)
    cols = np.flatnonzero((w[rows] > 0).any(axis=0))
    cost = -w[np.ix_(rows, cols)]
    np.minimum(cost, 0.0, out=cost)
    r, c = linear_sum_assignment(cost)
    want = np.full(m, -1)
    real = cost[r, c] < 0
    want[rows[r[real]]] = cols[c[real]]
    assert np.array_equal(_match_positive(w, presorted=True), want)
