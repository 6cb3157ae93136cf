"""Coordinates and distances: WGS84 lat/lon (degrees) <-> a local east/north plane (metres).

The controller and the vehicle model work in a local plane centred on a mission origin:
pyproj's transverse Mercator on the WGS84 ellipsoid with its central meridian and origin at the
mission origin and scale 1 there. It is conformal (directions are true) and its scale error is
x^2 / (2 R^2): 1.2e-6 at 10 km from the origin, 1 cm over a 10 km mission. It is three times
cheaper to evaluate than the azimuthal equidistant projection, which matters for 1000-vehicle
batches at 5 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Geod, Transformer

from terrafollow.errors import ConfigurationError

WGS84 = CRS.from_epsg(4326)
GEOD = Geod(ellps="WGS84")
"""The WGS84 ellipsoid for geodesic problems (pyproj); one instance for the whole package."""


def check_lat_lon(lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return lat/lon as float arrays; raise ValueError naming the first point out of range or NaN."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    bad = ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90.0) & (np.abs(lon) <= 180.0))
    if np.any(bad):
        i = int(np.flatnonzero(np.broadcast_to(bad, np.broadcast(lat, lon).shape).ravel())[0])
        la = np.broadcast_to(lat, bad.shape).ravel()[i]
        lo = np.broadcast_to(lon, bad.shape).ravel()[i]
        raise ValueError(f"point {i}: lat {la!r}, lon {lo!r} is not a WGS84 position (lat in [-90, 90], lon in [-180, 180])")
    return lat, lon


@dataclass(frozen=True)
class LocalFrame:
    """A local east/north plane (metres) with its origin at ``origin_lat_deg``, ``origin_lon_deg``.

    ``to_local`` and ``to_geodetic`` accept scalars or arrays of any matching shape.
    """

    origin_lat_deg: float
    origin_lon_deg: float
    crs: CRS = field(init=False, repr=False, compare=False)
    _fwd: Transformer = field(init=False, repr=False, compare=False)
    _inv: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            check_lat_lon(self.origin_lat_deg, self.origin_lon_deg)
        except ValueError as exc:
            raise ConfigurationError(f"local frame origin: {exc}") from None
        crs = CRS.from_proj4(
            f"+proj=tmerc +lat_0={self.origin_lat_deg:.10f} +lon_0={self.origin_lon_deg:.10f} "
            "+k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
        )
        object.__setattr__(self, "crs", crs)
        object.__setattr__(self, "_fwd", Transformer.from_crs(WGS84, crs, always_xy=True))
        object.__setattr__(self, "_inv", Transformer.from_crs(crs, WGS84, always_xy=True))

    def to_local(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """WGS84 degrees -> (east_m, north_m) from the origin."""
        east, north = self._fwd.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(east, float), np.asarray(north, float)

    def to_geodetic(self, east_m: ArrayLike, north_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(east_m, north_m) from the origin -> WGS84 (lat_deg, lon_deg)."""
        lon, lat = self._inv.transform(np.asarray(east_m, float), np.asarray(north_m, float))
        return np.asarray(lat, float), np.asarray(lon, float)


ARDUPILOT_EARTH_RADIUS_M = 6378100.0
"""The sphere ArduPilot's ``Location`` maps lat/lon to metres on (AP_Common's LOCATION_SCALING_FACTOR, 1e-7 deg
of it in metres, with ``longitude_scale`` = cos lat): the metres of its EKF's NED frame, its velocity setpoints and
its reported velocities, and of SITL's physics."""


def ardupilot_metre_scale(lat_deg: float) -> tuple[float, float]:
    """ArduPilot's NED metres per true (WGS84) metre at ``lat_deg``, (east, north): its sphere against the
    ellipsoid's prime-vertical and meridional radii (at 37 deg 0.99877 east, 1.00307 north; the equator 1.00000,
    1.00674). A velocity in true metres sent unscaled flies 0.43 % x sin 2c / 2 off its course c (0.072 deg at
    18 deg): a steady cross-track offset of 6.6 cm under the preview's steering gain, measured on SITL."""
    phi = np.radians(float(lat_deg))
    a, e2 = GEOD.a, GEOD.es
    w = 1.0 - e2 * np.sin(phi) ** 2
    prime_vertical = a / np.sqrt(w)
    meridional = a * (1.0 - e2) / w ** 1.5
    return float(ARDUPILOT_EARTH_RADIUS_M / prime_vertical), float(ARDUPILOT_EARTH_RADIUS_M / meridional)


def distance_m(lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike, lon2_deg: ArrayLike) -> NDArray[np.float64]:
    """Geodesic distance on the WGS84 ellipsoid between point pairs, metres."""
    _, _, d = GEOD.inv(np.asarray(lon1_deg, float), np.asarray(lat1_deg, float),
                        np.asarray(lon2_deg, float), np.asarray(lat2_deg, float))
    return np.asarray(d, float)


def path_length_m(lat_deg: ArrayLike, lon_deg: ArrayLike) -> float:
    """Geodesic length of a polyline of WGS84 points, metres (0 for fewer than two points)."""
    lat = np.asarray(lat_deg, float)
    lon = np.asarray(lon_deg, float)
    if lat.size < 2:
        return 0.0
    return float(np.sum(distance_m(lat[:-1], lon[:-1], lat[1:], lon[1:])))
