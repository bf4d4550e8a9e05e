"""Real-world task files (GeoJSON, CSV): projection into the depot frame and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pyproj import Geod

from mission.geoinput import TaskFileError, load_csv, load_geojson, load_tasks

DEPOT = (19.7241, -155.0868)


def _feature(lat, lon, **props):
    return {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [lon, lat]},
        "properties": props,
    }


def _geojson(tmp_path, features, name="tasks.geojson"):
    path = tmp_path / name
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def test_geojson_positions_are_geodesic_km_from_the_depot(tmp_path):
    pts = [(19.75, -155.10), (19.70, -155.05), (19.72, -155.2)]
    path = _geojson(
        tmp_path,
        [_feature(la, lo, deadline_min=60 + k, id=10 + k) for k, (la, lo) in enumerate(pts)]
        + [_feature(19.71, -155.09, deadline_min=300, release_min=45, id=99)],
    )
    sc = load_geojson(path, depot_latlon=DEPOT)
    assert sc.tasks.ids.tolist() == [10, 11, 12, 99]
    assert sc.tasks.release.tolist() == [0, 0, 0, 45]
    geod = Geod(ellps="WGS84")
    for k, (la, lo) in enumerate(pts):
        _, _, metres = geod.inv(DEPOT[1], DEPOT[0], lo, la)
        assert np.hypot(*sc.tasks.position[k]) == pytest.approx(metres / 1000, rel=1e-6)
    lat, lon = sc.frame.to_wgs84(*sc.tasks.position[0])
    assert (lat, lon) == pytest.approx(pts[0], abs=1e-9)


def test_depot_feature_and_csv(tmp_path):
    path = _geojson(
        tmp_path, [_feature(*DEPOT, role="depot"), _feature(19.75, -155.1, deadline_min=30)]
    )
    sc = load_tasks(path)
    assert sc.tasks.ids.tolist() == [1]
    np.testing.assert_allclose(sc.depot, [[0.0, 0.0]])
    csv = tmp_path / "t.csv"
    csv.write_text(
        "id,lat,lon,deadline_min,release_min\n1,19.75,-155.1,30,\n2,19.7,-155.0,200,20\n"
    )
    sc = load_csv(csv, depot_latlon=DEPOT)
    assert sc.tasks.ids.tolist() == [1, 2] and sc.tasks.release.tolist() == [0, 20]


CSV_HEADER = "id,lat,lon,deadline_min\n"


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("1,19.7,-155.0\n", "line 2, field deadline_min: missing"),
        ("1,19.7,-155.0,nan\n", "line 2, field deadline_min: 'nan' is not a finite number"),
        ("1,19.7,-155.0,60\n2,95.0,-155.0,60\n", "line 3, field lat: 95 is outside"),
        ("1,19.7,-190.0,60\n", "line 2, field lon: -190 is outside"),
        ("1,19.7,-155.0,-3\n", "line 2, field deadline_min: -3 is negative"),
        ("1,19.7,-155.0,60\n1,19.8,-155.0,60\n", "line 3, field id: duplicate id 1"),
        ("x,19.7,-155.0,60\n", "line 2, field id: 'x' is not a number"),
        ("1,,-155.0,60\n", "line 2, field lat: missing"),
        ("1,19.7,-155.0,60,5\n", "line 2: more fields than the header"),
    ],
)
def test_bad_csv_rows_name_file_line_and_field(tmp_path, body, message):
    path = tmp_path / "bad.csv"
    path.write_text(CSV_HEADER + body)
    with pytest.raises(ValueError, match=message) as err:
        load_csv(path, depot_latlon=DEPOT)
    assert str(path) in str(err.value)


def test_csv_without_required_columns(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("id,lat,lon\n1,2,3\n")
    with pytest.raises(ValueError, match="line 1: header lacks deadline_min"):
        load_csv(path, depot_latlon=DEPOT)


@pytest.mark.parametrize(
    ("features", "message"),
    [
        ([_feature(19.7, -155.0)], "feature 0, field deadline_min: missing"),
        ([_feature(19.7, -155.0, deadline_min=float("nan"))], "feature 0, field deadline_min"),
        (
            [_feature(19.7, -155.0, deadline_min=5), _feature(-91, -155.0, deadline_min=5)],
            "feature 1, field lat: -91 is outside",
        ),
        ([_feature(19.7, 200.0, deadline_min=5)], "feature 0, field lon: 200 is outside"),
        (
            [_feature(19.7, -155.0, deadline_min=-1)],
            "feature 0, field deadline_min: -1 is negative",
        ),
        (
            [_feature(19.7, -155.0, deadline_min=5, release_min=-2)],
            "field release_min: -2 is negative",
        ),
        (
            [
                _feature(19.7, -155.0, deadline_min=5, id=3),
                _feature(19.8, -155.0, deadline_min=5, id=3),
            ],
            "feature 1, field id: duplicate id 3",
        ),
        (
            [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": []}}],
            "feature 0, field geometry: not a Point",
        ),
        ([_feature(19.7, -155.0, deadline_min="soon")], "'soon' is not a number"),
    ],
)
def test_bad_geojson_features_name_file_feature_and_field(tmp_path, features, message):
    path = _geojson(tmp_path, features)
    with pytest.raises(ValueError, match=message) as err:
        load_geojson(path, depot_latlon=DEPOT)
    assert str(path) in str(err.value)


def test_bad_geojson_documents(tmp_path):
    path = tmp_path / "x.geojson"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_geojson(path, depot_latlon=DEPOT)
    path.write_text(json.dumps({"type": "Feature"}))
    with pytest.raises(ValueError, match="not a GeoJSON FeatureCollection"):
        load_geojson(path, depot_latlon=DEPOT)
    ok = _geojson(tmp_path, [_feature(19.7, -155.0, deadline_min=5)], "ok.geojson")
    with pytest.raises(ValueError, match="no depot"):
        load_geojson(ok)
    with pytest.raises(ValueError, match="unknown task file type"):
        (tmp_path / "t.txt").write_text("")
        load_tasks(tmp_path / "t.txt", depot_latlon=DEPOT)
    with pytest.raises(FileNotFoundError):
        load_tasks(tmp_path / "none.csv", depot_latlon=DEPOT)


@pytest.mark.parametrize(
    ("name", "data", "message"),
    [
        ("inf.csv", CSV_HEADER + "1,inf,-155.0,60\n", "line 2, field lat: 'inf' is not a finite"),
        ("big.csv", CSV_HEADER + "1,19.7,-155.0,1e400\n", "field deadline_min: '1e400' is not a"),
        ("word.csv", CSV_HEADER + "1,19.7,-155.0,soon\n", "field deadline_min: 'soon' is not a"),
        ("id.csv", CSV_HEADER + "1.5,19.7,-155.0,60\n", "field id: '1.5' is not a whole number"),
        ("id2.csv", CSV_HEADER + "1e30,19.7,-155.0,60\n", "field id: '1e30' is larger than"),
        ("nul.csv", CSV_HEADER.encode() + b"1,19.7\x00,-155,60\n", "line 2: binary data"),
        ("zip.csv", b"PK\x03\x04\x14\x00\x00\x00\x08\x00", "line 1: binary data"),
        ("latin1.csv", CSV_HEADER.encode() + b"1,19.7,-155,60 # \xe9\n", "line 2, column 18: byte"),
        ("empty.csv", b"", "line 1: header lacks id, lat, lon, deadline_min"),
        ("huge.geojson", '{"type": "FeatureCollection", "features": [' + "1" * 5000 + "]}", "JSON"),
        ("deep.geojson", "[" * 100000 + "]" * 100000, "nested too deeply|not a GeoJSON"),
        ("bin.geojson", b"\xff\xfe{\x00", "binary data"),
    ],
)
def test_bad_bytes_name_file_and_place(tmp_path, name, data, message):
    path = tmp_path / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    with pytest.raises(TaskFileError, match=message) as err:
        load_tasks(path, depot_latlon=DEPOT)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_size_limit_names_the_limit_and_how_to_raise_it(tmp_path, monkeypatch):
    path = tmp_path / "big.csv"
    path.write_text(CSV_HEADER + "1,19.7,-155.0,60\n" * 70_000)  # 1.2 MB
    monkeypatch.setenv("MRTA_MAX_INPUT_MB", "1")
    with pytest.raises(
        TaskFileError,
        match=r"1\.2 MB is more than the 1 MB allowed for a task "
        r"file; raise the limit with the environment variable MRTA_MAX_INPUT_MB",
    ):
        load_tasks(path, depot_latlon=DEPOT)
    monkeypatch.setenv("MRTA_MAX_INPUT_MB", "2")
    with pytest.raises(TaskFileError, match="line 3, field id: duplicate id 1"):
        load_tasks(path, depot_latlon=DEPOT)  # read, now, to its first real problem


def test_metres_between_matches_the_local_frame_and_a_sphere():
    # Three ways to the same distance: the depot-centred frame (exact from its
    # origin), the ellipsoid, and the haversine of the independent SITL observer.
    from mission.geodesy import LocalFrame, metres_between
    from tests.sitl_observer import metres

    frame = LocalFrame(-35.363261, 149.165230)
    lat, lon = frame.to_wgs84(3.0, 4.0)
    d = metres_between(frame.lat, frame.lon, float(lat), float(lon))
    assert abs(d - 5000.0) < 1.0
    assert abs(d - metres(frame.lat, frame.lon, float(lat), float(lon))) < 0.005 * d
    assert metres_between(10.0, 20.0, 10.0, 20.0) == 0.0
