"""Generator shapes the flood sets lack: villages, a depot on the edge, urgent victims."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mission.domain import AREA_KM, HORIZON_MIN
from mission.shapes import SHAPES, generate_shape
from uav_bridge.cli import main


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_seeded_inside_the_area_whole_minute_deadlines(shape):
    a, b, c = (generate_shape(shape, 150, s) for s in (3, 3, 4))
    np.testing.assert_array_equal(a.tasks.position, b.tasks.position)
    np.testing.assert_array_equal(a.tasks.deadline, b.tasks.deadline)
    assert not np.array_equal(a.tasks.position, c.tasks.position)
    assert len(a.tasks) == 150
    x, y = a.tasks.position.T
    assert (x >= 0).all() and (x <= AREA_KM[0]).all() and (y >= 0).all() and (y <= AREA_KM[1]).all()
    d = a.tasks.deadline
    assert d.min() >= 1 and d.max() <= HORIZON_MIN and (d == np.floor(d)).all()


def test_villages_are_clusters_sharing_one_deadline():
    sc = generate_shape("villages", 400, 1)
    deadlines, members = np.unique(sc.tasks.deadline, return_counts=True)
    # ten villages of 40 on average: few distinct deadlines, each shared by many victims
    assert 3 <= deadlines.size <= 10 and members.min() >= 2
    for d in deadlines:
        pts = sc.tasks.position[sc.tasks.deadline == d]
        if d < HORIZON_MIN:  # one village: a couple of km across at most
            assert np.ptp(pts, axis=0).max() < 8.0


@pytest.mark.parametrize("seed", range(4))
def test_edge_depot_is_on_the_perimeter(seed):
    ((x, y),) = generate_shape("edge", 50, seed).depot
    w, h = AREA_KM
    assert min(abs(x), abs(x - w), abs(y), abs(y - h)) == 0.0
    assert 0 <= x <= w and 0 <= y <= h


def test_urgent_share_is_just_reachable_from_the_depot():
    sc = generate_shape("urgent", 1000, 2)
    d = sc.tasks.deadline
    urgent = d < 2 * HORIZON_MIN / 3
    assert 0.15 < urgent.mean() < 0.25
    flight = np.hypot(*(sc.tasks.position - sc.depot[0]).T) / sc.fleet.speed
    assert (d[urgent] >= flight[urgent] + 5).all() and (d[urgent] <= flight[urgent] + 31).all()


def test_unknown_shape_and_bad_size():
    with pytest.raises(ValueError, match="unknown shape 'hills'"):
        generate_shape("hills", 10)
    with pytest.raises(ValueError, match="n is 0"):
        generate_shape("villages", 0)


def test_shape_on_the_command_line_is_the_library_scenario(capsys):
    argv = ["simulate", "--generate", "60", "--shape", "villages", "--robots", "3", "--seed", "2"]
    assert main([*argv, "--json", "--no-routes"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == generate_shape("villages", 60, 2).name


def test_shape_without_generate_is_a_one_line_error(capsys):
    assert main(["simulate", "--dataset", "n10", "--shape", "edge", "--robots", "2"]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "--shape goes with --generate" in err
