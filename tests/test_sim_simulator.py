"""Simulator behaviour against independent oracles: greedy single robot, dynamic
release, snapshots, and centralized plans through the Method interface."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from allocator import IncentiveParams, Robots, Tasks, decide
from mission.domain import Fleet, Scenario, TaskSet
from mission.generator import generate
from mission.methods import DEPOT, METHODS, Method, Plan
from mission.scenario import dynamic_release
from mission.simulator import simulate, snapshot

from .test_sim_invariants import check_routes


def greedy_single_robot(sc: Scenario) -> list[int | None]:
    """Dec-MRTA with one robot is a greedy choice of the best Eq. (1) incentive."""
    f, p = sc.fleet, sc.params
    depot = sc.depot[0]
    pos, t, rng, pay = depot.copy(), 0.0, f.full_range, f.capacity
    left = set(range(len(sc.tasks)))
    out: list[int | None] = []
    while t < sc.horizon:
        best, best_w = None, 0.0
        for j in sorted(left):
            x = sc.tasks.position[j]
            d, home = math.dist(pos, x), math.dist(x, depot)
            finish = t + d / f.speed
            delta = rng - d - home
            if pay > 0 and finish <= min(sc.tasks.deadline[j], sc.horizon) and delta >= p.epsilon:
                w = (delta - p.epsilon) * math.exp(-finish / p.alpha)
                if w > best_w:
                    best, best_w = j, w
        if best is None:
            if np.allclose(pos, depot):
                break
            t += math.dist(pos, depot) / f.speed
            pos, rng, pay = depot.copy(), f.full_range, f.capacity
            out.append(None)
            continue
        x = sc.tasks.position[best]
        d = math.dist(pos, x)
        t, rng, pay, pos = t + d / f.speed, rng - d, pay - 1, x.copy()
        left.discard(best)
        out.append(int(sc.tasks.ids[best]))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_one_robot_follows_the_greedy_incentive_chain(seed):
    sc = generate(25, seed, fleet=Fleet(size=1, capacity=3, full_range=80.0))
    res = simulate(sc, "dec")
    route = [s.task for s in res.routes[0]]
    expect = greedy_single_robot(sc)
    if expect and expect[-1] is not None:
        expect.append(None)  # the final flight home
    assert route == expect
    check_routes(sc, res, latency=0.0)


def test_first_decision_matches_the_allocator_on_the_same_state():
    sc = generate(60, 4, fleet=Fleet(size=5))
    res = simulate(sc, "dec")
    f = sc.fleet
    robots = Robots(
        np.repeat(sc.depot, 5, axis=0),
        np.zeros(5),
        np.full(5, f.full_range),
        np.full(5, f.capacity),
        f.speed,
        sc.depot[0],
    )
    tasks = Tasks(sc.tasks.position, sc.tasks.deadline, sc.tasks.ids)
    # At t=0 robot 0 decides first, on the untouched state.
    assert res.routes[0][0].task == decide(0, robots, tasks, sc.params).task_id


def test_dynamic_release_schedule_is_complete_and_in_deadline_order():
    sc = generate(100, 1)
    dyn = dynamic_release(sc, initial=40, batch=13, every=13.0)
    rel, dl = dyn.tasks.release, dyn.tasks.deadline
    assert (rel == 0).sum() == 40
    assert dl[rel == 0].max() <= dl[rel > 0].min()
    later = np.sort(rel[rel > 0])
    counts = np.unique(later, return_counts=True)
    np.testing.assert_array_equal(counts[0], 13.0 * np.arange(1, 6))
    np.testing.assert_array_equal(counts[1], [13, 13, 13, 13, 8])
    groups = np.unique(rel)
    for a, b in itertools.pairwise(groups):
        assert dl[rel == a].max() <= dl[rel == b].min()


def test_dynamic_run_counts_unreleased_tasks_and_never_uses_them_early():
    sc = dynamic_release(generate(400, 2), initial=100, batch=13, every=13.0)
    res = simulate(sc, "dec", robots=10)
    assert res.tasks_total == 400
    assert res.tasks_released == 100 + 13 * 23  # batches at 13..299 min
    check_routes(sc, res, latency=0.0)
    lat = simulate(sc, "dec", robots=10, latency=2.0)
    check_routes(sc, lat, latency=2.0)


def test_snapshot_is_mid_mission_state():
    sc = generate(300, 6, fleet=Fleet(size=12))
    robots, tasks = snapshot(sc, at_min=90.0)
    full = simulate(sc, "dec")
    assert len(robots) == 12 and (robots.free_time >= 90).all()
    assert (tasks.deadline >= 90).all()
    assert (robots.payload >= 0).all() and (robots.range_left >= 0).all()
    # open tasks at 90 were neither done nor taken before 90 in the full run
    done_time = full.done_time[tasks.ids]
    assert not (done_time <= 90).any()
    assert 0 < len(tasks) < 300
    # each robot's next-free state is where, when and with what range its last leg
    # begun by 90 leaves it in the full run (the depot refills the range)
    f = sc.fleet
    for r, route in enumerate(full.routes):
        legs = [s for s in route if s.depart_min <= 90.0]
        pos, free, rng = sc.depot[0], 90.0, f.full_range
        if legs:
            s, home = legs[-1], legs[-1].task is None
            pos = (s.x_km, s.y_km)
            free = max(s.arrive_min + (f.turnaround if home else 0.0), 90.0)
            rng = f.full_range if home else s.range_left_km
        np.testing.assert_allclose(robots.position[r], pos, err_msg=f"robot {r}")
        assert math.isclose(robots.free_time[r], free), r
        assert math.isclose(robots.range_left[r], rng), r
    d = decide(3, robots, tasks, sc.params)
    assert d.robot_id == 3 and (d.task_id is None or d.task_id in tasks.ids)
    with pytest.raises(ValueError, match="at_min"):
        snapshot(sc, at_min=400.0)


class GreedyPlanner(Method):
    """A test centralized method: robot by robot, nearest feasible task first."""

    name = "greedy-plan"
    centralized = True

    def __init__(self, break_deadline: bool = False) -> None:
        self.break_deadline = break_deadline

    def plan(self, scenario: Scenario) -> Plan:
        f, t = scenario.fleet, scenario.tasks
        depot = scenario.depot[0]
        left = set(range(len(t)))
        routes = []
        for _ in range(f.size):
            pos, clock, rng, pay, route = depot, 0.0, f.full_range, f.capacity, []
            while True:
                options = [
                    j
                    for j in left
                    if clock + math.dist(pos, t.position[j]) / f.speed <= t.deadline[j]
                    and rng - math.dist(pos, t.position[j]) - math.dist(t.position[j], depot) >= 0
                ]
                if self.break_deadline:
                    options = sorted(left, key=lambda j: t.deadline[j])[:1]
                if not options or pay == 0:
                    break
                j = min(options, key=lambda j: (math.dist(pos, t.position[j]), j))
                d = math.dist(pos, t.position[j])
                clock, rng, pay, pos = clock + d / f.speed, rng - d, pay - 1, t.position[j]
                route.append(int(t.ids[j]))
                left.discard(j)
                if self.break_deadline:
                    break
            route.append(DEPOT)
            routes.append(route)
        return Plan(routes, {"status": "heuristic"})


def test_centralized_plan_is_flown_and_checked():
    sc = generate(40, 9, fleet=Fleet(size=3))
    res = simulate(sc, GreedyPlanner())
    check_routes(sc, res, latency=0.0)
    planned = GreedyPlanner().plan(sc)
    flown = [[s.task for s in route if s.task is not None] for route in res.routes]
    assert flown == [[x for x in r if x != DEPOT] for r in planned.routes]
    assert res.decisions == 1 and res.plan_info == {"status": "heuristic"}
    assert res.tasks_done == sum(len(r) for r in flown)


def test_a_plan_that_breaks_a_deadline_is_an_error():
    sc = Scenario(TaskSet([[29.0, 0.0]], [5.0]), fleet=Fleet(size=1))
    with pytest.raises(RuntimeError, match="after its deadline"):
        simulate(sc, GreedyPlanner(break_deadline=True))


def test_a_method_choosing_an_infeasible_task_is_an_error():
    class Cheat(Method):
        name = "cheat"

        def decide(self, robot_id, robots, tasks, params):
            return int(tasks.ids[np.argmin(tasks.deadline)])

    sc = Scenario(TaskSet([[29.0, 0.0], [10.5, 14.0]], [5.0, 300.0]), fleet=Fleet(size=1))
    with pytest.raises(RuntimeError, match="not open and feasible"):
        simulate(sc, Cheat())


def test_methods_registry_and_bad_options():
    assert {"dec", "rnd"} <= set(METHODS)
    sc = generate(10, 0)
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        simulate(sc, "nope")
    for kwargs in ({"robots": 0}, {"latency": -1.0}, {"time_step": 0.0}, {"lead_time": -2.0}):
        (name,) = kwargs
        with pytest.raises(ValueError, match=f"^{name} is "):
            simulate(sc, "dec", **kwargs)


def test_turnaround_and_epsilon_are_respected():
    sc = generate(150, 3, fleet=Fleet(size=4, turnaround=10.0))
    sc = Scenario(sc.tasks, sc.depot, sc.fleet, sc.horizon, IncentiveParams(epsilon=5.0))
    res = simulate(sc, "dec")
    check_routes(sc, res, latency=0.0)
    for route in res.routes:
        for s in route:
            if s.task is not None:
                home = math.dist((s.x_km, s.y_km), sc.depot[0])
                assert s.range_left_km - home >= 5.0 - 1e-9


def test_latency_hides_a_fresh_claim_and_the_second_arrival_is_a_conflict():
    # Two robots at the depot, one task. RND-Feas has no tie-break to agree on:
    # with latency, robot 1 does not yet see robot 0's claim and goes too.
    sc = Scenario(TaskSet([[16.0, 14.0]], [300.0]), fleet=Fleet(size=2))
    res = simulate(sc, "rnd", latency=5.0)
    assert res.tasks_done == 1 and res.conflicts == 1
    first, second = res.routes
    assert first[0].delivered and not first[0].conflict
    assert second[0].conflict and not second[0].delivered
    assert second[0].payload == sc.fleet.capacity  # the kit stayed on board
    assert [s.task for s in second] == [0, None]
    check_routes(sc, res, latency=5.0)
    fresh = simulate(sc, "rnd", latency=0.0)
    assert fresh.conflicts == 0 and fresh.routes[1] == []


def test_release_is_seen_after_the_latency():
    sc = Scenario(TaskSet([[12.0, 14.0]], [300.0], release=[50.0]), fleet=Fleet(size=1))
    assert simulate(sc, "dec").routes[0][0].depart_min == 50.0
    assert simulate(sc, "dec", latency=4.0).routes[0][0].depart_min == 54.0
    assert simulate(sc, "dec", latency=4.0, time_step=5.0).routes[0][0].depart_min == 55.0
