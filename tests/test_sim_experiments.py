"""The paper's experiments on tiny settings: CSV rows, PNG plots, progress on stderr."""

from __future__ import annotations

import csv

import pytest

from mission.experiments import COLUMNS, compare, latency, scalability
from uav_bridge.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_scalability_and_dynamic_on_a_generated_set(tmp_path):
    files = scalability(tmp_path, generated=True, robots=[1, 3])
    rows = _rows(tmp_path / "scalability.csv")
    assert [p.name for p in files] == ["scalability.csv", "scalability.png"]
    assert tuple(rows[0]) == COLUMNS
    # the paper's methods, and dec-plus beside them
    assert [(r["method"], r["robots"]) for r in rows] == [
        ("dec", "1"),
        ("dec-plus", "1"),
        ("rnd", "1"),
        ("dec", "3"),
        ("dec-plus", "3"),
        ("rnd", "3"),
    ]
    assert (tmp_path / "scalability.png").read_bytes()[:8] == PNG
    scalability(tmp_path, generated=True, robots=[2], methods=["dec"], release=True)
    (row,) = _rows(tmp_path / "dynamic.csv")
    assert int(row["tasks_released"]) < int(row["tasks"]) == 1000


def test_latency_and_compare(tmp_path):
    latency(tmp_path, generated=True, robots=[4], latencies=[0.0, 2.0])
    rows = _rows(tmp_path / "latency.csv")
    assert [(r["method"], float(r["latency_min"])) for r in rows] == [
        ("dec", 0.0),
        ("dec", 2.0),
        ("dec-plus", 0.0),
        ("dec-plus", 2.0),
    ]
    assert int(rows[0]["conflicts"]) == int(rows[2]["conflicts"]) == 0
    compare(tmp_path, generated=True, sizes={10: 2, 20: 3}, runs=2, seeds=2)
    rows = _rows(tmp_path / "compare.csv")
    # 2 sizes x 2 runs x (dec, dec-plus once each + rnd twice), and ilp on the 10-task sets only
    assert len(rows) == 18
    assert sum(r["method"] == "dec-plus" for r in rows) == 4
    assert {r["tasks"] for r in rows if r["method"] == "ilp"} == {"10"}
    assert {r["robots"] for r in rows if r["tasks"] == "20"} == {"3"}
    assert (tmp_path / "compare.png").read_bytes()[:8] == PNG


def test_experiment_command_shows_progress_and_lists_files(tmp_path, capsys):
    argv = ["experiment", "latency", "--generate", "--robots", "2", "--out", str(tmp_path)]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert out.split() == [str(tmp_path / "latency.csv"), str(tmp_path / "latency.png")]
    assert "experiment latency [" in err and "100%" in err
    with (tmp_path / "latency.csv").open() as fh:
        assert {r["method"] for r in csv.DictReader(fh)} == {"dec", "dec-plus"}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--methods", "dec,zzz"], "unknown method 'zzz'"),
        (["--dataset", "/nonexistent/f.mat"], "no such data set file"),
    ],
)
def test_experiment_bad_options(tmp_path, capsys, extra, message):
    assert main(["experiment", "scalability", "--robots", "1", "--out", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err
