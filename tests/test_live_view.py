"""The route map of a live run (uav_bridge.live_view): every vehicle in the
legend, also at 20 and more, and a lost vehicle marked where it went silent."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import to_hex

from mission.metrics import Result
from uav_bridge.live import LiveResult
from uav_bridge.live_view import LEGEND_VEHICLES, plot_routes, route_map


def _result(n: int, silences=()) -> LiveResult:
    res = Result("dec", n, 0, "map", 2, 2, 1, 1, 0, 0.5, 10.0, 1, 0.0, 0.0, 0.0, 0, 0.0)
    tracks = {
        vid: [(t, np.cos(vid) * t, np.sin(vid) * t) for t in np.linspace(0, 10, 11)]
        for vid in range(1, n + 1)
    }
    return LiveResult(
        result=res,
        live={"silences": list(silences)},
        tracks=tracks,
        task_xy=np.array([[1.0, 1.0], [2.0, -1.0]]),
        task_status=["done", "open"],
    )


def _labels(fig) -> list[str]:
    return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


def test_twenty_vehicles_each_named_in_its_own_colour(tmp_path):
    fig = route_map(_result(20))
    labels = _labels(fig)
    assert [f"vehicle {v}" for v in range(1, 21)] == [x for x in labels if x.startswith("vehicle")]
    colours = {to_hex(line.get_color()) for line in fig.axes[0].get_lines()}
    assert len(colours) == 20
    plot_routes(_result(20), tmp_path / "m.png")
    assert (tmp_path / "m.png").read_bytes()[:4] == b"\x89PNG"


def test_more_vehicles_than_the_legend_holds_share_one_entry_and_keep_distinct_colours():
    n = LEGEND_VEHICLES + 10
    fig = route_map(_result(n))
    assert f"vehicles ({n})" in _labels(fig) and "vehicle 1" not in _labels(fig)
    assert len({to_hex(line.get_color()) for line in fig.axes[0].get_lines()}) == n


def test_a_lost_vehicle_is_marked_where_it_went_silent_and_where_it_came_back():
    spells = [
        {"vehicle": 3, "lost_min": 4.0, "back_min": 7.0},
        {"vehicle": 5, "lost_min": 6.0, "back_min": None},
    ]
    fig = route_map(_result(6, spells))
    labels = _labels(fig)
    assert "vehicle 3 lost at 4.0 min" in labels and "vehicle 3 back at 7.0 min" in labels
    assert "vehicle 5 lost at 6.0 min" in labels and not any("5 back" in x for x in labels)
    # The marks sit on the track where it was last heard and heard again.
    marks = {
        c.get_label(): c.get_offsets()[0].tolist()
        for c in fig.axes[0].collections
        if "min" in c.get_label()
    }
    assert np.allclose(marks["vehicle 3 lost at 4.0 min"], [np.cos(3) * 4, np.sin(3) * 4])
    assert np.allclose(marks["vehicle 3 back at 7.0 min"], [np.cos(3) * 7, np.sin(3) * 7])
