"""Sorties: the savings cut against a textbook Clarke-Wright over every pair, its
partition and capacity on random fields, what the deadline penalty keeps apart, and
the visiting order against a brute force over every order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator.sorties import best_orders, savings_sorties

DEPOT = np.array([0.0, 0.0])
SPEED = 2 / 3


def _field(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-10, 10, size=(n, 2)), rng.uniform(30, 300, size=n)


def _textbook_savings(pos, dl, capacity, mu):
    """Clarke & Wright (1964), parallel version, over every pair: join the ends of two
    routes, best saving first (ties by index), while the route holds `capacity`."""
    n = len(pos)
    d0 = [float(np.hypot(*p)) for p in pos]
    pairs = []
    for i, j in itertools.combinations(range(n), 2):
        s = d0[i] + d0[j] - float(np.hypot(*(pos[i] - pos[j]))) - mu * SPEED * abs(dl[i] - dl[j])
        if s > 0:
            pairs.append((-s, i, j))
    routes = [[i] for i in range(n)]
    for _, i, j in sorted(pairs):
        ri = next(r for r in routes if i in r)
        rj = next(r for r in routes if j in r)
        if ri is rj or len(ri) + len(rj) > capacity:
            continue
        if ri[-1] != i:
            if ri[0] != i:
                continue
            ri.reverse()
        if rj[0] != j:
            if rj[-1] != j:
                continue
            rj.reverse()
        ri.extend(rj)
        routes.remove(rj)
    return sorted(tuple(r) for r in routes)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 9), st.integers(1, 5), st.sampled_from([0.0, 0.03]))
def test_cut_is_the_textbook_savings_algorithm(seed, n, capacity, mu):
    pos, dl = _field(seed, n)
    cut = savings_sorties(pos, dl, DEPOT, capacity, speed=SPEED, neighbours=n, deadline_weight=mu)
    # a route is the same route flown either way
    ours = sorted(min(tuple(c.tolist()), tuple(c.tolist()[::-1])) for c in cut)
    theirs = sorted(min(r, r[::-1]) for r in _textbook_savings(pos, dl, capacity, mu))
    assert ours == theirs


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 300), st.integers(1, 8))
def test_every_task_is_in_one_sortie_of_at_most_capacity(seed, n, capacity):
    pos, dl = _field(seed, n)
    cut = savings_sorties(pos, dl, DEPOT, capacity, speed=SPEED)
    flat = np.concatenate(cut) if cut else np.empty(0, dtype=int)
    assert sorted(flat.tolist()) == list(range(n))
    assert all(1 <= c.size <= capacity for c in cut)
    again = savings_sorties(pos, dl, DEPOT, capacity, speed=SPEED)
    assert [c.tolist() for c in cut] == [c.tolist() for c in again]


def test_victims_on_opposite_sides_of_the_depot_are_not_joined():
    # joining across the depot saves next to nothing (the hop is about both trips),
    # joining neighbours saves both trips: with room for four, each side is one sortie
    east = np.array([[5.0, 0.0], [5.5, 0.3], [6.0, -0.2]])
    west = -east
    cut = savings_sorties(np.vstack([east, west]), np.full(6, 300.0), DEPOT, 4, speed=SPEED)
    assert sorted(sorted(c.tolist()) for c in cut) == [[0, 1, 2], [3, 4, 5]]


def test_the_deadline_penalty_keeps_an_urgent_victim_out_of_a_late_sortie():
    # four victims due at the end and one due within the hour, all within 300 m, 2 km out
    pos = np.array([[2.0, 0.0], [2.1, 0.1], [2.0, 0.2], [2.2, 0.0], [2.1, -0.1]])
    dl = np.array([40.0, 300.0, 300.0, 300.0, 300.0])
    joined = savings_sorties(pos, dl, DEPOT, 5, speed=SPEED, deadline_weight=0.0)
    apart = savings_sorties(pos, dl, DEPOT, 5, speed=SPEED, deadline_weight=0.03)
    assert len(joined) == 1
    assert sorted(sorted(c.tolist()) for c in apart) == [[0], [1, 2, 3, 4]]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"position": np.zeros((3, 3))}, "position has shape (3, 3)"),
        ({"deadline": np.zeros(2)}, "deadline has shape (2,); it must be (3,)"),
        ({"capacity": 0}, "capacity is 0"),
        ({"capacity": 2.5}, "capacity is 2.5"),
        ({"speed": 0.0}, "speed is 0.0"),
        ({"neighbours": 0}, "neighbours is 0"),
        ({"deadline_weight": -1.0}, "deadline_weight is -1.0"),
    ],
)
def test_bad_input_is_named(kwargs, message):
    args = {"position": np.ones((3, 2)), "deadline": np.ones(3), "capacity": 2, "speed": 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        savings_sorties(
            args.pop("position"), args.pop("deadline"), DEPOT, args.pop("capacity"), **args
        )


def best_order(members, pos, dl, start, depot, **kw):
    order, km = best_orders(np.asarray(members)[None, :], pos, dl, start, depot, **kw)
    return None if not np.isfinite(km[0]) else (order[0], float(km[0]))


def _brute_order(members, pos, dl, start, now, service):
    best = None
    for order in itertools.permutations(members):
        t, at, km, late = now, start, 0.0, False
        for i in order:
            leg = float(np.hypot(*(pos[i] - at)))
            km += leg
            t += leg / SPEED + service
            late |= t > dl[i]
            at = pos[i]
        km += float(np.hypot(*(at - DEPOT)))
        if not late and (best is None or km < best[1] - 1e-9):
            best = (list(order), km)
    return best


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.floats(0, 100), st.sampled_from([0.0, 2.0]))
def test_order_is_the_shortest_on_time_order(seed, m, now, service):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-8, 8, size=(m + 3, 2))
    dl = rng.uniform(now + 5, now + 60, size=m + 3)
    members = rng.choice(m + 3, size=m, replace=False)
    start = rng.uniform(-8, 8, size=2)
    got = best_order(members, pos, dl, start, DEPOT, now=now, speed=SPEED, service_time=service)
    want = _brute_order(members.tolist(), pos, dl, start, now, service)
    if want is None:
        assert got is None
    else:
        order, km = got
        assert sorted(order.tolist()) == sorted(members.tolist())
        assert km == pytest.approx(want[1], rel=1e-9)


def test_a_long_sortie_is_flown_the_shorter_way_round():
    # eight victims on a line 1-8 km out, the robot 3 km to the side of the near end:
    # from the far end inwards is shorter (it ends next to home) ...
    pos = np.array([[float(k), 0.0] for k in range(1, 9)])
    start = np.array([0.0, 3.0])
    order, km = best_order(np.arange(8), pos, np.full(8, 1e9), start, DEPOT, now=0, speed=1)
    assert order.tolist() == list(range(7, -1, -1))
    assert km == pytest.approx(np.hypot(8, 3) + 7 + 1)
    # ... unless the near end is due before the long way round gets there
    due = np.full(8, 1e9)
    due[0] = 10.0
    order, km = best_order(np.arange(8), pos, due, start, DEPOT, now=0, speed=1)
    assert order.tolist() == list(range(8))
    assert km == pytest.approx(np.hypot(1, 3) + 7 + 8)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 7), st.integers(1, 6))
def test_sorties_ordered_together_are_ordered_as_each_alone(seed, m, count):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-8, 8, size=(40, 2))
    dl = rng.uniform(10, 80, size=40)
    members = np.array([rng.choice(40, size=m, replace=False) for _ in range(count)])
    kw = {"now": 3.0, "speed": SPEED, "service_time": 1.0}
    order, km = best_orders(members, pos, dl, DEPOT + 1, DEPOT, **kw)
    for k in range(count):
        one, one_km = best_orders(members[k : k + 1], pos, dl, DEPOT + 1, DEPOT, **kw)
        assert km[k] == one_km[0]
        if np.isfinite(km[k]):
            assert order[k].tolist() == one[0].tolist()
