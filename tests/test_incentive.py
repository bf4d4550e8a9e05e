"""Eq. (1) incentives and feasibility, checked against values computed by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator import IncentiveParams, Robots, Tasks, decide, feasible_row, incentive_graph
from allocator.incentive import _outer_difference


def one_robot(range_left=20.0, payload=1, free_time=10.0):
    # At the depot (0, 0); 0.5 km/min.
    return Robots([[0.0, 0.0]], [free_time], [range_left], [payload], 0.5, [0.0, 0.0])


def one_task(deadline=20.0, at=(3.0, 4.0)):
    return Tasks([at], [deadline])


def test_hand_computed_values():
    # d_ri = 5 km, d_i0 = 5 km; t = 10 + 5 / 0.5 = 20 min; Δ = 20 - 10 = 10 km.
    g = incentive_graph(one_robot(), one_task(deadline=25.0))
    assert g.finish_time[0, 0] == pytest.approx(20.0)
    assert g.range_margin[0, 0] == pytest.approx(10.0)
    assert g.feasible[0, 0]
    assert g.weights[0, 0] == pytest.approx(10.0 * math.exp(-20.0 / 300.0))


def test_epsilon_and_alpha_and_service_time():
    g = incentive_graph(
        one_robot(),
        one_task(deadline=25.0),
        IncentiveParams(epsilon=2.0, alpha=60.0, service_time=1.5),
    )
    assert g.finish_time[0, 0] == pytest.approx(21.5)
    assert g.range_margin[0, 0] == pytest.approx(10.0)
    assert g.weights[0, 0] == pytest.approx(8.0 * math.exp(-21.5 / 60.0))


def test_deadline_exactly_met_is_an_edge_and_a_hair_less_is_not():
    assert incentive_graph(one_robot(), one_task(deadline=20.0)).feasible[0, 0]
    g = incentive_graph(one_robot(), one_task(deadline=19.999))
    assert not g.feasible[0, 0]
    assert g.weights[0, 0] == 0.0


def test_range_boundary():
    # Δ = 10 km exactly equal to ε: an edge (Δ >= ε) but no incentive; beyond it no edge.
    g = incentive_graph(one_robot(), one_task(deadline=50.0), IncentiveParams(epsilon=10.0))
    assert g.feasible[0, 0] and g.weights[0, 0] == 0.0
    g = incentive_graph(one_robot(), one_task(deadline=50.0), IncentiveParams(epsilon=10.5))
    assert not g.feasible[0, 0]
    g = incentive_graph(one_robot(range_left=9.99), one_task(deadline=50.0))
    assert not g.feasible[0, 0]
    assert g.range_margin[0, 0] == pytest.approx(-0.01)


def test_robot_without_payload_or_range_takes_no_part():
    assert not incentive_graph(one_robot(payload=0), one_task(deadline=50.0)).feasible.any()
    assert not incentive_graph(one_robot(range_left=0.0), one_task(at=(0.0, 0.0))).active[0]


def test_vectorized_matches_scalar_formula():
    rng = np.random.default_rng(3)
    m, n = 7, 11
    robots = Robots(
        rng.uniform(0, 30, (m, 2)),
        rng.uniform(0, 100, m),
        rng.uniform(0, 140, m),
        rng.integers(0, 3, m),
        rng.uniform(0.3, 1.0, m),
        rng.uniform(0, 30, (m, 2)),
    )
    tasks = Tasks(rng.uniform(0, 30, (n, 2)), rng.uniform(0, 300, n))
    p = IncentiveParams(epsilon=1.0, alpha=200.0, service_time=0.5)
    g = incentive_graph(robots, tasks, p)
    for r in range(m):
        for i in range(n):
            d_ri = math.dist(robots.position[r], tasks.position[i])
            d_i0 = math.dist(tasks.position[i], robots.depot[r])
            t = robots.free_time[r] + d_ri / robots.speed[r] + 0.5
            delta = robots.range_left[r] - d_ri - d_i0
            edge = (
                robots.payload[r] > 0
                and robots.range_left[r] > 1.0
                and t <= tasks.deadline[i]
                and delta >= 1.0
            )
            assert g.feasible[r, i] == edge
            assert g.finish_time[r, i] == pytest.approx(t)
            assert g.range_margin[r, i] == pytest.approx(delta)
            want = max(0.0, delta - 1.0) * math.exp(-t / 200.0) if edge else 0.0
            assert g.weights[r, i] == pytest.approx(want)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Robots([[0, 0]], [np.nan], [1], [1], 1, [0, 0]), r"Robots.free_time\[0\] is nan"),
        (lambda: Robots([[0, 0]], [0], [1], [1], 0.0, [0, 0]), r"Robots.speed\[0\] is 0.0"),
        (
            lambda: Robots([[0, 0]], [0, 1], [1], [1], 1, [0, 0]),
            r"Robots.free_time must have shape \(1,\)",
        ),
        (lambda: Robots([[0, 0, 0]], [0], [1], [1], 1, [0, 0]), r"Robots.position must have shape"),
        (lambda: Robots([[0, 0], [1, 1]], [0, 0], [1, 1], [1, 1], 1, [0, 0], ids=[3, 3]), "unique"),
        (lambda: Tasks([[0, np.inf]], [1]), r"Tasks.position\[0\] is not finite"),
        (lambda: IncentiveParams(alpha=0), "alpha"),
        (lambda: IncentiveParams(epsilon=-1), "epsilon"),
    ],
)
def test_bad_state_is_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("shared", [True, False], ids=["one depot and speed", "per robot"])
@pytest.mark.parametrize("m_max, n_max", [(8, 30), (40, 700)], ids=["small", "large"])
def test_feasible_row_is_the_graph_row_bit_for_bit(m_max, n_max, shared):
    # "large" arrays take the BLAS outer differences, "small" ones numpy's; a
    # shared depot and speed take the vector and scalar passes.
    rng = np.random.default_rng(11)
    matched = 0
    for _ in range(12):
        m, n = int(rng.integers(1, m_max)), int(rng.integers(0, n_max))
        robots = Robots(
            rng.uniform(0, 30, (m, 2)),
            rng.uniform(0, 200, m),
            rng.uniform(0, 140, m),
            rng.integers(0, 3, m),
            2 / 3 if shared else rng.uniform(0.3, 1.0, m),
            [15.0, 15.0] if shared else rng.uniform(0, 30, (m, 2)),
        )
        # some deadlines exactly at a robot's finish time, to hit the boundary
        tasks = Tasks(rng.uniform(0, 30, (n, 2)), rng.uniform(0, 300, n))
        p = IncentiveParams(epsilon=float(rng.choice([0.0, 3.0])), service_time=0.5)
        g = incentive_graph(robots, tasks, p)
        tasks = Tasks(
            tasks.position, np.where(rng.random(n) < 0.3, g.finish_time[0], tasks.deadline)
        )
        g = incentive_graph(robots, tasks, p)
        for r in range(m):
            np.testing.assert_array_equal(feasible_row(robots, r, tasks, p), g.feasible[r])
            d = decide(int(robots.ids[r]), robots, tasks, p)
            if d.task_id is not None:
                # the decision's own fast path reports the graph's values exactly
                assert d.finish_time == g.finish_time[r, d.task_id]
                assert d.incentive == g.weights[r, d.task_id]
                matched += 1
    assert matched >= 5  # the decision checks above did run


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 120),
    st.integers(0, 900),
    st.sampled_from([1e-3, 1.0, 30.0, 1e6]),
    st.integers(0, 2**32 - 1),
)
def test_outer_difference_is_numpys_subtraction_bit_for_bit(m, n, scale, seed):
    # The BLAS path is exact only if the library rounds the one sum it makes;
    # this pins that on the machine that runs it.
    rng = np.random.default_rng(seed)
    a = rng.normal(0, scale, n)
    b = rng.normal(0, scale, m)
    if n:
        a[rng.random(n) < 0.2] = b[0]  # exact zeros
    b[rng.random(m) < 0.2] = -0.0
    out = np.empty((m, n))
    _outer_difference(a, b, out)
    expected = a - b[:, None]
    # exact equality (no tolerance); +0 and -0 count as equal, as they do downstream
    np.testing.assert_array_equal(out, expected)
