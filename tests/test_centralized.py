"""ILP and VRP flown through the simulator: measured the same way as Dec-MRTA."""

import numpy as np
import pytest

from allocator.ilp import solve_ilp
from mission.centralized import routing_instance
from mission.domain import Fleet, Scenario, TaskSet
from mission.methods import make_method
from mission.simulator import simulate
from uav_bridge.cli import main


def small_scenario(seed=0, n=6, release=None):
    rng = np.random.default_rng(seed)
    tasks = TaskSet(rng.uniform(6, 14, (n, 2)), rng.uniform(20, 120, n), release=release)
    return Scenario(tasks, depot=[10.0, 10.0], fleet=Fleet(size=2, capacity=2, full_range=40.0))


@pytest.mark.parametrize("method", ["ilp", "vrp"])
def test_plan_is_flown_and_counted_by_the_simulator(method):
    sc = small_scenario()
    # the ILP stops at its optimum (well under 2 s alone); 2 s on a loaded CI machine
    # stopped it short of it (5 tasks against 6)
    opts = {"time_limit": 30.0 if method == "ilp" else 2.0}
    res = simulate(sc, make_method(method, **opts), robots=2)
    assert res.decisions == 1
    assert res.compute_time_s_total > 0
    assert res.tasks_done == sum(stop.delivered for route in res.routes for stop in route)
    assert res.tasks_done >= 4
    # the ILP optimum serves as many tasks as the simulator counts
    if method == "ilp":
        planned = solve_ilp(routing_instance(sc.with_robots(2)), time_limit=30).tasks_planned
        assert res.tasks_done == planned


def test_ilp_serves_at_least_what_dec_serves():
    sc = small_scenario(seed=3)
    dec = simulate(sc, "dec", robots=2)
    ilp = simulate(sc, make_method("ilp", time_limit=30), robots=2)
    assert ilp.tasks_done >= dec.tasks_done


def test_only_tasks_known_at_the_start_are_planned():
    release = np.array([0.0, 0.0, 0.0, 50.0, 50.0, 50.0])
    sc = small_scenario(release=release)
    inst = routing_instance(sc)
    assert len(inst.tasks) == 3


def test_two_depots_are_refused():
    sc = small_scenario()
    sc2 = Scenario(sc.tasks, depot=[[10.0, 10.0], [0.0, 0.0]], fleet=sc.fleet)
    with pytest.raises(ValueError, match="one depot"):
        routing_instance(sc2)


def test_cli_runs_ilp_and_refuses_unknown_options(capsys):
    assert main(["simulate", "--generate", "8", "--robots", "2", "--method", "ilp", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"method": "ilp"' in out
    assert (
        main(
            [
                "simulate",
                "--generate",
                "8",
                "--robots",
                "2",
                "--method",
                "vrp",
                "--method-option",
                "bogus=1",
            ]
        )
        == 2
    )
    assert "bogus" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("method", "option", "says"),
    [
        ("vrp", "time_limit=abc", "vrp: time_limit is 'abc'; it must be a number"),
        ("vrp", "time_limit=null", "vrp: time_limit is None; it must be a number"),
        ("ilp", "time_limit=true", "ilp: time_limit is True; it must be a number"),
        ("ilp", "mip_gap=x", "ilp: mip_gap is 'x'; it must be a number"),
        ("ilp", "tours=1.5", "ilp: tours is 1.5; it must be a whole number"),
    ],
)
def test_a_planner_option_that_is_not_a_number_is_named(capsys, method, option, says):
    # float('abc') said "could not convert string to float", and a null time limit
    # ended the vrp in a traceback
    argv = ["simulate", "--generate", "8", "--robots", "2", "--method", method]
    assert main([*argv, "--method-option", option]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and says in err and "Traceback" not in err, err
