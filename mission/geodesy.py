"""Depot-centred local frame (km) <-> WGS84, with pyproj.

The allocator works in a planar frame in kilometres (x east, y north); missions
and telemetry are in WGS84 degrees. An azimuthal equidistant projection centred
on the depot keeps distances from the depot exact and others within a fraction
of a percent over a flood area of a few tens of kilometres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from pyproj import CRS, Geod, Transformer

__all__ = ["LocalFrame", "check_lat_lon", "metres_between"]

_WGS84 = Geod(ellps="WGS84")
_SCALAR = (float, int, np.floating, np.integer)
_POLAR = 89.99  # origin latitude (degrees) from which the projection is PROJ's polar aeqd


def metres_between(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Distance in metres on the WGS84 ellipsoid between two points (degrees)."""
    return float(_WGS84.inv(lon1, lat1, lon2, lat2)[2])


def check_lat_lon(lat: float, lon: float, where: str = "position") -> None:
    """Raise ``ValueError`` naming `where` unless lat/lon are finite and in range."""
    if not (np.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"{where}: latitude {lat} is outside [-90, 90]")
    if not (np.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ValueError(f"{where}: longitude {lon} is outside [-180, 180]")


@dataclass(frozen=True)
class LocalFrame:
    """A local east/north frame in km centred on a geographic origin (the depot).

    Parameters
    ----------
    lat, lon : float
        Origin in WGS84 degrees.
    origin_km : (float, float), default (0, 0)
        Local coordinates given to the origin, so that a frame can match the
        paper's data sets, whose depot sits at (10, 14) km.
    """

    lat: float
    lon: float
    origin_km: tuple[float, float] = (0.0, 0.0)
    _fwd: Transformer | None = field(init=False, repr=False, compare=False, default=None)
    _inv: Transformer | None = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        check_lat_lon(self.lat, self.lon, "frame origin")
        if abs(self.lat) < _POLAR:
            return
        # At a pole every azimuth from the origin is the same direction: PROJ's
        # polar aeqd, not the geodesic below.
        aeqd = CRS.from_proj4(
            f"+proj=aeqd +lat_0={self.lat} +lon_0={self.lon} +x_0=0 +y_0=0 +datum=WGS84 +units=m"
        )
        object.__setattr__(self, "_fwd", Transformer.from_crs("EPSG:4326", aeqd, always_xy=True))
        object.__setattr__(self, "_inv", Transformer.from_crs(aeqd, "EPSG:4326", always_xy=True))

    def to_local(self, lat: ArrayLike, lon: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees -> local (x, y) km."""
        x0, y0 = self.origin_km
        if self._fwd is None and isinstance(lat, _SCALAR) and isinstance(lon, _SCALAR):
            # one position (telemetry): floats, without the arrays' overhead
            az, _, s = _WGS84.inv(self.lon, self.lat, float(lon), float(lat))
            a = math.radians(az)
            x, y = s * math.sin(a) / 1000.0 + x0, s * math.cos(a) / 1000.0 + y0
            return np.float64(x), np.float64(y)
        lat, lon = np.asarray(lat, float), np.asarray(lon, float)
        if self._fwd is not None:
            x, y = self._fwd.transform(lon, lat)
        else:
            # The ellipsoidal aeqd is the geodesic from the origin: x = s sin(azimuth),
            # y = s cos(azimuth), as PROJ computes it (aeqd.cpp, geod_inverse). The
            # geodesic alone is thread-safe: a pyproj Transformer builds one PROJ
            # object per thread, milliseconds for each of a hundred agents' threads.
            lat0, lon0 = np.broadcast_to(self.lat, lat.shape), np.broadcast_to(self.lon, lon.shape)
            az, _, s = _WGS84.inv(lon0, lat0, lon, lat)
            a = np.radians(az)
            x, y = s * np.sin(a), s * np.cos(a)
        return np.asarray(x) / 1000.0 + x0, np.asarray(y) / 1000.0 + y0

    def to_wgs84(self, x_km: ArrayLike, y_km: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local (x, y) km -> WGS84 (lat, lon) degrees."""
        x = (np.asarray(x_km, float) - self.origin_km[0]) * 1000.0
        y = (np.asarray(y_km, float) - self.origin_km[1]) * 1000.0
        if self._inv is not None:
            lon, lat = self._inv.transform(x, y)
        else:
            x, y = np.broadcast_arrays(x, y)
            lat0, lon0 = np.broadcast_to(self.lat, x.shape), np.broadcast_to(self.lon, x.shape)
            lon, lat, _ = _WGS84.fwd(lon0, lat0, np.degrees(np.arctan2(x, y)), np.hypot(x, y))
        return np.asarray(lat), np.asarray(lon)
