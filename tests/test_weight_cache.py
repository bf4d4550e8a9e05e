"""Incremental weights (allocator.weight_cache): reused rows are the rows computed afresh,
bit for bit, and a decision with the cache is the decision without it."""

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator import IncentiveParams, Robots, Tasks, decide, decision
from allocator import weight_cache as wc
from allocator.decision import _canonical_rows, _order
from allocator.incentive import _shared_depot_distance, _swarm_weights
from allocator.weight_cache import WeightCache, thread_cache


def _fresh(robots, tasks, p):
    rows, cols = _canonical_rows(robots, p), _order(tasks.ids)
    return (
        rows,
        cols,
        _swarm_weights(robots, rows, tasks, cols, p, _shared_depot_distance(robots, tasks)).copy(),
    )


def _state(rng, m, n, *, depots=1, ties=False):
    pos = rng.uniform(0, 30, (m, 2))
    free = rng.uniform(0, 100, m)
    rng_left = rng.uniform(0, 140, m)
    if ties:  # robots idle at the depot: identical rows
        k = m // 2
        pos[:k], free[:k], rng_left[:k] = [10.0, 14.0], 5.0, 140.0
    depot = [10.0, 14.0] if depots == 1 else rng.uniform(0, 30, (m, 2))
    robots = Robots(
        pos, free, rng_left, rng.integers(0, 4, m), 2 / 3, depot, ids=rng.permutation(m) * 3 + 7
    )
    tasks = Tasks(rng.uniform(0, 30, (n, 2)), rng.uniform(10, 300, n), ids=rng.permutation(n) * 2)
    return robots, tasks


def _step(rng, robots, tasks):
    """The next state: a few robots move, some tasks go, sometimes some arrive."""
    pos, free, left = robots.position.copy(), robots.free_time.copy(), robots.range_left.copy()
    pay = robots.payload.copy()
    for r in rng.choice(len(robots), rng.integers(0, min(3, len(robots) + 1)), replace=False):
        # any one input of the row may change alone (an idle robot's clock, a refill)
        what = rng.integers(0, 4)
        if what == 0:
            pos[r] = rng.uniform(0, 30, 2)
        elif what == 1:
            free[r] += rng.uniform(0, 20)
        elif what == 2:
            left[r] = rng.uniform(0, 140)
        else:
            pay[r] = rng.integers(0, 4)
    robots = Robots(pos, free, left, pay, robots.speed, robots.depot, ids=robots.ids)
    keep = rng.random(len(tasks)) > rng.choice([0.0, 0.02, 0.6])
    tasks = tasks.subset(keep)
    if rng.random() < 0.2:  # a release: new ids, new positions
        k = int(rng.integers(1, 20))
        new_ids = np.max(tasks.ids, initial=0) + 1 + np.arange(k)
        tasks = Tasks(
            np.vstack([tasks.position, rng.uniform(0, 30, (k, 2))]),
            np.concatenate([tasks.deadline, rng.uniform(10, 300, k)]),
            np.concatenate([tasks.ids, new_ids]),
        )
    if rng.random() < 0.2 and len(tasks):  # a task edited (same id): moved or re-timed
        position, deadline = tasks.position.copy(), tasks.deadline.copy()
        if rng.random() < 0.5:
            position[0] += 0.5
        else:
            deadline[0] = 1.0  # no robot is in time any more
        tasks = Tasks(position, deadline, tasks.ids)
    return robots, tasks


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(1, 40),
    n=st.integers(1, 300),
    depots=st.sampled_from([1, 2]),
    ties=st.booleans(),
)
def test_cached_weights_are_the_fresh_weights_bit_for_bit(seed, m, n, depots, ties):
    rng = np.random.default_rng(seed)
    robots, tasks = _state(rng, m, n, depots=depots, ties=ties)
    cache = WeightCache()
    params = [IncentiveParams(), IncentiveParams(epsilon=2.0, alpha=200.0, service_time=1.0)]
    for i in range(8):
        p = params[i % 5 == 4]
        rows, cols, want = _fresh(robots, tasks, p)
        got = cache.weights(robots, rows, tasks, cols, p)
        assert got is not None and np.array_equal(got, want)
        robots, tasks = _step(rng, robots, tasks)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), m=st.integers(1, 30), n=st.integers(1, 200), ties=st.booleans()
)
def test_decision_with_the_cache_is_the_decision_without(seed, m, n, ties):
    rng = np.random.default_rng(seed)
    robots, tasks = _state(rng, m, n, ties=ties)
    for _ in range(6):
        for rid in robots.ids[:5]:
            warm = _decide_cached(int(rid), robots, tasks)
            thread_cache().clear()
            assert _decide_cached(int(rid), robots, tasks) == warm
            # and the path of small arrays, which computes every weight afresh
            assert decide(int(rid), robots, tasks) == warm
        robots, tasks = _step(rng, robots, tasks)


