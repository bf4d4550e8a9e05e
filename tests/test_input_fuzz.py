"""Fuzzing the file loaders: task files (CSV, GeoJSON) and mission files (.plan, WPL).

Whatever the bytes, a loader returns or raises its documented error (a
ValueError subclass with a one-line message naming the file); valid files
round-trip. Examples are few so that the module takes seconds.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.geoinput import TaskFileError, load_tasks
from uav_bridge.mission_check import check_item
from uav_bridge.mission_items import MissionItem
from uav_bridge.planfiles import PlanFileError, read_mission_file, write_mission_file

DEPOT = (47.3977, 8.5456)
FUZZ = settings(
    max_examples=100,
    deadline=None,
    derandomize=True,  # the same examples on every run: CI is deterministic
    suppress_health_check=[HealthCheck.too_slow],
)


def _load(loader, error, name: str, data: bytes | str):
    """Write `data` to a file called `name` and load it: the result, or the error checked."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        if isinstance(data, str):
            path.write_text(data, encoding="utf-8", errors="surrogatepass")
        else:
            path.write_bytes(data)
        try:
            return loader(path)
        except error as exc:
            message = str(exc)
            assert message and "\n" not in message and message.startswith(str(path)), message
            return None


# Field values a user or a program may put in a file.
_cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**20), 10**20).map(str),
    st.sampled_from(["", "nan", "NaN", "inf", "-Infinity", "1e300", "abc", " 12 ", '"5"', "0x10"]),
    st.text(max_size=6),
)
_header = st.lists(
    st.sampled_from(["id", "lat", "lon", "deadline_min", "release_min", "extra", ""]),
    min_size=0,
    max_size=6,
)


def _tasks(path):
    return load_tasks(path, depot_latlon=DEPOT)


@FUZZ
@given(header=_header, rows=st.lists(st.lists(_cell, max_size=7), max_size=6))
def test_csv_of_random_cells(header, rows):
    text = "\n".join([",".join(header), *(",".join(r) for r in rows)])
    sc = _load(_tasks, TaskFileError, "t.csv", text)
    if sc is not None:
        assert np.isfinite(sc.tasks.position).all() and (sc.tasks.deadline >= 0).all()


@FUZZ
@given(data=st.binary(max_size=200) | st.text(max_size=200))
def test_random_bytes_as_task_files(data):
    for name in ("t.csv", "t.geojson"):
        _load(_tasks, TaskFileError, name, data)


_json = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4)
    ),
    max_leaves=12,
)
_number = st.one_of(st.floats(), st.integers(-(10**400), 10**400), st.none(), st.text(max_size=3))


@st.composite
def _feature(draw):
    props = draw(
        st.dictionaries(
            st.sampled_from(["deadline_min", "release_min", "id", "role"]),
            _number | st.just("depot"),
            max_size=4,
        )
    )
    coords = draw(st.lists(_number, max_size=3) | _json)
    geometry = draw(st.just({"type": "Point", "coordinates": coords}) | _json)
    return draw(st.just({"type": "Feature", "geometry": geometry, "properties": props}) | _json)


@FUZZ
@given(features=st.lists(_feature(), max_size=5) | _json)
def test_geojson_of_random_features(features):
    doc = {"type": "FeatureCollection", "features": features}
    _load(_tasks, TaskFileError, "t.geojson", json.dumps(doc))


_valid_task = st.tuples(
    st.floats(47.2, 47.6), st.floats(8.3, 8.8), st.floats(0, 1e4), st.floats(0, 1e4)
)


@FUZZ
@given(tasks=st.lists(_valid_task, min_size=1, max_size=8), geojson=st.booleans())
def test_valid_task_files_round_trip(tasks, geojson):
    if geojson:
        feats = [
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [lon, lat]},
                "properties": {"id": 10 + k, "deadline_min": d, "release_min": r},
            }
            for k, (lat, lon, d, r) in enumerate(tasks)
        ]
        name, text = "t.geojson", json.dumps({"type": "FeatureCollection", "features": feats})
    else:
        lines = [
            f"{10 + k},{lat!r},{lon!r},{d!r},{r!r}" for k, (lat, lon, d, r) in enumerate(tasks)
        ]
        name, text = "t.csv", "\n".join(["id,lat,lon,deadline_min,release_min", *lines])
    sc = _load(_tasks, TaskFileError, name, text)
    assert sc is not None
    lat, lon = sc.frame.to_wgs84(sc.tasks.position[:, 0], sc.tasks.position[:, 1])
    np.testing.assert_allclose(lat, [t[0] for t in tasks], atol=1e-9)
    np.testing.assert_allclose(lon, [t[1] for t in tasks], atol=1e-9)
    assert list(sc.tasks.ids) == [10 + k for k in range(len(tasks))]
    assert list(sc.tasks.deadline) == [t[2] for t in tasks]


