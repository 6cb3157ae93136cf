"""Compiled terrain sampling in a local frame: the simulator's ground query, the same heights as the reference.

:meth:`Terrain.compiled_ground` gives a :class:`CompiledGround`: ``ground(east_m, north_m) ->
(heights_m, valid)`` like :meth:`Terrain.local_ground`, in one numba call
(``terrain.kernels.sample``): the frame's inverse transverse Mercator and each DEM's own
projection in PROJ's arithmetic, then the bilinear over DEM blocks registered from the terrain's
block reads. It agrees with :meth:`Terrain.heights_local_m` (the reference, PROJ + NumPy) to the
last bit, which tests/test_terrain_sampler.py holds on the shared DEMs:

- a pipeline PROJ builds that the kernels do not know (another projection, a datum shift) keeps
  PROJ for that DEM's coordinates, and so does one whose kernel result differs from PROJ's on
  check points spread over the DEM (another PROJ version's arithmetic);
- a point whose quad of cells straddles tiles, touches a no-data cell, or lies outside every
  registered block when the block cannot be registered, is answered by the reference itself:
  outside coverage and voids come out exactly as the reference has them (NaN, not valid).

Blocks are copied from the terrain's block cache when first needed (the DEM's values, never
resampled) and kept up to the terrain's ``cache_bytes``; beyond it the table starts again.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

from terrafollow.terrain import kernels

if TYPE_CHECKING:
    from terrafollow.geodesy import LocalFrame
    from terrafollow.terrain.mosaic import Grid
    from terrafollow.terrain.terrain import Terrain

# (semi-major axis m, inverse flattening) of the ellipsoids PROJ names in a UTM step: WGS 84, GRS 1980
# (ETRS89, NAD83), International 1924 (ED50)
_ELLIPSOID_RF = {"WGS84": (6378137.0, 298.257223563), "GRS80": (6378137.0, 298.257222101), "intl": (6378388.0, 297.0)}
_NUM = r"(-?[0-9.]+(?:e[-+]?[0-9]+)?)"
_FRAME = re.compile(rf"^proj=pipeline step inv proj=tmerc lat_0={_NUM} lon_0={_NUM} k=1 x_0=0 y_0=0 ellps=WGS84 ")
_TO_DEGREES = "step proj=unitconvert xy_in=rad xy_out=deg"
_TO_UTM = re.compile(r"^step proj=utm zone=([0-9]+)( south)? ellps=(WGS84|GRS80|intl)$")
_CHECK_POINTS = 9   # per side of the grid of check points over a DEM


def _es(rf: float) -> float:
    """Squared eccentricity from the inverse flattening, as PROJ's ellipsoid setup computes it."""
    f = 1 / rf
    return 2 * f - f * f


def _deg_to_rad(text: str) -> float:
    """An angle of a PROJ string in radians, as PROJ parses it (decimal degrees times DEG_TO_RAD)."""
    return float(text) * kernels.DEG_TO_RAD


def frame_params(tr: Transformer) -> tuple[NDArray[np.float64], str] | None:
    """The frame's inverse transverse Mercator of a frame -> DEM pipeline, and the rest of it; None if unknown."""
    definition = " ".join(tr.definition.split())
    m = _FRAME.match(definition)
    if m is None:
        return None
    a, rf = _ELLIPSOID_RF["WGS84"]
    params = kernels.etmerc_params(_es(rf), 1.0, _deg_to_rad(m.group(1)), _deg_to_rad(m.group(2)), 0.0, 0.0, a)
    return params, definition[m.end():]


def native_params(rest: str) -> tuple[int, NDArray[np.float64]] | None:
    """(kind, parameters) of the DEM side of a pipeline: degrees, or a UTM zone on one of ``_ELLIPSOID_RF``."""
    if rest == _TO_DEGREES:
        return kernels.GEOGRAPHIC, np.zeros(kernels.TMERC_SIZE)
    m = _TO_UTM.match(rest)
    if m is None or not 1 <= int(m.group(1)) <= 60:
        return None
    zone = int(m.group(1)) - 1
    a, rf = _ELLIPSOID_RF[m.group(3)]
    lam0 = (zone + .5) * math.pi / 30. - math.pi
    return kernels.TMERC, kernels.etmerc_params(_es(rf), 0.9996, 0.0, lam0, 500000., 10000000. if m.group(2) else 0., a)


