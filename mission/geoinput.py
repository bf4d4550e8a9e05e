"""Real-world task files: GeoJSON points or CSV rows in WGS84, placed in a depot-centred frame.

GeoJSON: a FeatureCollection of Point features, each with properties
``deadline_min`` (required), ``release_min`` and ``id`` (optional). A feature
with ``"role": "depot"`` may give the depot. CSV: a header
``id,lat,lon,deadline_min[,release_min]`` and one task per row.

Positions are projected with pyproj into an azimuthal-equidistant frame centred
on the depot (:class:`mission.geodesy.LocalFrame`), in km, where the allocator
works; missions go back to WGS84 through the same frame.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .domain import Fleet, Scenario, TaskSet
from .geodesy import LocalFrame, check_lat_lon
from .inputfiles import InputFileError, read_text

__all__ = ["TaskFileError", "load_csv", "load_geojson", "load_tasks"]

#: Task ids are whole numbers that a float holds exactly (JSON numbers are floats).
MAX_ID = 2**53


class TaskFileError(InputFileError):
    """A task file that cannot be used; the message names the file, line/feature and field."""


def _number(value: Any, where: str, field: str, *, minimum: float | None = None) -> float:
    if value is None or value == "":
        raise TaskFileError(f"{where}, field {field}: missing")
    if isinstance(value, bool):
        raise TaskFileError(f"{where}, field {field}: {value!r} is not a number")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond any float
        text = str(value)
        raise TaskFileError(
            f"{where}, field {field}: {text[:12]}... ({len(text)} digits) is too large"
        ) from None
    except (TypeError, ValueError):
        raise TaskFileError(f"{where}, field {field}: {value!r} is not a number") from None
    if not math.isfinite(x):
        raise TaskFileError(f"{where}, field {field}: {value!r} is not a finite number")
    if minimum is not None and x < minimum:
        raise TaskFileError(f"{where}, field {field}: {x:g} is negative")
    return x


def _task_id(value: Any, where: str) -> int:
    x = _number(value, where, "id")
    if x != int(x):
        raise TaskFileError(f"{where}, field id: {value!r} is not a whole number")
    if abs(x) > MAX_ID:
        raise TaskFileError(f"{where}, field id: {value!r} is larger than {MAX_ID}")
    return int(x)


def _lat_lon(lat: Any, lon: Any, where: str) -> tuple[float, float]:
    la, lo = _number(lat, where, "lat"), _number(lon, where, "lon")
    if not -90.0 <= la <= 90.0:
        raise TaskFileError(f"{where}, field lat: {la:g} is outside [-90, 90]")
    if not -180.0 <= lo <= 180.0:
        raise TaskFileError(f"{where}, field lon: {lo:g} is outside [-180, 180]")
    return la, lo


def _scenario(
    path: Path,
    rows: list[tuple[int, float, float, float, float, str]],
    depot_latlon: tuple[float, float] | None,
    fleet: Fleet | None,
    **scenario: Any,
) -> Scenario:
    if not rows:
        raise TaskFileError(f"{path}: no tasks")
    seen: dict[int, str] = {}
    for tid, *_, where in rows:
        if tid in seen:
            raise TaskFileError(f"{where}, field id: duplicate id {tid} (also {seen[tid]})")
        seen[tid] = where
    if depot_latlon is None:
        raise TaskFileError(f"{path}: no depot: give one (--depot LAT,LON)")
    try:
        check_lat_lon(*depot_latlon, where=f"{path}: depot")
    except ValueError as exc:
        raise TaskFileError(str(exc)) from None
    frame = LocalFrame(float(depot_latlon[0]), float(depot_latlon[1]))
    ids, lat, lon, deadline, release, places = (list(c) for c in zip(*rows, strict=True))
    x, y = frame.to_local(lat, lon)
    bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    if bad.size:
        # The projection has no plane position for the depot's antipode.
        raise TaskFileError(f"{places[bad[0]]}, field lat/lon: no position in the depot's frame")
    return Scenario(
        tasks=TaskSet(np.column_stack([x, y]), deadline, release, ids),
        depot=np.zeros(2),
        fleet=fleet if fleet is not None else Fleet(),
        name=path.name,
        frame=frame,
        **scenario,
    )


def load_geojson(
    path: str | os.PathLike,
    *,
    depot_latlon: tuple[float, float] | None = None,
    fleet: Fleet | None = None,
    **scenario: Any,
) -> Scenario:
    """Tasks from a GeoJSON FeatureCollection of Points (see the module docstring).

    Raises
    ------
    ValueError
        Naming the file, the feature (0-based) and the field at fault: not a
        FeatureCollection, a feature that is not a Point, missing or non-finite
        fields, latitude/longitude out of range, negative deadlines or release
        times, duplicate ids, no depot.
    """
    path = Path(path)
    try:
        doc = json.loads(read_text(path, "task file", TaskFileError))
    except json.JSONDecodeError as exc:
        raise TaskFileError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise TaskFileError(f"{path}: JSON nested too deeply to be GeoJSON") from None
    except TaskFileError:
        raise
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise TaskFileError(f"{path}: not usable JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise TaskFileError(f"{path}: not a GeoJSON FeatureCollection")
    features = doc.get("features")
    if not isinstance(features, list):
        raise TaskFileError(f"{path}: FeatureCollection has no 'features' list")
    rows = []
    depot = depot_latlon
    for k, feat in enumerate(features):
        where = f"{path}: feature {k}"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise TaskFileError(f"{where}: not a GeoJSON Feature")
        geom = feat.get("geometry")
        if not isinstance(geom, dict) or geom.get("type") != "Point":
            raise TaskFileError(f"{where}, field geometry: not a Point")
        coords = geom.get("coordinates")
        if not isinstance(coords, list) or len(coords) < 2:
            raise TaskFileError(f"{where}, field coordinates: must be [lon, lat]")
        lat, lon = _lat_lon(coords[1], coords[0], where)
        props = feat.get("properties") or {}
        if not isinstance(props, dict):
            raise TaskFileError(f"{where}, field properties: not an object")
        if props.get("role") == "depot":
            if depot_latlon is None:
                depot = (lat, lon)
            continue
        deadline = _number(props.get("deadline_min"), where, "deadline_min", minimum=0)
        rel = props.get("release_min")
        release = 0.0 if rel is None else _number(rel, where, "release_min", minimum=0)
        tid = _task_id(props["id"], where) if "id" in props else k
        rows.append((tid, lat, lon, deadline, release, where))
    return _scenario(path, rows, depot, fleet, **scenario)


def load_csv(
    path: str | os.PathLike,
    *,
    depot_latlon: tuple[float, float] | None = None,
    fleet: Fleet | None = None,
    **scenario: Any,
) -> Scenario:
    """Tasks from a CSV file with the header ``id,lat,lon,deadline_min[,release_min]``.

    Raises
    ------
    ValueError
        Naming the file, the line (the header is line 1) and the field at fault.
    """
    path = Path(path)
    reader = csv.DictReader(io.StringIO(read_text(path, "task file", TaskFileError), newline=""))
    try:
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [f for f in ("id", "lat", "lon", "deadline_min") if f not in header]
        if missing:
            raise TaskFileError(f"{path}: line 1: header lacks {', '.join(missing)}")
        reader.fieldnames = header
        rows = []
        for rec in reader:
            # The line the record ends on (blank lines skipped; a quoted field may span lines).
            where = f"{path}: line {reader.line_num}"
            if None in rec:
                raise TaskFileError(f"{where}: more fields than the header has")
            rec = {k: (v.strip() if isinstance(v, str) else v) for k, v in rec.items()}
            lat, lon = _lat_lon(rec.get("lat"), rec.get("lon"), where)
            deadline = _number(rec.get("deadline_min"), where, "deadline_min", minimum=0)
            rel = rec.get("release_min")
            release = 0.0 if rel in (None, "") else _number(rel, where, "release_min", minimum=0)
            rows.append((_task_id(rec.get("id"), where), lat, lon, deadline, release, where))
    except csv.Error as exc:
        raise TaskFileError(f"{path}: line {reader.line_num}: not CSV ({exc})") from None
    return _scenario(path, rows, depot_latlon, fleet, **scenario)


def load_tasks(
    path: str | os.PathLike,
    *,
    depot_latlon: tuple[float, float] | None = None,
    fleet: Fleet | None = None,
    **scenario: Any,
) -> Scenario:
    """A GeoJSON (``.geojson``/``.json``) or CSV (``.csv``) task file, by its extension."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such task file")
    suffix = path.suffix.lower()
    if suffix in (".geojson", ".json"):
        return load_geojson(path, depot_latlon=depot_latlon, fleet=fleet, **scenario)
    if suffix == ".csv":
        return load_csv(path, depot_latlon=depot_latlon, fleet=fleet, **scenario)
    raise TaskFileError(f"{path}: unknown task file type {suffix!r} (use .geojson, .json or .csv)")
