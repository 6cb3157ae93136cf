"""The terrain along a known route, sampled once: what the preview controller and the bound plan over.

The route is known before take-off, so its ground profile is read from the DEM once instead of
every control period: samples every ``step_m`` along the legs (local east/north metres, the
route's frame), the DEM height under each (``ground_m``, DEM datum), whether it is valid data,
and a **clearance envelope** ``envelope_m``: the highest the ground can be there for all the DEM
says. A DEM gives the ground at cell centres; between them the bilinear surface is a chord, and
where the ground is convex (a crest, a summit) the real ground rises above that chord by up to the
sagitta of the arc through three samples one cell apart, ``max(0, -(g(s+c) - 2 g(s) + g(s-c))) / 8``
for cell size c (exact for a parabola). The envelope is the highest bilinear ground within
``lateral_m`` either side of the route (the position error) plus that sagitta, maximum-filtered
over half a cell along the route (a crest between samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from terrafollow.control.terrain_following import GroundFunction, Route
from terrafollow.errors import ConfigurationError


@dataclass(frozen=True)
class RouteProfile:
    """Ground along a route, arrays of shape (K,) over samples evenly ``step_m`` apart.

    ``distance_m`` along the route from the first waypoint; ``east_m``/``north_m`` the sample in the
    route's frame; ``leg`` the leg index (waypoint i to i + 1); ``ground_m`` the DEM height (NaN where
    invalid); ``valid``; ``envelope_m`` the clearance envelope (see the module docstring; NaN where the
    sample itself is invalid); ``waypoint_distance_m`` (W,) each waypoint's
    distance along the route.
    """

    distance_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    north_m: NDArray[np.float64]
    leg: NDArray[np.int64]
    ground_m: NDArray[np.float64]
    valid: NDArray[np.bool_]
    envelope_m: NDArray[np.float64]
    waypoint_distance_m: NDArray[np.float64]
    step_m: float
    cell_m: float
    lateral_m: float

    @property
    def length_m(self) -> float:
        return float(self.distance_m[-1])

    @property
    def first_invalid_m(self) -> float:
        """Distance of the first sample without valid ground (inf when the whole route is valid), m."""
        bad = np.flatnonzero(~self.valid)
        return float(self.distance_m[bad[0]]) if bad.size else math.inf

    @classmethod
    def sample(cls, route: Route, ground: GroundFunction, step_m: float = 5.0,
               cell_m: float = 30.0, lateral_m: float = 3.0) -> RouteProfile:
        """Sample ``route`` evenly about every ``step_m`` (m) and read ``ground`` once for all samples and their sides.

        ``cell_m`` is the DEM cell size (m), ``lateral_m`` the position error across the route (m).
        """
        if not (math.isfinite(step_m) and step_m > 0):
            raise ConfigurationError(f"route profile step must be > 0 m, got {step_m!r}")
        for name, value in (("DEM cell size", cell_m), ("lateral margin", lateral_m)):
            if not (math.isfinite(value) and value >= 0):
                raise ConfigurationError(f"clearance {name} must be >= 0 m, got {value!r}")
        wp = route.waypoints_m
        cum = np.concatenate(([0.0], np.cumsum(route.leg_length_m)))
        total = float(cum[-1])
        count = max(int(round(total / step_m)), 1)  # uniform spacing, within half a step of step_m
        spacing = total / count if total > 0 else float(step_m)
        dist = np.minimum(np.arange(count + 1) * spacing, total)
        if wp.shape[0] < 2:
            leg = np.zeros(dist.size, np.int64)
            east, north = np.full(dist.size, wp[0, 0]), np.full(dist.size, wp[0, 1])
            ue, un = np.ones(dist.size), np.zeros(dist.size)
        else:
            leg = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, wp.shape[0] - 2)
            along = dist - cum[leg]
            ue, un = route.leg_unit[leg, 0], route.leg_unit[leg, 1]
            east, north = wp[leg, 0] + ue * along, wp[leg, 1] + un * along
        lat = float(lateral_m)
        pts_e = np.concatenate([east, east - un * lat, east + un * lat])
        pts_n = np.concatenate([north, north + ue * lat, north - ue * lat])
        h, ok = ground(pts_e, pts_n)
        h = np.asarray(h, float).reshape(3, -1)
        ok = np.asarray(ok, bool).reshape(3, -1) & np.isfinite(h)
        centre, valid = np.where(ok[0], h[0], np.nan), ok[0]
        across = np.where(valid, np.fmax.reduce(np.where(ok, h, np.nan), axis=0), np.nan)
        envelope = across + _sagitta(dist, centre, valid, float(cell_m), float(step_m))
        return cls(distance_m=dist, east_m=east, north_m=north, leg=leg, ground_m=centre, valid=valid,
                   envelope_m=envelope, waypoint_distance_m=cum, step_m=float(spacing), cell_m=float(cell_m),
                   lateral_m=lat)


def _sagitta(dist: NDArray[np.float64], ground: NDArray[np.float64], valid: NDArray[np.bool_], cell_m: float,
             step_m: float) -> NDArray[np.float64]:
    """How far convex ground may rise above the bilinear chord between cells, maximum-filtered over half a cell, m."""
    if cell_m <= 0 or not valid.any():
        return np.zeros(dist.size)
    from scipy.ndimage import maximum_filter1d

    g = np.interp(dist, dist[valid], ground[valid])
    ahead = np.interp(np.minimum(dist + cell_m, dist[-1]), dist, g)
    behind = np.interp(np.maximum(dist - cell_m, 0.0), dist, g)
    rise = np.maximum(0.0, -(ahead - 2.0 * g + behind)) / 8.0
    half = int(math.ceil(0.5 * cell_m / step_m))
    return maximum_filter1d(rise, size=2 * half + 1, mode="nearest")