def _agrees(tr: Transformer, frame_p: NDArray[np.float64], kind: int, params: NDArray[np.float64], frame: LocalFrame,
            grid: Grid) -> bool:
    """Whether the kernels give PROJ's coordinates to the last bit, on points up to 20 km around the frame's
    origin and over the whole DEM."""
    x0, y0, x1, y1 = grid.hull_bounds()
    xs, ys = np.meshgrid(np.linspace(x0, x1, _CHECK_POINTS), np.linspace(y0, y1, _CHECK_POINTS))
    over_dem = Transformer.from_crs(grid.crs, frame.crs, always_xy=True).transform(xs.ravel(), ys.ravel())
    near = np.meshgrid(np.linspace(-2e4, 2e4, 41), np.linspace(-2e4, 2e4, 41))
    east = np.concatenate((np.asarray(over_dem[0], float), near[0].ravel()))
    north = np.concatenate((np.asarray(over_dem[1], float), near[1].ravel()))
    ok = np.isfinite(east) & np.isfinite(north)
    east, north = east[ok], north[ok]
    want_x, want_y = (np.asarray(v, float) for v in tr.transform(east, north))
    got_x, got_y = np.empty_like(east), np.empty_like(east)
    kernels.to_native(frame_p, kind, params, east, north, got_x, got_y)
    return bool(np.array_equal(got_x, want_x, equal_nan=True) and np.array_equal(got_y, want_y, equal_nan=True))


