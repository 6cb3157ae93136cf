"""The autopilot's side of the terrain protocol, as AP_Terrain does it, for the emulator.

Followed: ``libraries/AP_Terrain/TerrainGCS.cpp`` (``send_request``: always a TERRAIN_REPORT; at most
one TERRAIN_REQUEST per 2 s, for the first grid with missing blocks among: the vehicle's own grid,
the grids 0.7 grid-sizes away in the 3 x 3 around it, any cached grid (e.g. from the mission), the own
grid again; ``request_missing`` asks for every missing block of that grid in one mask;
``get_statistics``; ``handle_terrain_data``; ``handle_terrain_check``), ``TerrainMission.cpp``
(``update_mission_data``: once nothing is pending, each NAV_WAYPOINT's own point and four points
10 grid spacings away at 45/135/225/315 deg are looked up, which creates their grids in the cache),
``AP_Terrain.cpp`` (``height_amsl`` bilinear; 12 grids in the LRU cache, ``TERRAIN_GRID_BLOCK_CACHE_SIZE``).
The SD card is modelled as a store every grid is written through to and read back from at once
(ArduPilot's disk IO has a DISKWAIT state, which only delays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from terrafollow.link.mav import mavlink
from terrafollow.terrain.ap_grid import (BLOCKS_PER_GRID, FULL_MASK, GRID_SIZE_X, GRID_SIZE_Y, MAVLINK_SIZE, GridBlock,
                                         check_spacing, grid_bitnum, grid_position, gridbit_origin, offset_latlng)

CACHE_SIZE = 12                 # TERRAIN_GRID_BLOCK_CACHE_SIZE
REQUEST_INTERVAL_S = 2.0        # send_request: "did we request recently?"
MISSION_POINT_DISTANCE = 10     # update_mission_data: 10 grid spacings around each waypoint
_GRID_SIZE_KM_FACTOR = 0.7      # send_request: neighbours at 0.7 grid sizes


@dataclass
class _CachedGrid:
    block: GridBlock
    bitmap: int = 0
    heights: np.ndarray = field(default_factory=lambda: np.zeros((GRID_SIZE_X, GRID_SIZE_Y), np.int16))
    last_access_s: float = 0.0


class ApTerrain:
    """AP_Terrain for one link: feed it the vehicle position at the stream rate (:meth:`tick`) and the
    TERRAIN_DATA / TERRAIN_CHECK it receives (:meth:`handle`); both return the messages to send."""

    def __init__(self, spacing_m: int = 100, cache_size: int = CACHE_SIZE) -> None:
        self.spacing_m = check_spacing(spacing_m)
        self.cache_size = int(cache_size)
        self._cache: dict[tuple[int, int, int], _CachedGrid] = {}
        self._disk: dict[tuple[int, int, int], _CachedGrid] = {}
        self._last_request_s = -math.inf
        self._now = 0.0
        self.home: tuple[float, float] | None = None
        self.mission: list[tuple[float, float]] = []
        self._next_mission = 0
        self._next_mission_pos = 0
        self.requests_sent = 0
        self.data_received = 0
        self.data_ignored = 0

    # ------------------------------------------------------------------ grid cache
    def _find(self, lat_deg: float, lon_deg: float) -> tuple[_CachedGrid, int, int, float, float]:
        """``calculate_grid_info`` + ``find_grid_cache``: the grid (created if absent) and the cell."""
        pos = grid_position(lat_deg, lon_deg, self.spacing_m)
        block = pos.block(0)
        grid = self._cache.get(block.key)
        if grid is None:
            if len(self._cache) >= self.cache_size:
                oldest = min(self._cache, key=lambda k: self._cache[k].last_access_s)
                del self._cache[oldest]
            grid = self._disk.get(block.key) or _CachedGrid(block)
            self._cache[block.key] = grid
        grid.last_access_s = self._now
        ix = int(pos.node_x[0]) - block.grid_idx_x * 24
        iy = int(pos.node_y[0]) - block.grid_idx_y * 28
        return grid, ix, iy, float(pos.frac_x[0]), float(pos.frac_y[0])

    def height_amsl(self, lat_deg: float, lon_deg: float) -> float | None:
        """``AP_Terrain::height_amsl``: bilinear in the loaded grid, None while its blocks are missing."""
        grid, ix, iy, fx, fy = self._find(lat_deg, lon_deg)
        for dx, dy in ((0, 0), (0, 1), (1, 0), (1, 1)):
            if not grid.bitmap >> grid_bitnum(ix + dx, iy + dy) & 1:
                return None
        h = grid.heights.astype(float)
        west = (1 - fx) * h[ix, iy] + fx * h[ix + 1, iy]
        east = (1 - fx) * h[ix, iy + 1] + fx * h[ix + 1, iy + 1]
        return (1 - fy) * west + fy * east

    def statistics(self) -> tuple[int, int]:
        """``get_statistics``: (pending, loaded) blocks over the cached grids."""
        loaded = sum(bin(g.bitmap).count("1") for g in self._cache.values())
        return BLOCKS_PER_GRID * len(self._cache) - loaded, loaded

    # ------------------------------------------------------------------ periodic
    def update(self, now_s: float, lat_deg: float, lon_deg: float) -> None:
        """``AP_Terrain::update`` (1 Hz): home and current position looked up, mission terrain checked."""
        self._now = now_s
        if self.home is not None:
            self.height_amsl(*self.home)
        self.height_amsl(lat_deg, lon_deg)
        self._update_mission()

    def request(self, now_s: float, lat_deg: float, lon_deg: float, mav: mavlink.MAVLink) -> mavlink.MAVLink_message | None:
        """``send_request``'s TERRAIN_REQUEST, or None (asked less than 2 s ago, or nothing missing)."""
        self._now = now_s
        if now_s - self._last_request_s < REQUEST_INTERVAL_S:
            return None
        request = self._next_request(lat_deg, lon_deg)
        if request is None:
            return None
        block, mask = request
        self._last_request_s = now_s
        self.requests_sent += 1
        return mav.terrain_request_encode(block.lat_e7, block.lon_e7, block.spacing_m, mask)

    def tick(self, now_s: float, lat_deg: float, lon_deg: float, mav: mavlink.MAVLink,
             current_height_m: float = 0.0) -> list[mavlink.MAVLink_message]:
        """One 1 Hz slot: ``update``, a TERRAIN_REPORT and the TERRAIN_REQUEST if one is due (what a 4.0
        firmware's MSG_TERRAIN slot sends); ``current_height_m``: the vehicle's height above home."""
        self.update(now_s, lat_deg, lon_deg)
        out = [self.report(mav, lat_deg, lon_deg, current_height_m)]
        request = self.request(now_s, lat_deg, lon_deg, mav)
        return out if request is None else out + [request]

    def _missing(self, grid: _CachedGrid) -> int:
        return FULL_MASK & ~grid.bitmap

    def _next_request(self, lat_deg: float, lon_deg: float) -> tuple[GridBlock, int] | None:
        own = self._find(lat_deg, lon_deg)[0]
        if self._missing(own):
            return own.block, self._missing(own)
        lat_e7, lon_e7 = int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7))
        for x in (-1, 0, 1):
            for y in (-1, 0, 1):
                la, lo = offset_latlng(lat_e7, lon_e7, x * GRID_SIZE_X * _GRID_SIZE_KM_FACTOR * self.spacing_m,
                                       y * GRID_SIZE_Y * _GRID_SIZE_KM_FACTOR * self.spacing_m)
                g = self._find(la * 1e-7, lo * 1e-7)[0]
                if self._missing(g):
                    return g.block, self._missing(g)
        for g in list(self._cache.values()):
            if self._missing(g):
                return g.block, self._missing(g)
        return None

    def _update_mission(self) -> None:
        if self.statistics()[0] > 0:
            return
        for _ in range(20):
            if self._next_mission >= len(self.mission):
                return
            lat, lon = self.mission[self._next_mission]
            if self._next_mission_pos != 4:
                bearing = math.radians(45 + 90 * self._next_mission_pos)
                d = self.spacing_m * MISSION_POINT_DISTANCE
                la, lo = offset_latlng(int(round(lat * 1e7)), int(round(lon * 1e7)), math.cos(bearing) * d,
                                       math.sin(bearing) * d)
                lat, lon = la * 1e-7, lo * 1e-7
            if self.height_amsl(lat, lon) is None:
                return
            self._next_mission_pos += 1
            if self._next_mission_pos == 5:
                self._next_mission += 1
                self._next_mission_pos = 0

    def set_mission(self, points: list[tuple[float, float]]) -> None:
        """The NAV_WAYPOINT positions (WGS84 degrees) of a new mission; checking restarts (``last_change_time_ms``)."""
        self.mission = list(points)
        self._next_mission = 0
        self._next_mission_pos = 0

    @property
    def mission_checked(self) -> bool:
        """Every mission waypoint's terrain has been found (``next_mission_index`` back to 0)."""
        return self._next_mission >= len(self.mission)

    # ------------------------------------------------------------------ messages
    def report(self, mav: mavlink.MAVLink, lat_deg: float, lon_deg: float,
               current_height_m: float = 0.0) -> mavlink.MAVLink_message:
        """``send_terrain_report``: spacing 0 and heights 0 while the point or home has no data."""
        pending, loaded = self.statistics()
        here = self.height_amsl(lat_deg, lon_deg)
        home = self.height_amsl(*self.home) if self.home is not None else here
        if here is None or home is None:
            spacing, terrain, current = 0, 0.0, 0.0
        else:
            spacing, terrain, current = self.spacing_m, here, current_height_m + home - here
        return mav.terrain_report_encode(int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), spacing, terrain, current,
                                         pending, loaded)

    def handle(self, msg: mavlink.MAVLink_message, mav: mavlink.MAVLink, lat_deg: float, lon_deg: float,
               current_height_m: float = 0.0) -> list[mavlink.MAVLink_message]:
        """TERRAIN_DATA fills a cached grid (ignored for a grid not in the cache, as ArduPilot does);
        TERRAIN_CHECK is answered with a TERRAIN_REPORT for the point asked about."""
        kind = msg.get_type()
        if kind == "TERRAIN_DATA":
            grid = self._cache.get((int(msg.lat), int(msg.lon), int(msg.grid_spacing)))
            if grid is None or msg.grid_spacing != self.spacing_m or not 0 <= msg.gridbit < BLOCKS_PER_GRID:
                self.data_ignored += 1
                return []
            x0, y0 = gridbit_origin(int(msg.gridbit))
            grid.heights[x0:x0 + MAVLINK_SIZE, y0:y0 + MAVLINK_SIZE] = np.asarray(msg.data, np.int16).reshape(MAVLINK_SIZE, MAVLINK_SIZE)
            grid.bitmap |= 1 << int(msg.gridbit)
            self._disk[grid.block.key] = grid
            self.data_received += 1
            return []
        if kind == "TERRAIN_CHECK":
            report = self.report(mav, msg.lat * 1e-7, msg.lon * 1e-7, current_height_m)
            report.lat, report.lon = int(msg.lat), int(msg.lon)
            return [report]
        return []
