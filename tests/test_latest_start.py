"""The fleet's backward schedule (allocator.latest_start) against a plain loop and the
forward earliest-deadline-first test, and what it changes in dec-plus's decisions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator import IncentiveParams, Robots, Tasks
from allocator.decision_plus import PlusParams, decide_plus
from allocator.latest_start import latest_starts
from mission.methods import DecPlus
from mission.shapes import generate_shape
from mission.simulator import simulate

P = IncentiveParams(alpha=300.0)
DEPOT = np.array([10.0, 10.0])


def _state(seed: int, m: int, n: int, groups: int) -> tuple[Robots, Tasks, np.ndarray]:
    rng = np.random.default_rng(seed)
    robots = Robots(
        rng.uniform(0, 20, size=(m, 2)),
        rng.uniform(0, 60, size=m),
        rng.uniform(10, 140, size=m),
        rng.integers(0, 6, size=m),
        rng.uniform(0.5, 1.0, size=m),
        DEPOT,
    )
    # few distinct deadlines make ties, as villages cut off at once do
    deadline = rng.choice(rng.uniform(20, 300, size=groups), size=n)
    tasks = Tasks(rng.uniform(0, 20, size=(n, 2)), deadline, rng.permutation(1000)[:n])
    d0 = np.hypot(*(tasks.position - DEPOT).T)
    return robots, tasks, d0


def _work(robots: Robots, d0: np.ndarray, q: float, b: float) -> np.ndarray:
    return (2.0 * d0 / q + b) / (float(np.mean(robots.speed)) * len(robots))


def _loop_starts(deadline: np.ndarray, work: np.ndarray) -> list[float]:
    """Latest starts by a loop: latest deadline first, each task ends when the next
    begins or at its deadline, whichever is earlier; a group of equal deadlines
    begins with the earliest start among its tasks."""
    order = sorted(range(len(deadline)), key=lambda i: -deadline[i])
    start = [0.0] * len(deadline)
    t = float("inf")
    for i in order:
        t = min(t, float(deadline[i])) - float(work[i])
        start[i] = t
    for i in range(len(deadline)):
        start[i] = min(start[j] for j in range(len(deadline)) if deadline[j] == deadline[i])
    return start


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 8), st.integers(1, 40), st.integers(1, 6))
def test_latest_starts_match_a_backward_loop(seed, m, n, groups):
    robots, tasks, d0 = _state(seed, m, n, groups)
    got = latest_starts(robots, tasks, d0, kits_per_sortie=5.0, between_km=0.4)
    want = _loop_starts(tasks.deadline, _work(robots, d0, 5.0, 0.4))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 8),
    st.integers(1, 40),
    st.integers(1, 6),
    st.floats(0.0, 200.0),
)
def test_no_start_before_now_exactly_when_the_forward_schedule_meets_every_deadline(
    seed, m, n, groups, now
):
    # the processor-demand test: earliest deadline first from `now`, one task after
    # another, finishes each by its deadline if and only if no latest start is before now
    robots, tasks, d0 = _state(seed, m, n, groups)
    work = _work(robots, d0, 5.0, 0.4)
    order = np.argsort(tasks.deadline, kind="stable")
    finish = now + np.cumsum(work[order])
    late = float((finish - tasks.deadline[order]).max())
    starts = latest_starts(robots, tasks, d0, kits_per_sortie=5.0, between_km=0.4)
    early = float(now - starts.min())
    assert late == pytest.approx(early, abs=1e-9)  # the same margin, seen from both ends


def test_no_tasks_no_starts():
    robots, tasks, d0 = _state(0, 3, 0, 1)
    assert latest_starts(robots, tasks, d0, kits_per_sortie=5.0, between_km=0.4).shape == (0,)


def _village_choice(cut_off: float, victims: int = 24, **options) -> int:
    """Three robots at the depot; `victims` of a village 8 km off, cut off at
    `cut_off`, and 10 victims 3 km off, due at the end: which village does robot 0
    fly to first (0: the far one)?"""
    rng = np.random.default_rng(3)
    far = np.array([8.0, 0.0]) + rng.normal(size=(victims, 2)) * 0.1
    near = np.array([0.0, 3.0]) + rng.normal(size=(10, 2)) * 0.1
    tasks = Tasks(
        np.vstack([far, near]),
        np.r_[np.full(victims, cut_off), np.full(10, 300.0)],
        np.arange(victims + 10),
    )
    robots = Robots(np.zeros((3, 2)), np.zeros(3), np.full(3, 140.0), np.full(3, 5), 2 / 3, [0, 0])
    q = PlusParams(horizon=300.0, capacity=5.0, **options)
    task = decide_plus(0, robots, tasks, P, q).task_id
    assert task is not None
    return 0 if task < victims else 1


def test_a_village_whose_work_must_begin_now_is_flown_to_before_a_nearer_one():
    # 24 victims need about 40 fleet minutes before minute 50: their latest start is
    # 9 minutes away, while each one's own slack (38 min) leaves them unboosted
    assert _village_choice(50.0) == 0
    assert _village_choice(50.0, backward_schedule=False) == 1


def test_a_schedule_that_does_not_fit_changes_nothing():
    # 48 victims need about 80 fleet minutes: cut off at 95 they fit (the far village
    # first), at 70 they do not, and each task's own slack (58 min) decides as without
    assert _village_choice(95.0, 48) == 0
    assert _village_choice(95.0, 48, backward_schedule=False) == 1
    assert _village_choice(70.0, 48) == _village_choice(70.0, 48, backward_schedule=False) == 1


def test_a_village_cut_off_early_is_served_with_the_backward_schedule():
    # villages seed 0 (tuned), 5 robots: 57 victims 14 km off cut off at minute 214.
    # Each victim's own slack boosted them too late: 34 served (dec 45, vrp 57).
    sc = generate_shape("villages", 200, 0)
    village = sc.tasks.deadline == 214.0
    assert village.sum() == 57
    done = {}
    for on in (True, False):
        res = simulate(sc, DecPlus(backward_schedule=on), robots=5)
        done[on] = (int((res.done_by[village] >= 0).sum()), res.completion_rate)
    dec = simulate(sc, "dec", robots=5)
    assert done[True][0] > max(done[False][0], int((dec.done_by[village] >= 0).sum()))
    assert done[True][1] > max(done[False][1], dec.completion_rate)