class BlockTable:
    """The terrain's DEM blocks registered for the kernels: one float32 buffer and a table of entries per grid."""

    def __init__(self, grids: list[Grid], max_bytes: int) -> None:
        self._grids = grids
        self._max_bytes = max_bytes
        self.clear()

    def clear(self) -> None:
        self._rows: list[list[int]] = []
        self.entries = np.zeros((0, 9), np.int64)
        self.buf = np.zeros(1, np.float32)
        self._size = 0  # cells of ``buf`` in use

    def register(self, g: int, i0: int, j0: int) -> bool:
        """Register the block holding the quad (i0, j0) of grid g (``Grid._quad_block``, which reads it
        through the cache); False if no single block of the tile with priority holds it."""
        grid = self._grids[g]
        found = grid._quad_block(i0, j0)
        if found is None:
            return False
        blk, r_lo, c_lo = found
        r0, r1, c0, c1 = grid._memo[:4]
        if (self._size + blk.size) * 4 > self._max_bytes:  # float32 cells
            self.clear()
        end = self._size + blk.size
        if end > self.buf.size:  # room for as much again, within the bound
            grown = np.empty(min(max(2 * end, 1 << 16), max(end, self._max_bytes // 4)), np.float32)
            grown[:self._size] = self.buf[:self._size]
            self.buf = grown
        self.buf[self._size:end] = blk.ravel()
        self._rows.append([g, r0, r1, c0, c1, r_lo, c_lo, blk.shape[1], self._size])
        self.entries = np.array(self._rows, np.int64)
        self._size = end
        return True


class CompiledGround:
    """``ground(east_m, north_m) -> (heights_m, valid)`` in ``frame``: :meth:`Terrain.local_ground`'s contract
    and results, in compiled calls."""

    def __init__(self, terrain: Terrain, frame: LocalFrame, blocks: BlockTable) -> None:
        self._terrain, self._frame, self._blocks = terrain, frame, blocks
        trs = terrain._frame_transformers(frame)
        grids = terrain._grids
        self._grid_f = np.array([[*g._inv, g.rows, g.cols, kernels.GIVEN] for g in grids], float)
        self._params = np.zeros((1 + len(grids), kernels.TMERC_SIZE))
        self._proj: list[Transformer | None] = list(trs)
        a, rf = _ELLIPSOID_RF["WGS84"]
        self._params[0] = kernels.etmerc_params(_es(rf), 1.0, _deg_to_rad(f"{frame.origin_lat_deg:.10f}"),
                                                _deg_to_rad(f"{frame.origin_lon_deg:.10f}"), 0.0, 0.0, a)
        for g, (grid, tr) in enumerate(zip(grids, trs)):
            parsed = frame_params(tr)
            native = None if parsed is None else native_params(parsed[1])
            if native is None or not np.array_equal(parsed[0], self._params[0]):
                continue
            if _agrees(tr, self._params[0], *native, frame, grid):
                self._grid_f[g, kernels.G_KIND], self._params[1 + g] = native
                self._proj[g] = None
        self._no_given = np.zeros((2, len(grids), 1))
        self._all_compiled = all(tr is None for tr in self._proj)
        self._info = np.empty((0, 4), np.int64)   # scratch, reused while the query size stays

    @property
    def compiled_projection(self) -> tuple[bool, ...]:
        """Per grid of the terrain, whether the kernels project to it (False: PROJ does)."""
        return tuple(bool(k != kernels.GIVEN) for k in self._grid_f[:, kernels.G_KIND])

    def __call__(self, east_m: ArrayLike, north_m: ArrayLike) -> Any:
        if type(east_m) is np.ndarray and type(north_m) is np.ndarray and east_m.ndim == 1 \
                and east_m.shape == north_m.shape and east_m.dtype == north_m.dtype == np.float64 \
                and east_m.flags.c_contiguous and north_m.flags.c_contiguous:
            e, n, shape = east_m, north_m, east_m.shape  # the loop's arrays: no copies
        else:
            east, north = np.broadcast_arrays(np.asarray(east_m, float), np.asarray(north_m, float))
            shape = east.shape
            e, n = np.ascontiguousarray(east.ravel()), np.ascontiguousarray(north.ravel())
        h = np.empty(e.size)
        valid = np.empty(e.size, bool)
        info = self._info if self._info.shape[0] == e.size else np.empty((e.size, 4), np.int64)
        self._info = info
        if self._run(e, n, self._given(e, n), h, valid, info):
            status = info[:, 0]
            if (status == kernels.S_NONFINITE).any():
                return self._terrain.heights_local_m(self._frame, east_m, north_m, with_mask=True)  # its ValueError
            self._register(e, n, h, valid, info)
            ref = np.flatnonzero(status == kernels.S_REFERENCE)
            if ref.size:
                h[ref], valid[ref] = self._terrain.heights_local_m(self._frame, e[ref], n[ref], with_mask=True)
        if shape == ():
            return float(h[0]), bool(valid[0])
        return h.reshape(shape), valid.reshape(shape)

    def _run(self, e: NDArray[np.float64], n: NDArray[np.float64], given: NDArray[np.float64], h: NDArray[np.float64],
             valid: NDArray[np.bool_], info: NDArray[np.int64]) -> int:
        run = kernels.sample_parallel if e.size >= kernels.PARALLEL_MIN_POINTS else kernels.sample
        return run(self._params, self._grid_f, self._blocks.entries, self._blocks.buf, given, e, n, h, valid, info)

    def _given(self, e: NDArray[np.float64], n: NDArray[np.float64]) -> NDArray[np.float64]:
        """PROJ's native coordinates for the grids the kernels do not project to, (2, G, M)."""
        if self._all_compiled:
            return self._no_given
        given = np.zeros((2, len(self._proj), e.size))
        for g, tr in enumerate(self._proj):
            if tr is not None:
                given[0, g], given[1, g] = (np.asarray(v, float) for v in tr.transform(e, n))
        return given

    def _register(self, e: NDArray[np.float64], n: NDArray[np.float64], h: NDArray[np.float64],
                  valid: NDArray[np.bool_], info: NDArray[np.int64]) -> None:
        """Register the blocks the points marked ``S_BLOCK`` need, one at a time, querying those points
        again after each; a point no block can answer is marked for the reference."""
        todo = np.flatnonzero(info[:, 0] == kernels.S_BLOCK)
        while todo.size:
            g, i0, j0 = (int(v) for v in info[todo[0], 1:])
            if not self._blocks.register(g, i0, j0):
                info[todo[0], 0] = kernels.S_REFERENCE
                todo = todo[1:]
                continue
            m = todo.size
            sub_h, sub_valid, sub_info = np.empty(m), np.empty(m, bool), np.empty((m, 4), np.int64)
            given = self._given(e[todo], n[todo])
            self._run(e[todo], n[todo], given, sub_h, sub_valid, sub_info)
            h[todo], valid[todo], info[todo] = sub_h, sub_valid, sub_info
            todo = todo[sub_info[:, 0] == kernels.S_BLOCK]
