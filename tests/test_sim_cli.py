"""``mrta simulate`` end to end, in-process through uav_bridge.cli.main."""

from __future__ import annotations

import json

import pytest

from mission.datasets import flood_set
from uav_bridge.cli import main

KEYS = {
    "tasks_total",
    "tasks_released",
    "tasks_done",
    "completion_rate",
    "total_distance_km",
    "decisions",
    "decision_time_ms_median",
    "compute_time_s_per_robot",
    "compute_time_s_total",
    "conflicts",
    "wall_time_s",
    "routes",
    "method",
    "robots",
    "seed",
}


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_generated_json_has_every_metric_and_routes(capsys):
    out = _json(capsys, ["simulate", "--generate", "80", "--robots", "6", "--seed", "3", "--json"])
    assert KEYS <= set(out)
    # dec-plus is the default (issue 12); dec, the paper's, is --method dec
    assert out["method"] == "dec-plus" and out["robots"] == 6 and out["seed"] == 3
    assert out["tasks_total"] == 80 and len(out["routes"]) == 6
    done = sum(s["delivered"] for route in out["routes"] for s in route)
    assert done == out["tasks_done"] and out["conflicts"] == 0


def test_same_seed_same_scenario_and_result(capsys):
    argv = [
        "simulate",
        "--generate",
        "60",
        "--robots",
        "4",
        "--seed",
        "9",
        "--method",
        "rnd",
        "--json",
    ]
    a, b = _json(capsys, argv), _json(capsys, argv)
    assert a["routes"] == b["routes"]


def test_readable_summary(capsys):
    assert main(["simulate", "--generate", "50", "--robots", "3", "--seed", "1"]) == 0
    text = capsys.readouterr().out
    assert "tasks done" in text and "distance flown" in text and "robot   2" in text


@pytest.mark.skipif(not flood_set(50, 1).exists(), reason="paper data sets absent")
def test_dataset_latency_time_step_dynamic(capsys):
    out = _json(
        capsys,
        [
            "simulate",
            "--dataset",
            str(flood_set(50, 1)),
            "--robots",
            "5",
            "--latency",
            "1",
            "--time-step",
            "1",
            "--json",
            "--no-routes",
        ],
    )
    assert out["tasks_total"] == 50 and out["latency_min"] == 1 and out["time_step_min"] == 1
    assert "routes" not in out
    out = _json(
        capsys,
        [
            "simulate",
            "--dataset",
            "n100_run_2",
            "--robots",
            "5",
            "--dynamic",
            "--initial-tasks",
            "50",
            "--json",
            "--no-routes",
        ],
    )
    assert out["tasks_released"] == 100 and "dynamic" in out["scenario"]


def test_geojson_tasks(tmp_path, capsys):
    feats = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [-155.08 + 0.01 * k, 19.72]},
            "properties": {"deadline_min": 120, "id": k},
        }
        for k in range(5)
    ]
    path = tmp_path / "t.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    out = _json(
        capsys,
        [
            "simulate",
            "--tasks",
            str(path),
            "--depot",
            "19.7241,-155.0868",
            "--robots",
            "2",
            "--json",
        ],
    )
    assert out["tasks_done"] == 5


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--dataset", "/nonexistent/x.mat"], "no such data set file"),
        (["--tasks", "{bad}"], "line 2, field lat"),
        (["--tasks", "/nonexistent/t.csv", "--depot", "1,2"], "no such task file"),
        (["--generate", "10", "--depot", "1,2"], "--depot goes with --tasks"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    if "{bad}" in argv:
        bad = tmp_path / "bad.csv"
        bad.write_text("id,lat,lon,deadline_min\n1,abc,-155,60\n")
        argv = [str(bad) if a == "{bad}" else a for a in argv] + ["--depot", "19.7,-155.0"]
    assert main(["simulate", *argv, "--robots", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mrta simulate: error:") and message in err
    assert len(err.splitlines()) == 1


def test_allocate_still_works(capsys):
    out = _json(capsys, ["allocate", "--robots", "3", "--tasks", "10", "--json"])
    assert out["robots"] == 3 and len(out["assignments"]) == 3
    assert [a["robot"] for a in out["assignments"]] == [1, 2, 3]  # as vehicles: from 1


def test_robots_are_numbered_from_1_as_vehicles_are(capsys):
    argv = ["simulate", "--generate", "30", "--robots", "3", "--seed", "2"]
    out = _json(capsys, [*argv, "--json", "--no-routes"])
    assert out["robot_ids"] == [1, 2, 3]
    assert main(argv) == 0
    rows = [x.split() for x in capsys.readouterr().out.splitlines() if x.startswith("    robot")]
    assert [r[1] for r in rows] == ["1", "2", "3"]


def test_method_options_reach_the_constructor(capsys):
    assert main(["simulate", "--generate", "10", "--robots", "2", "--method-option", "x=1"]) == 2
    err = capsys.readouterr().err
    assert "method 'dec-plus': bad option" in err and "unexpected keyword argument 'x'" in err
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--generate", "10", "--robots", "2", "--method-option", "=1"])
    assert exc.value.code == 2
    assert "is not KEY=VALUE" in capsys.readouterr().err


def test_generate_on_the_command_line_is_the_library_scenario(capsys):
    from mission.generator import generate

    out = _json(capsys, ["simulate", "--generate", "40", "--robots", "3", "--seed", "11", "--json"])
    sc = generate(40, 11)
    for route in out["routes"]:
        for s in route:
            if s["task"] is not None:
                assert [s["x_km"], s["y_km"]] == pytest.approx(list(sc.tasks.position[s["task"]]))
