"""What a mission file means once read: navigation waypoints in flight order, a home, mission facts.

Every reader in this package produces a :class:`Mission`; nothing here knows about file formats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from numbers import Real

import numpy as np
from numpy.typing import NDArray

from terrafollow.errors import MissionError
from terrafollow.geodesy import path_length_m


class AltitudeFrame(str, Enum):
    """What a waypoint's ``alt_m`` is measured from.

    RELATIVE: metres above the home / takeoff point (MAV_FRAME_GLOBAL_RELATIVE_ALT).
    AMSL: metres above mean sea level (MAV_FRAME_GLOBAL, KML ``absolute``, GPX ``ele``).
    TERRAIN: metres above the ground below the waypoint (MAV_FRAME_GLOBAL_TERRAIN_ALT,
    KML ``relativeToGround``, CSV ``agl_m``).
    UNSPECIFIED: the file gives no usable height (KML ``clampToGround``, a CSV without height).
    """

    RELATIVE = "relative"
    AMSL = "amsl"
    TERRAIN = "terrain"
    UNSPECIFIED = "unspecified"


class EndAction(str, Enum):
    """What the vehicle does after the last waypoint, when the file says so."""

    RETURN_TO_LAUNCH = "return_to_launch"
    LAND = "land"


@dataclass(frozen=True)
class Waypoint:
    """One navigation target.

    ``lat_deg``/``lon_deg``: WGS84 degrees. ``alt_m``: metres in ``alt_frame`` (None when the file
    gives none). ``speed_mps``: horizontal speed in force when flying to this waypoint (from a
    preceding DO_CHANGE_SPEED or the plan's default), None when the file says nothing.
    ``source``: where it came from ("item 3", "line 7", "Placemark 'WP2'", "trkpt 12").
    ``command``: the MAV_CMD number for MAVLink-based formats (16 waypoint, 21 land, ...), else None.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float | None
    alt_frame: AltitudeFrame
    speed_mps: float | None
    source: str
    command: int | None = None

    def __post_init__(self) -> None:
        problem = waypoint_problem(self.lat_deg, self.lon_deg, self.alt_m, self.speed_mps)
        if problem is None and not isinstance(self.alt_frame, AltitudeFrame):
            problem = f"altitude frame {self.alt_frame!r} is not an AltitudeFrame"
        if problem is not None:
            raise MissionError(problem, location=self.source)


def waypoint_problem(lat_deg: object, lon_deg: object, alt_m: object, speed_mps: object) -> str | None:
    """Why these values cannot make a :class:`Waypoint` (NaN, out of range, ...), or None if they can."""
    def is_number(value: object) -> bool:
        return isinstance(value, Real) and not isinstance(value, bool)

    if not (is_number(lat_deg) and is_number(lon_deg)):
        return f"latitude/longitude must be numbers, got {lat_deg!r}, {lon_deg!r}"
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        return f"latitude/longitude is not a number: {lat_deg!r}, {lon_deg!r}"
    if not -90.0 <= lat_deg <= 90.0:
        return f"latitude {lat_deg!r} outside [-90, 90]"
    if not -180.0 <= lon_deg <= 180.0:
        return f"longitude {lon_deg!r} outside [-180, 180]"
    if alt_m is not None and not (is_number(alt_m) and math.isfinite(alt_m)):
        return f"altitude {alt_m!r} is not a finite number"
    if speed_mps is not None and not (is_number(speed_mps) and math.isfinite(speed_mps) and speed_mps > 0.0):
        return f"speed {speed_mps!r} m/s must be a positive number"
    return None


def make_waypoint(path: str, lat_deg: float, lon_deg: float, alt_m: float | None, alt_frame: AltitudeFrame,
                  speed_mps: float | None, source: str, command: int | None = None) -> Waypoint:
    """A :class:`Waypoint`, or a :class:`MissionError` naming ``path`` and ``source`` if the values are bad."""
    problem = waypoint_problem(lat_deg, lon_deg, alt_m, speed_mps)
    if problem is not None:
        raise MissionError(problem, path=path, location=source)
    return Waypoint(float(lat_deg), float(lon_deg), None if alt_m is None else float(alt_m), alt_frame,
                    None if speed_mps is None else float(speed_mps), source, command)


@dataclass(frozen=True)
class Mission:
    """A mission read from ``path``: navigation ``waypoints`` only, in flight order.

    ``home``: the planned home / launch point when the file has one (QGC plannedHomePosition,
    the first item of a QGC WPL 110 file, the first row of a QGC CSV export), else None. ``format``: "plan", "wpl", "kml", "kmz", "gpx" or "csv".
    ``default_speed_mps``: the planner's default horizontal speed (QGC hoverSpeed for multirotors,
    cruiseSpeed for fixed wing / VTOL), None when the file has none.
    ``takeoff_alt_m``/``takeoff_alt_frame``: climb target of a takeoff item that has no horizontal
    position ("take off here"), else None. ``end_action``: RETURN_TO_LAUNCH when the mission ends
    with RTL, LAND when its last navigation command lands (with or without a position), else None. ``vehicle_type``: MAV_TYPE the plan was made for, if stated.
    ``skipped``: (source, reason) for every item of the file that did not become a waypoint.
    """

    path: str
    waypoints: tuple[Waypoint, ...]
    home: Waypoint | None = None
    name: str = ""
    format: str = ""
    default_speed_mps: float | None = None
    takeoff_alt_m: float | None = None
    takeoff_alt_frame: AltitudeFrame | None = None
    end_action: EndAction | None = None
    vehicle_type: int | None = None
    skipped: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if len(self.waypoints) < 1:
            raise MissionError("no navigation waypoint in the mission", path=self.path)

    @property
    def lat_deg(self) -> NDArray[np.float64]:
        """Waypoint latitudes, WGS84 degrees, shape (n,)."""
        return np.array([w.lat_deg for w in self.waypoints], dtype=float)

    @property
    def lon_deg(self) -> NDArray[np.float64]:
        """Waypoint longitudes, WGS84 degrees, shape (n,)."""
        return np.array([w.lon_deg for w in self.waypoints], dtype=float)

    @property
    def alt_m(self) -> NDArray[np.float64]:
        """Waypoint altitudes in each waypoint's own ``alt_frame``, metres, NaN where none; shape (n,)."""
        return np.array([np.nan if w.alt_m is None else w.alt_m for w in self.waypoints], dtype=float)

    @property
    def length_m(self) -> float:
        """Geodesic length of the route through the waypoints (WGS84 ellipsoid), metres."""
        return path_length_m(self.lat_deg, self.lon_deg)
