"""One exception hierarchy for everything terrafollow raises on bad input or unsafe state."""

from __future__ import annotations


class TerrafollowError(Exception):
    """Base class of every error terrafollow raises on purpose."""


class TerrainError(TerrafollowError):
    """A DEM could not be opened or queried."""


class DEMOpenError(TerrainError):
    """A DEM file is missing, corrupt, truncated or not a raster GDAL can read."""


class CRSError(TerrainError):
    """A DEM has no CRS and none was given, or the CRS given is unusable."""


class OutsideCoverageError(TerrainError):
    """A query point lies outside every DEM tile.

    Attributes ``lat_deg`` and ``lon_deg`` (WGS84) name the first offending point.
    """

    def __init__(self, message: str, lat_deg: float, lon_deg: float) -> None:
        super().__init__(message)
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg


class NoDataError(TerrainError):
    """A query point falls on a no-data (void) cell; it is never read as 0 m.

    Attributes ``lat_deg`` and ``lon_deg`` (WGS84) name the first offending point.
    """

    def __init__(self, message: str, lat_deg: float, lon_deg: float) -> None:
        super().__init__(message)
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg


class VerticalDatumError(TerrainError):
    """Heights in two vertical datums were mixed, or a conversion grid is unavailable."""


class MissionError(TerrafollowError):
    """A mission file is malformed; the message names the file and the line or item."""

    def __init__(self, message: str, path: str | None = None, location: str | None = None) -> None:
        where = ": ".join(p for p in (path, location) if p)
        super().__init__(f"{where}: {message}" if where else message)
        self.path = path
        self.location = location


class ConfigurationError(TerrafollowError):
    """Parameters that cannot describe a real flight (negative gains, zero period, ...)."""


class LinkError(TerrafollowError):
    """The MAVLink connection failed or the autopilot refused a request."""
