"""The built-in default scenario: a route over matplotlib's Jacksboro fault DEM (real USGS data).

It ships with the install (the DEM is matplotlib sample data), so ``make demo`` and the tests
run on real terrain without any download: a 4.9 km, two-leg route from a 550 m hillside up
across the ridges of the Jacksboro fault zone (Tennessee) to about 960 m, at 40 m AGL.
"""

from __future__ import annotations

from terrafollow.mission import AltitudeFrame, Mission, Waypoint

BUILTIN_MISSION_PATH = "builtin:jacksboro-ridge"
BUILTIN_AGL_M = 40.0
_ROUTE_DEG = ((36.50792, -84.20958), (36.52042, -84.23458), (36.53292, -84.25542))


def builtin_mission() -> Mission:
    """The built-in route (WGS84), its heights terrain-relative at ``BUILTIN_AGL_M``."""
    waypoints = tuple(
        Waypoint(lat, lon, BUILTIN_AGL_M, AltitudeFrame.TERRAIN, None, f"waypoint {i}")
        for i, (lat, lon) in enumerate(_ROUTE_DEG)
    )
    return Mission(path=BUILTIN_MISSION_PATH, waypoints=waypoints, name="Jacksboro ridge", format="builtin")
