"""dec-plus's sortie mode: which sortie a robot starts, how it flies it on, how robots
that choose together share the list, when the book stops applying, and whole missions
flown in it (legal, deterministic, and on the paper's 1000-victim set, at the issue's
targets)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator import IncentiveParams, Reason, Robots, Tasks
from allocator.decision_plus import PlusParams, decide_plus
from allocator.sortie_mode import SortieBook, decide_sortie
from mission.datasets import flood_set, load_mat
from mission.methods import DecPlus
from mission.shapes import generate_shape
from mission.simulator import simulate

P = IncentiveParams(alpha=300.0)
SPEED = 2 / 3
DEPOT = [0.0, 0.0]


def _robots(n: int, *, at=None, free=None, payload=5, ids=None) -> Robots:
    at = np.zeros((n, 2)) if at is None else np.asarray(at, dtype=float)
    free = np.zeros(n) if free is None else np.asarray(free, dtype=float)
    return Robots(at, free, np.full(n, 140.0), np.full(n, payload), SPEED, DEPOT, ids=ids)


def _two_clusters(near_due=300.0, far_due=300.0) -> Tasks:
    # five victims 2 km east, five 9 km west
    near = np.array([[2.0, 0.0], [2.1, 0.2], [2.2, -0.1], [2.0, 0.3], [2.3, 0.1]])
    far = np.array([[-9.0, 0.0], [-9.1, 0.2], [-9.2, -0.1], [-9.0, 0.3], [-9.3, 0.1]])
    due = np.r_[np.full(5, near_due), np.full(5, far_due)]
    return Tasks(np.vstack([near, far]), due, np.arange(100, 110))


def _book(tasks: Tasks) -> SortieBook:
    return SortieBook.cut(tasks, np.array(DEPOT), 5, speed=SPEED)


def test_the_book_cuts_the_clusters_into_their_sorties():
    book = _book(_two_clusters())
    assert sorted(sorted(s.tolist()) for s in book.sorties) == [
        list(range(100, 105)),
        list(range(105, 110)),
    ]
    copy = book.for_robot()
    assert copy.sorties is book.sorties and copy.plan == [] and copy.picks == 0


def test_the_sortie_due_first_is_flown_when_the_fleet_can_afford_both():
    tasks = _two_clusters(near_due=300.0, far_due=200.0)
    book = _book(tasks)
    d = decide_sortie(0, _robots(1), tasks, P, book, horizon=300.0)
    assert d.reason is Reason.SORTIE and 105 <= d.task_id < 110
    assert sorted([d.task_id, *book.plan]) == list(range(105, 110))
    assert book.picks == 1


def test_a_victim_nobody_reaches_in_time_does_not_hold_its_sortie_back():
    # the far cluster is due first, and one of its victims at minute 5, which no
    # robot 9 km out reaches (13.5 min): its four sortie-mates are still flown first.
    # Seen on edge seed 2 with 5 robots: two sorties of urgent victims were never
    # started for one victim each that could not be saved, and all ten were lost.
    tasks = _two_clusters(near_due=300.0, far_due=200.0)
    tasks = Tasks(tasks.position, np.r_[tasks.deadline[:5], 5.0, tasks.deadline[6:]], tasks.ids)
    book = _book(tasks)
    assert sorted(sorted(s.tolist()) for s in book.sorties)[1] == list(range(105, 110))
    d = decide_sortie(0, _robots(1), tasks, P, book, horizon=300.0)
    assert d.reason is Reason.SORTIE and 106 <= d.task_id < 110
    assert sorted([d.task_id, *book.plan]) == list(range(106, 110))


def test_a_sortie_the_fleet_cannot_afford_is_left_however_urgent():
    # sorties of about 4.6, 8.6 and 18.6 km (2 km east, 4 km north, 9 km west); one
    # robot with 15 minutes left flies 10 km: the first two are what the fleet can
    # reach, the west one (due first) is left, and of the two the one due first is flown
    five = np.array([[0.0, 0.0], [0.1, 0.2], [0.2, -0.1], [0.0, 0.3], [0.3, 0.1]])
    pos = np.vstack([five + np.array(c) for c in ([2.0, 0.0], [0.0, 4.0], [-9.0, 0.0])])
    due = np.repeat([300.0, 250.0, 200.0], 5)
    tasks = Tasks(pos, due, np.arange(100, 115))
    d = decide_sortie(0, _robots(1), tasks, P, _book(tasks), horizon=15.0)
    assert 105 <= d.task_id < 110
    # with the whole mission ahead, the west one
    d = decide_sortie(0, _robots(1), tasks, P, _book(tasks), horizon=300.0)
    assert 110 <= d.task_id < 115


def test_a_sortie_too_long_for_its_deadlines_is_flown_in_its_largest_part_that_fits():
    # five victims 2 km apart on an arc 4 km out, all due at minute 12.5: each alone is
    # reached at 6, but one after the other at 6, 9, 12, 15, 18: three of them fit
    step = 2 * np.arcsin(1 / 4)
    pos = 4 * np.array([[np.cos(k * step), np.sin(k * step)] for k in range(5)])
    tasks = Tasks(pos, np.full(5, 12.5), np.arange(100, 105))
    book = _book(tasks)
    assert len(book.sorties) == 1
    d = decide_sortie(0, _robots(1), tasks, P, book, horizon=300.0)
    flown = [d.task_id, *book.plan]
    assert len(flown) == 3 and max(flown) - min(flown) == 2  # three neighbours


def test_the_robot_flies_its_sortie_on_in_its_shortest_order():
    tasks = _two_clusters()
    book = _book(tasks)
    first = decide_sortie(0, _robots(1), tasks, P, book, horizon=300.0)
    rest = list(book.plan)
    # at the first victim, with the four others open and one kit used
    i = int(np.flatnonzero(tasks.ids == first.task_id)[0])
    there = _robots(1, at=[tasks.position[i]], free=[first.finish_time], payload=4)
    left = Tasks(
        np.delete(tasks.position, i, 0), np.delete(tasks.deadline, i), np.delete(tasks.ids, i)
    )
    nxt = decide_sortie(0, there, left, P, book, horizon=300.0)
    assert nxt.task_id == rest[0] and book.plan == rest[1:]


def test_a_robot_whose_sortie_is_taken_takes_the_victim_nearest_its_way_home():
    tasks = _two_clusters()
    book = _book(tasks)
    book.plan = [999]  # its sortie's victims are all gone
    there = _robots(1, at=[[-5.0, 0.0]], free=[30.0], payload=3)
    d = decide_sortie(0, there, tasks, P, book, horizon=300.0)
    # 4 km to the far cluster and 9 km home from it, against 7 km and 2 km: the near one
    home_detour = np.hypot(*(tasks.position - [-5.0, 0.0]).T) + np.hypot(*tasks.position.T)
    assert d.task_id == int(tasks.ids[np.argmin(home_detour)])
    assert book.plan == []


def test_a_begun_sortie_is_not_started_by_another_robot():
    tasks = _two_clusters(near_due=200.0, far_due=300.0)
    book = _book(tasks)
    # a peer took one victim of the near sortie: the near sortie is no longer whole
    keep = tasks.ids != 102
    seen = Tasks(tasks.position[keep], tasks.deadline[keep], tasks.ids[keep])
    d = decide_sortie(0, _robots(1), seen, P, book, horizon=300.0)
    assert 105 <= d.task_id < 110


def test_robots_choosing_together_share_the_list_by_id_then_by_arrival():
    tasks = _two_clusters(near_due=200.0, far_due=250.0)
    at_start = _robots(2, ids=[4, 9])
    # at the mission's start both see each other idle at the depot: by id
    a, b = _book(tasks), _book(tasks)
    da = decide_sortie(4, at_start, tasks, P, a, horizon=300.0)
    db = decide_sortie(9, at_start, tasks, P, b, horizon=300.0)
    assert 100 <= da.task_id < 105 and 105 <= db.task_id < 110
    # later, a peer idle at the depot in the robot's view chose first (news not heard yet)
    a.picks = b.picks = 1
    da = decide_sortie(4, at_start, tasks, P, a, horizon=300.0)
    assert 105 <= da.task_id < 110


def test_a_released_task_makes_the_book_stale_and_dec_plus_matches_again():
    tasks = _two_clusters()
    book = _book(tasks)
    book.plan = [101]
    assert book.holds(tasks)
    more = Tasks(
        np.vstack([tasks.position, [[1.0, 1.0]]]), np.r_[tasks.deadline, 300.0], np.r_[tasks.ids, 7]
    )
    assert not book.holds(more) and book.stale and book.plan == []
    assert not book.holds(tasks)  # stale for good


def test_decide_plus_flies_sorties_only_when_the_fleet_is_overloaded():
    tasks = _two_clusters()
    q = PlusParams(horizon=300.0, capacity=5.0)
    busy = decide_plus(
        0, _robots(1), tasks, P, PlusParams(horizon=20.0, capacity=5.0), book=_book(tasks)
    )
    assert busy.reason is Reason.SORTIE
    book = _book(tasks)
    book.plan = [101]
    spare = decide_plus(0, _robots(4), tasks, P, q, book=book)
    assert spare.reason is Reason.MATCHED and book.plan == []
    no_book = decide_plus(0, _robots(1), tasks, P, PlusParams(horizon=20.0, capacity=5.0))
    assert no_book.reason is not Reason.SORTIE
    # a task released after the cut: matching again, for good
    book = _book(tasks)
    more = Tasks(
        np.vstack([tasks.position, [[1.0, 1.0]]]), np.r_[tasks.deadline, 300.0], np.r_[tasks.ids, 7]
    )
    late = decide_plus(0, _robots(1), more, P, PlusParams(horizon=20.0, capacity=5.0), book=book)
    assert late.reason is not Reason.SORTIE and book.stale


@pytest.mark.parametrize("latency", [0.0, 2.0])
def test_missions_in_sortie_mode_are_legal_and_deterministic(latency):
    sc = generate_shape("flood", 200, 3)  # 4 robots for 200 victims: overloaded
    runs = [simulate(sc, "dec-plus", robots=4, latency=latency, seed=1) for _ in range(2)]
    a, b = runs
    np.testing.assert_array_equal(a.done_by, b.done_by)
    np.testing.assert_array_equal(a.done_time, b.done_time)
    done = a.done_by >= 0
    assert (a.done_time[done] <= sc.tasks.deadline[done] + 1e-9).all()
    if latency == 0:
        assert a.conflicts == 0
    delivered = [s.task for route in a.routes for s in route if s.delivered]
    assert len(delivered) == len(set(delivered)) == done.sum()
    assert a.tasks_done + a.tasks_open + a.tasks_expired == a.tasks_total
    for route in a.routes:
        assert all(s.range_left_km >= -1e-6 for s in route)
        assert all(s.payload >= 0 for s in route)
    matching = simulate(sc, DecPlus(sortie_load=float("inf")), robots=4, latency=latency, seed=1)
    assert not np.array_equal(a.done_by, matching.done_by)  # the sortie mode did decide


@settings(max_examples=12, deadline=None)
@given(
    st.sampled_from(["flood", "villages", "edge", "urgent"]),
    st.integers(0, 1000),
    st.integers(20, 80),
    st.integers(1, 4),
)
def test_no_task_is_served_twice_or_late_in_sortie_mode(shape, seed, n, robots):
    sc = generate_shape(shape, n, seed)
    res = simulate(sc, "dec-plus", robots=robots, seed=seed)
    delivered = [s.task for route in res.routes for s in route if s.delivered]
    assert len(delivered) == len(set(delivered))
    done = res.done_by >= 0
    assert (res.done_time[done] <= sc.tasks.deadline[done] + 1e-9).all()
    assert res.conflicts == 0
    assert res.tasks_done + res.tasks_open + res.tasks_expired == res.tasks_total


@pytest.mark.skipif(not flood_set(1000, 1).exists(), reason="paper data sets absent")
def test_paper_set_at_ten_and_twenty_robots_reaches_the_planners_figures():
    # issue 12's targets on n1000_run_1 (the tuning set): 0.672 at 10 robots and 0.990
    # at 20 (OR-Tools and PyVRP given 300 s); dec's own are 0.644 and 0.894
    sc = load_mat(flood_set(1000, 1))
    assert simulate(sc, "dec-plus", robots=10).completion_rate >= 0.672
    assert simulate(sc, "dec-plus", robots=20).completion_rate >= 0.990


def test_robots_given_the_mission_cut_the_same_book_whatever_they_saw_claimed():
    tasks = _two_clusters(near_due=200.0)
    a, b = DecPlus(), DecPlus()
    for m in (a, b):
        m.start(None, 0, 0)  # as a live agent starts its method
        m.know_mission(tasks, np.array(DEPOT), 5, SPEED, 300.0)
    # b's first view lacks the task a took first
    a.decide(0, _robots(2, ids=[0, 1]), tasks, P)
    keep = tasks.ids != 100
    b.decide(1, _robots(2, ids=[0, 1]), tasks.subset(keep), P)
    assert [s.tolist() for s in a._books[0].sorties] == [s.tolist() for s in b._books[1].sorties]
    assert a.plus.horizon == 300.0 and a.plus.capacity == 5.0


def test_an_agent_tells_its_method_the_tasks_known_at_the_start():
    from types import SimpleNamespace

    from uav_bridge.agent_claims import ClaimsMixin
    from uav_bridge.peers import TaskArrays

    told = []
    known = TaskArrays(
        np.array([1, 2, 3]),
        np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]),
        np.array([50.0, np.inf, 90.0]),
        np.array([0.0, 0.0, 30.0]),  # task 3 is released at minute 30
    )
    agent = SimpleNamespace(
        view=SimpleNamespace(task_arrays=lambda: known),
        method=SimpleNamespace(know_mission=lambda *a: told.append(a)),
        depot=np.zeros(2),
        cfg=SimpleNamespace(capacity=4, speed_km_min=0.5, horizon_min=120.0),
        _told_mission=False,
    )
    ClaimsMixin._tell_mission(agent)
    ((tasks, _depot, capacity, speed, horizon),) = told
    assert tasks.ids.tolist() == [1, 2] and tasks.deadline.tolist() == [50.0, 120.0]
    assert (capacity, speed, horizon) == (4, 0.5, 120.0) and agent._told_mission


def test_a_long_sortie_too_late_as_a_whole_is_flown_cut_short():
    # twelve kits a sortie, twelve victims 1 km apart on an arc 4 km out, all due at
    # minute 12.5: each alone is reached at 6, one after the other at 6, 7.5, ...:
    # five fit, five neighbours from one end of the arc
    step = 2 * np.arcsin(1 / 8)
    pos = 4 * np.array([[np.cos(k * step), np.sin(k * step)] for k in range(12)])
    tasks = Tasks(pos, np.full(12, 12.5), np.arange(100, 112))
    book = SortieBook.cut(tasks, np.array(DEPOT), 12, speed=SPEED)
    assert len(book.sorties) == 1
    d = decide_sortie(0, _robots(1, payload=12), tasks, P, book, horizon=300.0)
    flown = sorted([d.task_id, *book.plan])
    assert flown in (list(range(100, 105)), list(range(107, 112)))


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 5),
    st.integers(1, 40),
    st.integers(0, 10_000),
    st.floats(0.0, 2.0),
)
def test_the_load_by_deadline_is_the_worst_deadline_s_tasks_over_the_deliveries_by_then(
    m, n, seed, between
):
    from allocator.decision_plus import _demand_load, _sortie_kits

    rng = np.random.default_rng(seed)
    robots = Robots(
        rng.uniform(-5, 5, (m, 2)),
        rng.uniform(0, 100, m),
        np.full(m, 140.0),
        rng.integers(1, 6, m),
        rng.uniform(0.3, 1.0, m),
        DEPOT,
    )
    tasks = Tasks(rng.uniform(-8, 8, (n, 2)), rng.uniform(1, 400, n), np.arange(n))
    now = float(robots.free_time.min())
    q = PlusParams(horizon=300.0)
    d0 = np.hypot(*tasks.position.T)
    got = _demand_load(robots, tasks, d0, now, q, between)
    # brute force over every deadline, each robot's flight until then
    kits = _sortie_kits(robots, q)
    per_kit = 2.0 * d0.mean() / kits + between
    want = 0.0
    for t in np.minimum(tasks.deadline, 300.0):
        flight = sum(
            v * max(t - max(f, now), 0.0)
            for f, v in zip(robots.free_time, robots.speed, strict=True)
        )
        deliverable = flight / per_kit
        if deliverable >= m * kits:
            due = int((np.minimum(tasks.deadline, 300.0) <= t).sum())
            want = max(want, due / deliverable)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12)


def test_a_fleet_able_to_serve_all_by_the_end_but_not_by_an_early_deadline_flies_sorties():
    # ten victims 2 km out, all due at minute 7: over the whole mission one robot
    # could serve 250, but by minute 7 only six (4.7 km of flight at 0.8 km a kit)
    tasks = Tasks(
        np.c_[np.full(10, 2.0), np.linspace(-0.4, 0.4, 10)], np.full(10, 7.0), np.arange(10)
    )
    q = PlusParams(horizon=300.0, capacity=5.0)
    by_due = decide_plus(0, _robots(1), tasks, P, q, book=_book(tasks))
    assert by_due.reason is Reason.SORTIE
    by_end = decide_plus(
        0, _robots(1), tasks, P, PlusParams(horizon=300.0, capacity=5.0, sortie_by_deadline=False),
        book=_book(tasks),
    )  # fmt: skip
    assert by_end.reason is not Reason.SORTIE
