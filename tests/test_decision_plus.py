"""dec-plus: its weights against a loop oracle, its choice against a brute-force matching,
legality and determinism along whole missions, and dec-plus >= dec on tuned cases."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import allocator.decision_plus as dp
from allocator import IncentiveParams, Reason, Robots, Tasks, feasible_row
from allocator.decision_plus import PlusParams, decide_plus, plus_weights
from mission.shapes import generate_shape
from mission.simulator import simulate
from uav_bridge.cli import main

P = IncentiveParams(alpha=300.0)


def _state(draw_seed: int, m: int, n: int) -> tuple[Robots, Tasks]:
    rng = np.random.default_rng(draw_seed)
    robots = Robots(
        rng.uniform(0, 20, size=(m, 2)),
        rng.uniform(0, 60, size=m),
        rng.uniform(10, 140, size=m),
        rng.integers(0, 6, size=m),
        2 / 3,
        [10.0, 10.0],
        ids=rng.permutation(100)[:m],
    )
    tasks = Tasks(
        rng.uniform(0, 20, size=(n, 2)), rng.uniform(20, 300, size=n), rng.permutation(500)[:n]
    )
    return robots, tasks


def _oracle_weight(robots: Robots, r: int, tasks: Tasks, i: int, alpha: float) -> float:
    """dec-plus's weight, one pair at a time in plain Python (the docstring's formula)."""
    if robots.payload[r] <= 0 or robots.range_left[r] <= 0:
        return 0.0
    (x, y), (dx, dy) = robots.position[r], robots.depot[r]
    tx, ty = tasks.position[i]
    d, d0 = float(np.hypot(tx - x, ty - y)), float(np.hypot(tx - dx, ty - dy))
    t = robots.free_time[r] + d / robots.speed[r]
    if t > tasks.deadline[i] or robots.range_left[r] - d - d0 < 0:
        return 0.0
    return float(np.exp(-t / alpha) * (robots.range_left[r] - d - d0 / robots.payload[r]))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 12))
def test_weights_match_the_loop_oracle(seed, m, n):
    robots, tasks = _state(seed, m, n)
    w = plus_weights(robots, tasks, P)
    for r, i in itertools.product(range(m), range(n)):
        assert w[r, i] == pytest.approx(_oracle_weight(robots, r, tasks, i, 120.0), abs=1e-9)


def _brute_force_match(w: np.ndarray) -> dict[int, int]:
    """Maximum weight matching of a tiny array by trying every assignment."""
    m, n = w.shape
    best, best_pairs = 0.0, {}
    for cols in itertools.permutations([*range(n), *([-1] * m)], m):
        pairs = {r: c for r, c in enumerate(cols) if c >= 0 and w[r, c] > 0}
        if len(set(pairs.values())) < len(pairs):
            continue
        total = sum(w[r, c] for r, c in pairs.items())
        if total > best + 1e-12:
            best, best_pairs = total, pairs
    return best_pairs


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3), st.integers(1, 4))
def test_choice_is_its_row_of_a_maximum_weight_matching(seed, m, n):
    robots, tasks = _state(seed, m, n)
    q = PlusParams(urgency=0.0)  # no boost: the matching of plus_weights alone
    pairs = _brute_force_match(plus_weights(robots, tasks, P, q))
    for r in range(m):
        d = decide_plus(int(robots.ids[r]), robots, tasks, P, q)
        feasible = feasible_row(robots, r, tasks, P)
        if d.task_id is None:
            assert r not in pairs or not feasible.any()
        else:
            i = int(np.flatnonzero(tasks.ids == d.task_id)[0])
            assert feasible[i] and pairs.get(r) == i


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 8), st.integers(1, 30))
def test_choice_is_feasible_and_a_function_of_the_state(seed, m, n):
    robots, tasks = _state(seed, m, n)
    for r in range(m):
        a = decide_plus(int(robots.ids[r]), robots, tasks, P)
        dp._local.cache.clear()
        b = decide_plus(int(robots.ids[r]), robots, tasks, P)
        assert a == b
        if a.task_id is not None:
            i = int(np.flatnonzero(tasks.ids == a.task_id)[0])
            assert feasible_row(robots, r, tasks, P)[i]
        elif robots.payload[r] <= 0:
            assert a.reason is Reason.NO_PAYLOAD


@pytest.mark.parametrize(("latency", "shape"), [(0.0, "urgent"), (3.0, "villages")])
def test_missions_are_legal_and_deterministic(latency, shape, monkeypatch):
    sc = generate_shape(shape, 120, 1)
    runs = [simulate(sc, "dec-plus", robots=6, latency=latency, seed=s) for s in (4, 4)]
    # the weight cache changes the cost of a decision, never its result
    monkeypatch.setattr(dp, "CACHE_FROM", 0)
    runs.append(simulate(sc, "dec-plus", robots=6, latency=latency, seed=4))
    a = runs[0]
    for b in runs[1:]:
        np.testing.assert_array_equal(a.done_by, b.done_by)
        np.testing.assert_array_equal(a.done_time, b.done_time)
    done = a.done_by >= 0
    assert (a.done_time[done] <= sc.tasks.deadline[done] + 1e-9).all()
    if latency == 0:
        assert a.conflicts == 0  # no task is held by two robots
    delivered = [s.task for route in a.routes for s in route if s.delivered]
    assert len(delivered) == len(set(delivered)) == done.sum()
    for route in a.routes:
        assert all(s.range_left_km >= -1e-6 for s in route)  # never out of range
        assert all(s.payload >= 0 for s in route)


@pytest.mark.parametrize(
    ("shape", "seed", "robots"), [("flood", 0, 5), ("urgent", 0, 5), ("villages", 1, 10)]
)
def test_at_least_dec_on_tuned_cases(shape, seed, robots):
    sc = generate_shape(shape, 200, seed)
    dec = simulate(sc, "dec", robots=robots).completion_rate
    plus = simulate(sc, "dec-plus", robots=robots).completion_rate
    assert plus >= dec


def test_ungated_urgency_collapses_an_overloaded_fleet():
    # why the gate exists: 3 robots cannot serve 200 victims; urgency alone costs throughput
    # (in matching mode: the sortie mode, which takes over there, is kept out)
    sc = generate_shape("flood", 200, 2)
    matching = {"sortie_load": float("inf")}
    gated = simulate(sc, dp_method(**matching), robots=3).completion_rate
    ungated = dp_method(load_knee=1e6, fallback_load=float("inf"), **matching)
    assert simulate(sc, ungated, robots=3).completion_rate < gated


def test_far_overloaded_fleet_without_sorties_takes_decs_decision():
    # 3 robots for 200 victims, sortie mode off: every decision is dec's, so is the result
    sc = generate_shape("edge", 200, 4)
    dec = simulate(sc, "dec", robots=3)
    plus = simulate(sc, dp_method(sortie_load=float("inf")), robots=3)
    np.testing.assert_array_equal(plus.done_by, dec.done_by)
    never = simulate(sc, dp_method(fallback_load=float("inf"), sortie_load=float("inf")), robots=3)
    assert not np.array_equal(never.done_by, dec.done_by)


def dp_method(**options):
    from mission.methods import make_method

    return make_method("dec-plus", **options)


def test_bad_option_is_a_one_line_error(capsys):
    argv = ["simulate", "--generate", "20", "--robots", "2", "--method", "dec-plus"]
    assert main([*argv, "--method-option", "urgency=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "PlusParams.urgency is -1" in err
    # words where numbers or a flag belong are named, not failed on inside numpy
    for option, says in (
        ("urgency=abc", "PlusParams.urgency is 'abc'; it must be a number"),
        ("top=abc", "PlusParams.top is 'abc'; it must be a number"),
        ("alpha=null", "PlusParams.alpha is None; it must be a number"),
        ("urgency=true", "PlusParams.urgency is True; it must be a number"),
        ("backward_schedule=maybe", "PlusParams.backward_schedule is 'maybe'; it must be true"),
        ("sortie_by_deadline=1", "PlusParams.sortie_by_deadline is 1; it must be true or false"),
        ("sortie_load=-1", "PlusParams.sortie_load is -1; it must be >= 0 (inf: never)"),
        ("sortie_neighbours=2.5", "PlusParams.sortie_neighbours is 2.5; it must be a whole"),
        ("sortie_deadline_weight=nope", "PlusParams.sortie_deadline_weight is 'nope'"),
    ):
        assert main([*argv, "--method-option", option]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and says in err and "Traceback" not in err, err
    assert main([*argv, "--method-option", "backward_schedule=false", "--json", "--no-routes"]) == 0
    capsys.readouterr()
    # "inf" is never, as the options' help says (JSON alone would spell it Infinity)
    assert main([*argv, "--method-option", "sortie_load=inf", "--json", "--no-routes"]) == 0
    capsys.readouterr()
    assert main([*argv, "--json", "--no-routes"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "dec-plus"


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(9, 14), st.integers(45, 90), st.integers(1, 2))
def test_pruned_matching_is_feasible_and_falls_back_to_the_exact_one(seed, m, n, top):
    robots, tasks = _state(seed, m, n)
    pruned, exact = PlusParams(top=top), PlusParams(top=0)
    for r in range(m):
        rid = int(robots.ids[r])
        a = decide_plus(rid, robots, tasks, P, pruned)
        assert a == decide_plus(rid, robots, tasks, P, pruned)
        if a.task_id is None:
            # left without a task on the pruned bigraph, the exact matching decides
            assert decide_plus(rid, robots, tasks, P, exact).task_id is None
        else:
            i = int(np.flatnonzero(tasks.ids == a.task_id)[0])
            assert feasible_row(robots, r, tasks, P)[i]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 200))
def test_spacing_is_the_nearest_neighbour_mean_of_its_sample(seed, n):
    rng = np.random.default_rng(seed)
    ids = rng.permutation(10 * n)[:n]
    pts = rng.uniform(0, 20, size=(n, 2))
    tasks = Tasks(pts, np.full(n, 300.0), ids)
    by_id = np.argsort(ids)
    probe = by_id[:: max(1, n // dp.SPACING_SAMPLE)]
    gaps = np.hypot(*(pts[probe, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    gaps[np.arange(probe.size), probe] = np.inf  # not its own neighbour
    assert dp._spacing(tasks) == pytest.approx(gaps.min(axis=1).mean(), rel=1e-12)
    # the same tasks in another order: the same figure (robots hold them in any order)
    shuffled = rng.permutation(n)
    again = Tasks(pts[shuffled], np.full(n, 300.0), ids[shuffled])
    assert dp._spacing(again) == dp._spacing(tasks)


def test_villages_weigh_less_on_the_fleet_than_scattered_victims():
    # same count of victims, same depot distances: clustered ones take less flight each
    rng = np.random.default_rng(3)
    scattered = rng.uniform(0, 20, size=(100, 2))
    centres = rng.uniform(0, 20, size=(5, 2))
    villages = np.repeat(centres, 20, axis=0) + rng.normal(0, 0.1, size=(100, 2))
    robots = Robots(np.full((3, 2), 10.0), np.zeros(3), np.full(3, 140.0), 5, 2 / 3, [10.0, 10.0])
    q = PlusParams(horizon=300.0, capacity=5.0)
    d0 = np.full(100, 8.0)
    loads = [
        dp._load(robots, Tasks(p, np.full(100, 300.0), np.arange(100)), d0, 0.0, q)
        for p in (scattered, villages)
    ]
    assert loads[1] < loads[0]
    fixed = PlusParams(horizon=300.0, capacity=5.0, km_per_kit=1.0)
    same = [
        dp._load(robots, Tasks(p, np.full(100, 300.0), np.arange(100)), d0, 0.0, fixed)
        for p in (scattered, villages)
    ]
    assert same[0] == same[1]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 400))
def test_spacing_bound_is_never_under_the_spacing(seed, n):
    # the gate is taken as open on the bound only: it must never be the smaller
    rng = np.random.default_rng(seed)
    ids = rng.permutation(10 * n)[:n]
    tasks = Tasks(rng.uniform(0, 20, size=(n, 2)), np.full(n, 300.0), ids)
    assert dp._spacing(tasks, upper=True) >= dp._spacing(tasks) - 1e-12


def test_an_open_gate_settled_on_the_bound_is_the_exact_gate_within_a_percent():
    rng = np.random.default_rng(5)
    tasks = Tasks(rng.uniform(0, 20, size=(300, 2)), np.full(300, 300.0), np.arange(300))
    q = PlusParams(horizon=300.0, capacity=5.0)
    d0 = np.hypot(tasks.x - 10, tasks.y - 10)

    def fleet(m):
        return Robots(np.full((m, 2), 10.0), np.zeros(m), np.full(m, 140.0), 5, 2 / 3, [10, 10])

    assert dp._settled_gate(fleet(60), tasks, d0, 0.0, q) == 1.0
    assert dp._gate(dp._load(fleet(60), tasks, d0, 0.0, q), q) > 0.99
    # 10 robots for the same tasks: not settled, the exact load decides
    assert dp._settled_gate(fleet(10), tasks, d0, 0.0, q) is None
