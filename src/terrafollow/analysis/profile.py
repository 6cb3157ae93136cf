"""The ground profile under a mission's route: DEM heights sampled geodesically along each leg.

Points are spaced at most ``step_m`` apart along the WGS84 geodesic of every leg (pyproj
``Geod.inv``/``Geod.npts``); every waypoint is a sample. Heights are in the DEM's vertical datum;
points off the DEM or on a void have ``valid = False`` and NaN height (never 0 m).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from terrafollow.errors import ConfigurationError
from terrafollow.geodesy import GEOD

if TYPE_CHECKING:
    from terrafollow.mission import Mission



@dataclass(frozen=True)
class RouteSamples:
    """Points along a polyline: arrays (K,); ``leg_index[k]`` is the leg the point lies on
    (waypoint ``leg_index`` to ``leg_index + 1``); ``waypoint_distance_m`` (n,) is each waypoint's
    distance along the route, m."""

    distance_m: NDArray[np.float64]
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    leg_index: NDArray[np.int64]
    waypoint_distance_m: NDArray[np.float64]


def sample_route(lat_deg: ArrayLike, lon_deg: ArrayLike, step_m: float) -> RouteSamples:
    """Sample the geodesic polyline through the points every ``step_m`` at most (m), ends included."""
    if not (math.isfinite(step_m) and step_m > 0):
        raise ConfigurationError(f"profile step must be a finite distance > 0 m, got {step_m!r}")
    lat = np.asarray(lat_deg, float)
    lon = np.asarray(lon_deg, float)
    dist, lats, lons, legs = [0.0], [float(lat[0])], [float(lon[0])], [0]
    wp_dist = [0.0]
    for i in range(len(lat) - 1):
        _, _, length = GEOD.inv(lon[i], lat[i], lon[i + 1], lat[i + 1])
        start = wp_dist[-1]
        wp_dist.append(start + length)
        if length == 0.0:
            continue
        n_seg = max(1, math.ceil(length / step_m - 1e-9))
        inner = GEOD.npts(lon[i], lat[i], lon[i + 1], lat[i + 1], n_seg - 1) if n_seg > 1 else []
        for k, (lo, la) in enumerate(inner, start=1):
            dist.append(start + length * k / n_seg)
            lats.append(la)
            lons.append(lo)
            legs.append(i)
        dist.append(start + length)
        lats.append(float(lat[i + 1]))
        lons.append(float(lon[i + 1]))
        legs.append(i)
    return RouteSamples(np.array(dist), np.array(lats), np.array(lons), np.array(legs, dtype=np.int64),
                        np.array(wp_dist))


@dataclass(frozen=True)
class GroundProfile:
    """Ground under a route. Arrays (K,): ``distance_m`` along the route, ``lat_deg``/``lon_deg``
    (WGS84), ``ground_m`` (``vertical_datum``; NaN where ``valid`` is False), ``leg_index``.
    ``waypoint_distance_m`` (n,): distance of each waypoint along the route, m."""

    distance_m: NDArray[np.float64]
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    ground_m: NDArray[np.float64]
    valid: NDArray[np.bool_]
    leg_index: NDArray[np.int64]
    waypoint_distance_m: NDArray[np.float64]
    vertical_datum: str
    step_m: float

    @property
    def length_m(self) -> float:
        """Route length along the geodesics, m."""
        return float(self.distance_m[-1])

    def write_csv(self, path: str | Path) -> Path:
        """Write ``distance_m, lat_deg, lon_deg, ground_m, valid, leg`` rows (header included)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["distance_m", "lat_deg", "lon_deg", f"ground_m_{self.vertical_datum}", "valid", "leg"])
            for d, la, lo, g, v, leg in zip(self.distance_m, self.lat_deg, self.lon_deg, self.ground_m,
                                            self.valid, self.leg_index):
                w.writerow([f"{d:.2f}", f"{la:.8f}", f"{lo:.8f}", "" if not v else f"{g:.3f}", int(v), int(leg)])
        return path


def datum_name(terrain) -> str:
    """A short name of the terrain's vertical datum for labels and CSV headers."""
    datum = terrain.vertical_datum
    return str(getattr(datum, "value", datum))


def ground_profile(terrain, mission: Mission, step_m: float = 10.0) -> GroundProfile:
    """Sample ``terrain`` (a ``Terrain``) along ``mission``'s waypoints every ``step_m`` metres at most."""
    s = sample_route(mission.lat_deg, mission.lon_deg, step_m)
    heights, valid = terrain.heights_m(s.lat_deg, s.lon_deg, with_mask=True)
    valid = np.asarray(valid, bool)
    return GroundProfile(
        distance_m=s.distance_m, lat_deg=s.lat_deg, lon_deg=s.lon_deg,
        ground_m=np.where(valid, np.asarray(heights, float), np.nan), valid=valid,
        leg_index=s.leg_index, waypoint_distance_m=s.waypoint_distance_m,
        vertical_datum=datum_name(terrain), step_m=float(step_m),
    )


def profile_figure(profile: GroundProfile, target_agl_m: float | None = None, title: str | None = None) -> Figure:
    """Ground height vs distance along the route, waypoints marked, optional planned AGL line."""
    fig = Figure(figsize=(9.0, 4.5), dpi=130, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    d, g = profile.distance_m, profile.ground_m
    top = np.nanmax(g) + (target_agl_m or 0.0)
    floor = np.nanmin(g) - 0.08 * (top - np.nanmin(g) + 1.0)
    ax.fill_between(d, floor, g, where=profile.valid, color="#8c6d46", alpha=0.35, lw=0)
    ax.plot(d, g, color="#8c6d46", lw=1.4, label=f"ground (DEM, {profile.vertical_datum})")
    if target_agl_m is not None:
        ax.plot(d, g + target_agl_m, color="#2a9d4b", lw=1.2, ls="--", label=f"planned {target_agl_m:g} m AGL")
    if not np.all(profile.valid):
        ax.plot(d[~profile.valid], np.full(int(np.sum(~profile.valid)), floor), "r|", ms=12,
                label="no DEM data")
    wp_g = np.interp(profile.waypoint_distance_m, d[profile.valid], g[profile.valid]) if np.any(profile.valid) \
        else np.full(profile.waypoint_distance_m.shape, floor)
    ax.plot(profile.waypoint_distance_m, wp_g, "o", color="k", ms=5, label="waypoints")
    for i, (x, y) in enumerate(zip(profile.waypoint_distance_m, wp_g)):
        ax.annotate(f"WP{i}", (x, y), xytext=(0, 8), textcoords="offset points", ha="center", fontsize=8)
    ax.set_xlim(0.0, max(profile.length_m, 1.0))
    ax.set_ylim(bottom=floor)
    ax.set_xlabel("distance along route (m)")
    ax.set_ylabel(f"height (m, {profile.vertical_datum})")
    ax.set_title(title or f"Ground profile, {profile.length_m:.0f} m route, sampled every ≤ {profile.step_m:g} m")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    return fig
