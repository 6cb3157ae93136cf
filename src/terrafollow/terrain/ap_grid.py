"""ArduPilot's terrain grid (AP_Terrain) as geometry: where each height the autopilot stores lies.

No MAVLink here: this module says which grid points a TERRAIN_REQUEST names and where they are on
the ground, and what height the autopilot interpolates from them. Sources followed (ArduPilot
master, the 4.1+ grid format that ArduCopter 4.7 uses):

- ``libraries/AP_Terrain/AP_Terrain.h``: TERRAIN_GRID_MAVLINK_SIZE 4, TERRAIN_GRID_BLOCK_MUL_X 7
  (north), _MUL_Y 8 (east): a grid of 28 x 32 points (x north 0..27, y east 0..31) made of 7 x 8
  blocks of 4 x 4, stepping 24 and 28 points (one row/column of overlap with its neighbour);
  ``bitmap_mask`` = 56 bits.
- ``TerrainUtil.cpp`` ``grid_bitnum``: gridbit = (idx_y / 4) + 8 * (idx_x / 4);
  ``calculate_grid_info``: the degree reference ``ref`` is the floor of the location's lat/lon in
  whole degrees; ``offset = ref.get_distance_NE(loc)``; ``idx = offset / TERRAIN_SPACING``
  (truncated); ``grid_idx_x = idx_x / 24``, ``grid_idx_y = idx_y / 28``; the grid's south-west
  corner = ``ref.offset(grid_idx_x * 24 * spacing, grid_idx_y * 28 * spacing)``.
- ``TerrainGCS.cpp`` ``handle_terrain_data``: ``idx_x = (gridbit / 8) * 4``, ``idx_y = (gridbit % 8) * 4``,
  ``height[idx_x + x][idx_y + y] = data[x * 4 + y]`` (x north, y east); ``AP_Terrain.cpp``
  ``height_amsl``: bilinear between ``height[idx_x..idx_x+1][idx_y..idx_y+1]`` with ``frac_x``, ``frac_y``.
- ``libraries/AP_Common/Location.cpp``: ``get_distance_NE`` = (dlat * LOCATION_SCALING_FACTOR,
  dlng * LOCATION_SCALING_FACTOR * longitude_scale((lat1 + lat2) / 2)); ``offset_latlng``: dlat =
  int(north * LOCATION_SCALING_FACTOR_INV), dlng = (east * LOCATION_SCALING_FACTOR_INV) /
  longitude_scale(lat + dlat / 2); ``longitude_scale(lat)`` = max(cos(lat), 0.01); lat/lon are int32 1e-7 degrees.

Where a grid point lies: the autopilot never computes it; it uses ``height[i][j]`` for every location
whose ``get_distance_NE`` from the degree reference falls in that cell. So grid point (i, j) of a grid
is the location whose offset from the reference is exactly ((24 gx + i) s, (28 gy + j) s) metres in
ArduPilot's own metric: lat = ref + N / LSF, lon = ref + E / (LSF * longitude_scale(mid-latitude)).
Sampling the DEM there makes ``height_amsl`` exact at the points. MAVProxy and ArduPilot's
``terrain_gen.py`` instead offset each point from the grid corner with ``offset_latlng``; that agrees
on latitude and differs in longitude by E * (1/cos(mid_c) - 1/cos(mid_p)), growing with the distance
east of the degree line: up to ~4 m at 30 m spacing and ~14 m at 100 m spacing at 37 deg N.
A corner that is not where 4.1+ puts it (pre-4.1 firmware used the start latitude's scale) is served
with MAVProxy's corner offsets instead (:attr:`GridBlock.aligned` False).
Float32 rounding of ArduPilot's arithmetic (<= 1 cm over a degree) is not emulated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.errors import ConfigurationError, OutsideCoverageError
from terrafollow.geodesy import GEOD, check_lat_lon

MAVLINK_SIZE = 4                 # points per side of a TERRAIN_DATA block
BLOCK_MUL_X = 7                  # blocks per grid, north
BLOCK_MUL_Y = 8                  # blocks per grid, east
GRID_SIZE_X = MAVLINK_SIZE * BLOCK_MUL_X          # 28 points north
GRID_SIZE_Y = MAVLINK_SIZE * BLOCK_MUL_Y          # 32 points east
GRID_STRIDE_X = (BLOCK_MUL_X - 1) * MAVLINK_SIZE  # 24: grids overlap by one row
GRID_STRIDE_Y = (BLOCK_MUL_Y - 1) * MAVLINK_SIZE  # 28: and by one column
BLOCKS_PER_GRID = BLOCK_MUL_X * BLOCK_MUL_Y       # 56
FULL_MASK = (1 << BLOCKS_PER_GRID) - 1
LOCATION_SCALING_FACTOR = 0.011131884502145034     # metres per 1e-7 degree at the equator
LOCATION_SCALING_FACTOR_INV = 89.83204953368922
_E7 = 10_000_000
_CORNER_TOLERANCE_E7 = 2         # ArduPilot accepts a 2 cm corner mismatch (TERRAIN_MARGIN default)


def longitude_scale(lat_e7: ArrayLike) -> NDArray[np.float64]:
    """``Location::longitude_scale``: cos(lat), at least 0.01; lat in 1e-7 degrees."""
    return np.maximum(np.cos(np.asarray(lat_e7, float) * (1e-7 * math.pi / 180.0)), 0.01)


def offset_latlng(lat_e7: int, lon_e7: int, north_m: float, east_m: float) -> tuple[int, int]:
    """``Location::offset_latlng`` (4.1+): move an int32 1e-7-degree position by metres north and east."""
    dlat = int(north_m * LOCATION_SCALING_FACTOR_INV)
    dlng = int((east_m * LOCATION_SCALING_FACTOR_INV) / float(longitude_scale(lat_e7 + int(dlat / 2))))
    return lat_e7 + dlat, lon_e7 + dlng


def distance_ne_m(lat1_e7: ArrayLike, lon1_e7: ArrayLike, lat2_e7: ArrayLike,
                  lon2_e7: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``Location::get_distance_NE`` from point 1 to point 2 (1e-7 degrees; may be fractional), metres."""
    la1, lo1, la2, lo2 = (np.asarray(v, float) for v in (lat1_e7, lon1_e7, lat2_e7, lon2_e7))
    return (la2 - la1) * LOCATION_SCALING_FACTOR, (lo2 - lo1) * LOCATION_SCALING_FACTOR * longitude_scale((la1 + la2) / 2)