def _decide_cached(rid, robots, tasks):
    """decide with the cache used whatever the size (hypothesis and pytest's
    monkeypatch fixture do not mix)."""
    saved, decision.CACHE_FROM = decision.CACHE_FROM, 0
    try:
        return decide(rid, robots, tasks)
    finally:
        decision.CACHE_FROM = saved


def test_only_the_rows_of_robots_that_moved_are_computed():
    rng = np.random.default_rng(5)
    robots, tasks = _state(rng, 50, 400)
    robots = Robots(
        robots.position,
        robots.free_time,
        robots.range_left,
        3,
        robots.speed,
        robots.depot,
        ids=robots.ids,
    )
    cache, p = WeightCache(), IncentiveParams()
    rows, cols, _ = _fresh(robots, tasks, p)
    cache.weights(robots, rows, tasks, cols, p)
    assert cache.computed_rows == rows.size
    pos = robots.position.copy()
    pos[7] += 1.0  # one robot took a task: its row alone is stale
    moved = Robots(
        pos, robots.free_time, robots.range_left, 3, robots.speed, robots.depot, ids=robots.ids
    )
    fewer = tasks.subset(np.arange(len(tasks)) != 3)  # and that task left the open set
    rows, cols, want = _fresh(moved, fewer, p)
    got = cache.weights(moved, rows, fewer, cols, p)
    assert np.array_equal(got, want)
    assert cache.computed_rows == rows.size + (1 if 7 in rows else 0)


def test_too_large_arrays_are_not_cached(monkeypatch):
    monkeypatch.setattr(wc, "MAX_ENTRIES", 10)
    rng = np.random.default_rng(1)
    robots, tasks = _state(rng, 5, 20)
    p = IncentiveParams()
    rows, cols, _ = _fresh(robots, tasks, p)
    assert WeightCache().weights(robots, rows, tasks, cols, p) is None
    d = _decide_cached(int(robots.ids[0]), robots, tasks)  # the uncached path decides alike
    monkeypatch.undo()
    thread_cache().clear()
    assert _decide_cached(int(robots.ids[0]), robots, tasks) == d


@pytest.mark.parametrize("n, run, m, latency", [(100, 1, 10, 0.0), (150, 2, 15, 1.0)])
def test_simulation_with_the_cache_is_the_simulation_without(monkeypatch, n, run, m, latency):
    from mission.datasets import flood_set, load_mat
    from mission.simulator import simulate

    path = flood_set(n, run)
    if not path.exists():
        pytest.skip(f"data set not found: {path}")
    sc = load_mat(path)
    monkeypatch.setattr(decision, "CACHE_FROM", 0)
    warm = simulate(sc, "dec", robots=m, latency=latency)
    monkeypatch.setattr(wc, "MAX_ENTRIES", 0)
    cold = simulate(sc, "dec", robots=m, latency=latency)
    assert warm.tasks_done == cold.tasks_done
    assert np.array_equal(warm.done_by, cold.done_by)
    assert [[(s.task, s.arrive_min) for s in r] for r in warm.routes] == [
        [(s.task, s.arrive_min) for s in r] for r in cold.routes
    ]


def test_a_new_swarm_replaces_the_robots_known():
    cache, p = WeightCache(), IncentiveParams()
    for swarm in range(4):  # four swarms of ten, disjoint ids, on the same tasks
        robots, tasks = _state(np.random.default_rng(swarm), 10, 50)
        robots = Robots(
            robots.position,
            robots.free_time,
            robots.range_left,
            2,
            robots.speed,
            robots.depot,
            ids=np.arange(10) + 100 * swarm,
        )
        rows, cols, want = _fresh(robots, tasks, p)
        assert np.array_equal(cache.weights(robots, rows, tasks, cols, p), want)
        assert cache.rid.size <= 20


@pytest.mark.parametrize("name", ["dec", "dec-plus"])
def test_a_method_told_not_to_reuse_rows_decides_alike_and_keeps_no_cache(name):
    # a live agent's setting (uav_bridge.agent): one thread per vehicle, no rows kept
    from allocator import decision_plus
    from mission.methods import make_method

    rng = np.random.default_rng(3)
    robots, tasks = _state(rng, 40, 400)  # above CACHE_FROM: the cache would be used
    assert len(robots) * len(tasks) >= decision.CACHE_FROM
    caches = {"dec": thread_cache, "dec-plus": lambda: decision_plus._local.cache}[name]

    def run(reuse):
        method = make_method(name)
        method.reuse = reuse
        out = {}

        def body():
            out["choices"] = [
                method.decide(int(rid), robots, tasks, IncentiveParams()) for rid in robots.ids
            ]
            out["rows"] = caches().computed_rows

        th = threading.Thread(target=body)  # a fresh thread: a fresh cache
        th.start()
        th.join()
        return out

    kept, fresh = run(True), run(False)
    assert kept["rows"] > 0
    assert fresh["rows"] == 0
    assert fresh["choices"] == kept["choices"]
    assert any(c is not None for c in kept["choices"])
