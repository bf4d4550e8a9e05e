"""LocalFrame's geodesic aeqd against PROJ's own projection (pyproj), origins worldwide."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from pyproj import CRS, Geod, Transformer

from mission.geodesy import LocalFrame

ORIGINS = [(47.3977, 8.5456), (-33.9, 151.2), (0.0, 0.0), (60.0, -179.9), (-45.0, 179.99)]


def _proj(lat0: float, lon0: float):
    aeqd = CRS.from_proj4(
        f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +x_0=0 +y_0=0 +datum=WGS84 +units=m"
    )
    return (
        Transformer.from_crs("EPSG:4326", aeqd, always_xy=True),
        Transformer.from_crs(aeqd, "EPSG:4326", always_xy=True),
    )


@pytest.mark.parametrize(("lat0", "lon0"), ORIGINS)
def test_frame_is_proj_aeqd_to_the_micrometre(lat0, lon0):
    frame = LocalFrame(lat0, lon0, (10.0, 14.0))
    fwd, inv = _proj(lat0, lon0)
    rng = np.random.default_rng(0)
    lat = np.clip(lat0 + rng.uniform(-0.3, 0.3, 300), -90, 90)
    lon = (lon0 + rng.uniform(-0.3, 0.3, 300) + 180) % 360 - 180
    x, y = frame.to_local(lat, lon)
    xr, yr = fwd.transform(lon, lat)
    assert np.abs(x - 10.0 - xr / 1000).max() < 1e-9  # km: a micrometre
    assert np.abs(y - 14.0 - yr / 1000).max() < 1e-9
    # one position (the telemetry path) gives the array path's answer
    sx, sy = frame.to_local(float(lat[0]), float(lon[0]))
    assert abs(sx - x[0]) < 1e-12 and abs(sy - y[0]) < 1e-12
    xs, ys = rng.uniform(-30, 30, 300), rng.uniform(-30, 30, 300)
    la, lo = frame.to_wgs84(xs + 10.0, ys + 14.0)
    lor, lar = inv.transform(xs * 1000, ys * 1000)
    assert np.abs(la - lar).max() < 1e-10
    assert np.abs((lo - lor + 180) % 360 - 180).max() < 1e-10
    ox, oy = frame.to_local(lat0, lon0)
    assert (float(ox), float(oy)) == pytest.approx((10.0, 14.0), abs=1e-12)


@pytest.mark.parametrize(("lat0", "lon0"), [(89.995, 10.0), (-89.999, -70.0)])
def test_at_a_pole_the_frame_keeps_distances_from_the_origin_and_round_trips(lat0, lon0):
    # PROJ's polar aeqd there (every azimuth from a pole is one direction)
    frame = LocalFrame(lat0, lon0)
    geod = Geod(ellps="WGS84")
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-20, 20, 200), rng.uniform(-20, 20, 200)
    lat, lon = frame.to_wgs84(x, y)
    s = geod.inv(np.full(200, lon0), np.full(200, lat0), lon, lat)[2] / 1000
    assert np.abs(s - np.hypot(x, y)).max() < 1e-9  # km
    bx, by = frame.to_local(lat, lon)
    assert np.abs(bx - x).max() < 1e-9 and np.abs(by - y).max() < 1e-9


def test_frame_gives_the_same_answer_on_many_threads():
    frame = LocalFrame(47.3977, 8.5456)
    want = frame.to_local(47.41, 8.56)
    got: list = []

    def worker() -> None:
        got.extend(frame.to_local(47.41, 8.56) for _ in range(50))

    threads = [threading.Thread(target=worker) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 400 and all(g == want for g in got)