def degree_reference(lat_e7: int, lon_e7: int) -> tuple[int, int]:
    """Whole degrees (floor) of a position, as ``calculate_grid_info``'s lat_degrees / lon_degrees."""
    return lat_e7 // _E7, lon_e7 // _E7


def check_spacing(spacing_m: int) -> int:
    """TERRAIN_SPACING as ArduPilot stores it (int16 metres > 0)."""
    if not isinstance(spacing_m, (int, np.integer)) or not 0 < int(spacing_m) <= 32767:
        raise ConfigurationError(f"terrain grid spacing must be a whole number of metres in 1..32767, got {spacing_m!r}")
    return int(spacing_m)


def grid_bitnum(idx_x: int, idx_y: int) -> int:
    """``AP_Terrain::grid_bitnum``: the 4x4 block (0..55) holding grid point (idx_x north, idx_y east)."""
    return idx_y // MAVLINK_SIZE + BLOCK_MUL_Y * (idx_x // MAVLINK_SIZE)


def gridbit_origin(gridbit: int) -> tuple[int, int]:
    """Grid indices (north, east) of a block's south-west point, as ``handle_terrain_data``."""
    if not 0 <= gridbit < BLOCKS_PER_GRID:
        raise ValueError(f"gridbit {gridbit} is not in 0..{BLOCKS_PER_GRID - 1}")
    return (gridbit // BLOCK_MUL_Y) * MAVLINK_SIZE, (gridbit % BLOCK_MUL_Y) * MAVLINK_SIZE


@dataclass(frozen=True)
class GridBlock:
    """One 28 x 32 AP_Terrain grid, named as TERRAIN_REQUEST names it: south-west corner and spacing.

    ``ref_lat_e7``, ``ref_lon_e7``: its degree reference; ``grid_idx_x``, ``grid_idx_y``: its index
    north and east of the reference; ``aligned``: the corner is where ArduPilot 4.1+ computes it
    (False: points are offset from the corner with ``offset_latlng``, as MAVProxy and ``terrain_gen.py`` do).
    """

    lat_e7: int
    lon_e7: int
    spacing_m: int
    ref_lat_e7: int
    ref_lon_e7: int
    grid_idx_x: int
    grid_idx_y: int
    aligned: bool

    @classmethod
    def at(cls, ref_lat_deg: int, ref_lon_deg: int, grid_idx_x: int, grid_idx_y: int, spacing_m: int) -> "GridBlock":
        """The grid ``calculate_grid_info`` makes for these indices north/east of a degree reference."""
        s = check_spacing(spacing_m)
        ref_lat, ref_lon = ref_lat_deg * _E7, ref_lon_deg * _E7
        lat, lon = offset_latlng(ref_lat, ref_lon, grid_idx_x * GRID_STRIDE_X * float(s), grid_idx_y * GRID_STRIDE_Y * float(s))
        return cls(lat, lon, s, ref_lat, ref_lon, grid_idx_x, grid_idx_y, True)

    @classmethod
    def from_corner(cls, lat_e7: int, lon_e7: int, spacing_m: int) -> "GridBlock":
        """The grid a TERRAIN_REQUEST / TERRAIN_DATA corner names."""
        s = check_spacing(spacing_m)
        ref_lat_deg, ref_lon_deg = degree_reference(int(lat_e7), int(lon_e7))
        north, east = distance_ne_m(ref_lat_deg * _E7, ref_lon_deg * _E7, lat_e7, lon_e7)
        gx = int(round(float(north) / (GRID_STRIDE_X * s)))
        gy = int(round(float(east) / (GRID_STRIDE_Y * s)))
        block = cls.at(ref_lat_deg, ref_lon_deg, gx, gy, s)
        aligned = abs(block.lat_e7 - lat_e7) <= _CORNER_TOLERANCE_E7 and abs(block.lon_e7 - lon_e7) <= _CORNER_TOLERANCE_E7
        return cls(int(lat_e7), int(lon_e7), s, block.ref_lat_e7, block.ref_lon_e7, gx, gy, aligned)

    @property
    def key(self) -> tuple[int, int, int]:
        """(lat_e7, lon_e7, spacing_m): how the autopilot matches TERRAIN_DATA to its cached grid."""
        return self.lat_e7, self.lon_e7, self.spacing_m

    def point_latlon(self, idx_x: ArrayLike, idx_y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """WGS84 degrees of grid points (idx_x north 0..27, idx_y east 0..31): where the autopilot uses them."""
        ix = np.asarray(idx_x, float)
        iy = np.asarray(idx_y, float)
        s = float(self.spacing_m)
        if not self.aligned:
            lat0, lon0 = float(self.lat_e7), float(self.lon_e7)
            dlat = np.trunc(ix * s * LOCATION_SCALING_FACTOR_INV)
            lon = lon0 + (iy * s * LOCATION_SCALING_FACTOR_INV) / longitude_scale(lat0 + np.trunc(dlat / 2))
            return (lat0 + dlat) * 1e-7, lon * 1e-7
        return node_latlon(self.ref_lat_e7, self.ref_lon_e7, self.grid_idx_x * GRID_STRIDE_X + ix,
                           self.grid_idx_y * GRID_STRIDE_Y + iy, s)


def node_latlon(ref_lat_e7: int, ref_lon_e7: int, node_x: ArrayLike, node_y: ArrayLike,
                spacing_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """WGS84 degrees of the grid node ``node_x`` spacings north, ``node_y`` east of a degree reference,
    in ``get_distance_NE``'s metric (the inverse of ``calculate_grid_info`` at frac 0)."""
    north = np.asarray(node_x, float) * spacing_m
    east = np.asarray(node_y, float) * spacing_m
    lat = ref_lat_e7 + north * LOCATION_SCALING_FACTOR_INV
    lon = ref_lon_e7 + east / (LOCATION_SCALING_FACTOR * longitude_scale((ref_lat_e7 + lat) / 2))
    return lat * 1e-7, lon * 1e-7


@dataclass(frozen=True)
class GridPosition:
    """``calculate_grid_info`` for locations (arrays): the grid, the cell (idx north, east) and the fractions."""

    ref_lat_e7: NDArray[np.int64]
    ref_lon_e7: NDArray[np.int64]
    node_x: NDArray[np.int64]      # cell's south-west node, spacings north of the degree reference
    node_y: NDArray[np.int64]
    frac_x: NDArray[np.float64]
    frac_y: NDArray[np.float64]
    spacing_m: int

    def block(self, i: int = 0) -> GridBlock:
        """The grid that holds location ``i``."""
        return GridBlock.at(int(self.ref_lat_e7[i]) // _E7, int(self.ref_lon_e7[i]) // _E7,
                            int(self.node_x[i]) // GRID_STRIDE_X, int(self.node_y[i]) // GRID_STRIDE_Y, self.spacing_m)


def grid_position(lat_deg: ArrayLike, lon_deg: ArrayLike, spacing_m: int) -> GridPosition:
    """``AP_Terrain::calculate_grid_info`` for WGS84 points (any shape, flattened)."""
    s = check_spacing(spacing_m)
    lat, lon = check_lat_lon(lat_deg, lon_deg)
    lat_e7 = np.round(np.ravel(lat) * 1e7).astype(np.int64)
    lon_e7 = np.round(np.ravel(lon) * 1e7).astype(np.int64)
    ref_lat = (lat_e7 // _E7) * _E7
    ref_lon = (lon_e7 // _E7) * _E7
    north, east = distance_ne_m(ref_lat, ref_lon, lat_e7, lon_e7)
    node_x = np.floor(north / s).astype(np.int64)
    node_y = np.floor(east / s).astype(np.int64)
    return GridPosition(ref_lat, ref_lon, node_x, node_y, north / s - node_x, east / s - node_y, s)


HeightSampler = Callable[[NDArray[np.float64], NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.bool_]]]
"""``sample(lat_deg, lon_deg) -> (heights_m, valid)``: heights in the datum the autopilot expects."""


def dem_sampler(terrain) -> HeightSampler:
    """A :class:`~terrafollow.terrain.Terrain`'s own bilinear heights (its vertical datum) as a sampler.

    What terrafollow's planner and AUTO model use for ArduPilot's grid: AUTO flies the difference of
    the grid between the vehicle and home (``AP_Terrain::height_above_terrain``), which a datum offset
    that varies as slowly as a geoid does not change; the terrain service sends EGM96 heights
    (:func:`terrafollow.terrain.egm96.ardupilot_sampler`)."""
    def sample(lat_deg: NDArray[np.float64], lon_deg: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        h, ok = terrain.heights_m(lat_deg, lon_deg, with_mask=True)
        return np.asarray(h, float), np.asarray(ok, bool)
    return sample


def to_int16_m(heights_m: ArrayLike) -> NDArray[np.int16]:
    """Heights as TERRAIN_DATA carries them: whole metres, rounded to nearest (MAVProxy truncates)."""
    return np.clip(np.rint(np.asarray(heights_m, float)), -32768, 32767).astype(np.int16)


def grid_heights_m(sample: HeightSampler, lat_deg: ArrayLike, lon_deg: ArrayLike,
                   spacing_m: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """What ``AP_Terrain::height_amsl`` returns at each point once its grid is filled from ``sample``:
    bilinear between the four surrounding grid points' whole-metre heights. (heights, valid), flat."""
    pos = grid_position(lat_deg, lon_deg, spacing_m)
    corners = [(0, 0), (0, 1), (1, 0), (1, 1)]
    la, lo = [], []
    for dx, dy in corners:
        a, b = node_latlon(pos.ref_lat_e7, pos.ref_lon_e7, pos.node_x + dx, pos.node_y + dy, float(pos.spacing_m))
        la.append(a)
        lo.append(b)
    h, ok = sample(np.concatenate(la), np.concatenate(lo))
    n = pos.node_x.size
    h = to_int16_m(np.where(ok, h, 0.0)).astype(float).reshape(4, n)
    ok = np.asarray(ok).reshape(4, n).all(axis=0)
    fx, fy = pos.frac_x, pos.frac_y
    west = (1 - fx) * h[0] + fx * h[2]
    east = (1 - fx) * h[1] + fx * h[3]
    return np.where(ok, (1 - fy) * west + fy * east, np.nan), ok


def flown_height_m(sample: HeightSampler, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_above_terrain_m: ArrayLike,
                   spacing_m: int, home: tuple[float, float, float]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The altitude ArduCopter's AUTO targets at points for terrain-frame altitudes (flat arrays, the datum
    of ``home``'s altitude): home altitude + altitude above terrain + grid(point) - grid(home).

    AC_WPNav adds ``get_terrain_offset`` (from ``AP_Terrain::height_above_terrain``: the relative-to-home
    altitude minus the grid's rise from home to the vehicle) to the terrain-frame leg, so the grid
    counts only as a difference from home, and home (``home`` = lat, lon and the altitude the vehicle
    armed at, the ground there) is where the autopilot's terrain meets the real ground. (heights, valid)."""
    lat = np.ravel(np.asarray(lat_deg, float))
    lon = np.ravel(np.asarray(lon_deg, float))
    grid, ok = grid_heights_m(sample, np.append(lat, home[0]), np.append(lon, home[1]), spacing_m)
    alt = np.broadcast_to(np.asarray(alt_above_terrain_m, float), lat.shape)
    return home[2] + alt + grid[:-1] - grid[-1], ok[:-1] & ok[-1]


class GridOffset:
    """The terrain offset ArduCopter's AUTO adds to terrain-frame altitudes, at local points:
    ``home altitude + grid(point) - grid(home)`` (see :func:`flown_height_m`), for the AUTO model.

    ``to_geodetic(east, north) -> (lat, lon)`` places local points; ``home`` = (lat, lon, altitude).
    Each grid cell's four whole-metre heights are sampled once; a call is scalar arithmetic (the
    model asks every physics step). ``__call__`` returns None where the grid points are off the DEM.
    """

    def __init__(self, sample: HeightSampler, spacing_m: int, home: tuple[float, float, float],
                 to_geodetic: Callable[[float, float], tuple[float, float]]) -> None:
        self.sample, self.spacing_m, self.to_geodetic = sample, check_spacing(spacing_m), to_geodetic
        self._cells: dict[tuple[int, int, int, int], NDArray[np.float64] | None] = {}
        home_grid = self.grid_m(home[0], home[1])
        if home_grid is None:
            raise OutsideCoverageError(f"home (lat {home[0]:.6f}, lon {home[1]:.6f}): ArduPilot's grid points around it "
                                       "are off the DEM", home[0], home[1])
        self.base_m = home[2] - home_grid

    def grid_m(self, lat_deg: float, lon_deg: float) -> float | None:
        """``AP_Terrain::height_amsl`` at a point (scalar ``calculate_grid_info`` and bilinear)."""
        s = self.spacing_m
        lat_e7, lon_e7 = round(lat_deg * 1e7), round(lon_deg * 1e7)
        ref_lat, ref_lon = (lat_e7 // _E7) * _E7, (lon_e7 // _E7) * _E7
        north = (lat_e7 - ref_lat) * LOCATION_SCALING_FACTOR
        east = (lon_e7 - ref_lon) * LOCATION_SCALING_FACTOR * max(math.cos((ref_lat + lat_e7) * 0.5e-7 * math.pi / 180.0), 0.01)
        nx, ny = math.floor(north / s), math.floor(east / s)
        key = (ref_lat, ref_lon, nx, ny)
        if key not in self._cells:
            la, lo = node_latlon(ref_lat, ref_lon, nx + np.array([0, 0, 1, 1]), ny + np.array([0, 1, 0, 1]), float(s))
            h, ok = self.sample(la, lo)
            self._cells[key] = to_int16_m(h).astype(float) if np.all(ok) else None
        h = self._cells[key]
        if h is None:
            return None
        fx, fy = north / s - nx, east / s - ny
        return (1 - fy) * ((1 - fx) * h[0] + fx * h[2]) + fy * ((1 - fx) * h[1] + fx * h[3])

    def __call__(self, east_m: float, north_m: float) -> float | None:
        lat, lon = self.to_geodetic(east_m, north_m)
        grid = self.grid_m(float(lat), float(lon))
        return None if grid is None else self.base_m + grid


@dataclass(frozen=True)
class RidgePoint:
    """A terrain-frame waypoint needed where ArduPilot's grid would cut a ridge.

    ``route_index``: None for a new waypoint, inserted on leg ``leg`` (between route points leg and
    leg + 1); else the route point whose terrain-frame altitude must be raised. ``along_m``: distance
    along the route; ``dem_m``, ``grid_m``: DEM height and the autopilot's grid height there (m, the
    datum of ``sample``); ``alt_terrain_m``: the terrain-frame altitude to give it: AGL + the shortfall
    there (AGL alone for a point that only ends a correction).
    """

    leg: int
    route_index: int | None
    lat_deg: float
    lon_deg: float
    along_m: float
    dem_m: float
    grid_m: float
    alt_terrain_m: float


def ridge_points(sample: HeightSampler, lat_deg: ArrayLike, lon_deg: ArrayLike, agl_m: float, spacing_m: int,
                 threshold_m: float = 5.0, step_m: float = 5.0) -> list[RidgePoint]:
    """The waypoints a terrain-frame (MAV_FRAME_GLOBAL_TERRAIN_ALT) route needs so that, flown on
    ArduPilot's grid, it is never more than ``threshold_m`` lower above the DEM than ``agl_m``.

    ArduPilot flies (its grid height) + (terrain-relative altitude interpolated between waypoints).
    Where the DEM rises above the grid's bilinear surface between grid points (a ridge narrower than
    ``spacing_m``) it flies lower than wanted by shortfall(s) = max(0, DEM(s) - grid(s)). The route is
    sampled every ``step_m``; route points start with no correction; while some sample's shortfall
    differs from the correction interpolated between the current waypoints by more than
    ``threshold_m`` (too low over a ridge, or raised too far beside one), the worst sample gets its
    shortfall as correction (a new waypoint, or a raised route point when it is one): a
    Douglas-Peucker-style refinement that adds points only around the ridges the grid cuts. The
    route then flies within ``threshold_m`` of ``agl_m`` above the DEM wherever the grid is below
    the DEM, and higher where the grid is above it (valleys narrower than the spacing), as before.
    Raises OutsideCoverageError where the DEM or the grid points around the route are not covered.
    """
    s = check_spacing(spacing_m)
    if not (math.isfinite(threshold_m) and threshold_m > 0 and math.isfinite(step_m) and step_m > 0):
        raise ConfigurationError(f"ridge threshold and sampling step must be > 0 m, got {threshold_m!r}, {step_m!r}")
    lat, lon = check_lat_lon(lat_deg, lon_deg)
    lat, lon = np.ravel(lat), np.ravel(lon)
    if lat.size < 2:
        return []
    s_lat, s_lon, s_along, s_leg, vertices = _densify(lat, lon, step_m)
    dem, ok_dem = sample(s_lat, s_lon)
    grid, ok_grid = grid_heights_m(sample, s_lat, s_lon, s)
    bad = ~(np.asarray(ok_dem, bool) & ok_grid)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise OutsideCoverageError(f"route point at {s_along[i]:.0f} m (lat {s_lat[i]:.6f}, lon {s_lon[i]:.6f}): the DEM "
                                   "does not cover it or ArduPilot's grid points around it", float(s_lat[i]), float(s_lon[i]))
    shortfall = np.maximum(np.asarray(dem, float) - grid, 0.0)
    correction = {int(v): 0.0 for v in vertices}
    while True:
        knots = np.array(sorted(correction))
        excess = np.abs(shortfall - np.interp(s_along, s_along[knots], [correction[k] for k in knots]))
        worst = int(np.argmax(excess))
        if excess[worst] <= threshold_m:
            break
        correction[worst] = float(shortfall[worst])
    route_index = {int(v): i for i, v in enumerate(vertices)}
    return [RidgePoint(int(s_leg[i]), route_index.get(i), float(s_lat[i]), float(s_lon[i]), float(s_along[i]),
                       float(dem[i]), float(grid[i]), float(agl_m + c))
            for i, c in sorted(correction.items()) if i not in route_index or c > 0.0]


@dataclass(frozen=True)
class TerrainFramePoint:
    """One waypoint of a terrain-frame route: WGS84 degrees, the terrain-frame altitude (m above
    ArduPilot's grid), and where it comes from (``route point N`` or ``ridge on leg N``)."""

    lat_deg: float
    lon_deg: float
    alt_terrain_m: float
    source: str


def terrain_frame_route(sample: HeightSampler, lat_deg: ArrayLike, lon_deg: ArrayLike, agl_m: float, spacing_m: int,
                        threshold_m: float = 5.0, step_m: float = 5.0) -> list[TerrainFramePoint]:
    """The route as MAV_FRAME_GLOBAL_TERRAIN_ALT waypoints for ArduPilot's grid of ``spacing_m``: its own
    points at ``agl_m`` (raised where :func:`ridge_points` says) with the ridge points inserted, in order
    along the route, for ``plan --frame terrain`` to write as frame 10 NAV_WAYPOINTs."""
    lat, lon = check_lat_lon(lat_deg, lon_deg)
    lat, lon = np.ravel(lat), np.ravel(lon)
    extra = ridge_points(sample, lat, lon, agl_m, spacing_m, threshold_m, step_m)
    raised = {p.route_index: p.alt_terrain_m for p in extra if p.route_index is not None}
    inserted: dict[int, list[RidgePoint]] = {}
    for p in extra:
        if p.route_index is None:
            inserted.setdefault(p.leg, []).append(p)
    out: list[TerrainFramePoint] = []
    for i in range(lat.size):
        out.append(TerrainFramePoint(float(lat[i]), float(lon[i]), raised.get(i, float(agl_m)), f"route point {i + 1}"))
        for p in sorted(inserted.get(i, []), key=lambda q: q.along_m):
            out.append(TerrainFramePoint(p.lat_deg, p.lon_deg, p.alt_terrain_m, f"ridge on leg {i + 1}"))
    return out


def _densify(lat: NDArray[np.float64], lon: NDArray[np.float64], step_m: float):
    """Points every ~``step_m`` along the geodesic legs, with the route's own vertices included."""
    la, lo, along, leg, vertex = [], [], [], [], []
    total = 0.0
    for i in range(lat.size - 1):
        _, _, d = GEOD.inv(lon[i], lat[i], lon[i + 1], lat[i + 1])
        n = max(1, int(math.ceil(d / step_m)))
        if n > 1:
            pts = GEOD.npts(lon[i], lat[i], lon[i + 1], lat[i + 1], n - 1)
            seg_lon = [lon[i]] + [p[0] for p in pts]
            seg_lat = [lat[i]] + [p[1] for p in pts]
        else:
            seg_lon, seg_lat = [lon[i]], [lat[i]]
        vertex.append(len(la))
        la += seg_lat
        lo += seg_lon
        along += list(total + d * np.arange(n) / n)
        leg += [i] * n
        total += d
    vertex.append(len(la))
    la.append(lat[-1])
    lo.append(lon[-1])
    along.append(total)
    leg.append(lat.size - 2)
    return np.array(la), np.array(lo), np.array(along), np.array(leg), np.array(vertex)