# ----------------------------------------------------------------------------- missions

_param = _number | st.sampled_from([math.nan, math.inf, 1e300, -0.0])
_command = (
    st.sampled_from([16, 20, 21, 22, 178, 211, 183, 0, 65535, 70000, -1, 9999]) | st.integers()
)
_frame = st.sampled_from([0, 2, 3, 5, 6, 10, 11, 1, 99, -3]) | _json


@st.composite
def _plan_item(draw):
    item = {
        "type": draw(st.sampled_from(["SimpleItem", "ComplexItem", None, 3])),
        "command": draw(_command | _json),
        "frame": draw(_frame),
        "params": draw(st.lists(_param, min_size=7, max_size=7) | _json),
        "autoContinue": draw(_json),
    }
    for key in draw(st.lists(st.sampled_from(list(item)), max_size=2)):
        item.pop(key, None)
    return item


@FUZZ
@given(
    items=st.lists(_plan_item(), max_size=5),
    home=st.lists(_param, min_size=3, max_size=3) | _json,
)
def test_plan_of_random_items(items, home):
    doc = {"fileType": "Plan", "mission": {"items": items, "plannedHomePosition": home}}
    plan = _load(read_mission_file, PlanFileError, "m.plan", json.dumps(doc))
    for k, item in enumerate(plan.items if plan else []):
        check_item(k, item)  # what loads is fit to send


_word = st.one_of(_cell, st.sampled_from(["0", "1", "3", "16", "6", "47.4", "8.5", "20"]))


@FUZZ
@given(
    header=st.sampled_from(["QGC WPL 110", "QGC WPL 120", ""]),
    lines=st.lists(st.lists(_word, min_size=10, max_size=13), max_size=5),
)
def test_wpl_of_random_fields(header, lines):
    text = "\n".join([header, *("\t".join(f) for f in lines)])
    plan = _load(read_mission_file, PlanFileError, "m.waypoints", text)
    for k, item in enumerate(plan.items if plan else []):
        check_item(k, item)


@FUZZ
@given(data=st.binary(max_size=200) | st.text(max_size=200))
def test_random_bytes_as_mission_files(data):
    for name in ("m.plan", "m.waypoints"):
        _load(read_mission_file, PlanFileError, name, data)


_valid_item = st.builds(
    lambda frame, cmd, p, lat, lon, z, ac: MissionItem(
        0, frame, cmd, 0, ac, *p, round(lat * 1e7), round(lon * 1e7), z
    ),
    st.sampled_from([5, 6, 11]),
    st.sampled_from([16, 17, 21, 22, 82]),
    st.tuples(*[st.floats(-1e4, 1e4, width=32) | st.just(math.nan)] * 4),
    st.floats(47.3, 47.5),
    st.floats(8.4, 8.6),
    st.floats(-100, 5000, width=32),
    st.sampled_from([0, 1]),
)


@FUZZ
@given(
    raw=st.lists(_valid_item, min_size=1, max_size=6),
    suffix=st.sampled_from([".plan", ".waypoints"]),
)
def test_valid_missions_round_trip(raw, suffix):
    items = [
        MissionItem(k, *(getattr(i, f) for f in list(i.__dataclass_fields__)[1:]))
        for k, i in enumerate(raw)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"m{suffix}"
        write_mission_file(path, items, home=(*DEPOT, 400.0))
        back = read_mission_file(path).items
    assert len(back) == len(items)
    for a, b in zip(items, back, strict=True):
        assert (a.command, a.frame, a.x, a.y, a.z, a.autocontinue) == (
            b.command,
            b.frame,
            b.x,
            b.y,
            b.z,
            b.autocontinue,
        )
        assert all(
            (math.isnan(u) and math.isnan(v)) or u == v
            for u, v in zip(a.params, b.params, strict=True)
        )
