"""Tiles on one aligned grid behave as one virtual raster: bilinear across seams, overlaps resolved in order.

Tiles that share a CRS, cell size and grid origin (SRTM neighbours, a national DEM's sheets) form a
:class:`Grid`. A cell of the grid takes its height from the first tile, in the order the user gave
them, that holds the cell with a valid value; so overlapping edge rows (SRTM tiles share one) and voids
covered by a later tile are handled like a GDAL VRT would.
"""

from __future__ import annotations

import math

import numpy as np
from affine import Affine
from numpy.typing import NDArray
from pyproj import CRS

from terrafollow.terrain.tile import Tile, same_crs

OK, VOID, OUTSIDE = 0, 1, 2
# Points this close to the outer cell centres (in cells; 1e-6 of a 90 m cell is 0.1 mm) count as on
# them: exact tile corners such as 38 N, 4 W come out of the affine a few ulps outside.
EDGE_TOL = 1e-6


class Grid:
    """Aligned tiles in one CRS; ``rows`` x ``cols`` cells, cell (i, j) centre at pixel (j + .5, i + .5)."""

    def __init__(self, first: Tile) -> None:
        self.crs: CRS = first.crs
        self.is_wgs84_lonlat = first.is_wgs84_lonlat
        self.tiles: list[Tile] = [first]
        self.offsets: list[tuple[int, int]] = [(0, 0)]
        self.transform = first.transform
        self._update()

    def try_add(self, tile: Tile) -> bool:
        """Add ``tile`` if it lies on this grid (same CRS, cell size, origin modulo whole cells)."""
        if not same_crs(self.crs, tile.crs):
            return False
        rel = ~self.transform @ tile.transform  # tile pixel -> grid pixel
        a, b, c, d, e, f = rel[:6]
        if abs(a - 1) > 1e-9 or abs(e - 1) > 1e-9 or abs(b) > 1e-9 or abs(d) > 1e-9:
            return False
        if abs(c - round(c)) > 1e-6 or abs(f - round(f)) > 1e-6:
            return False
        self.tiles.append(tile)
        self.offsets.append((int(round(f)), int(round(c))))
        self._update()
        return True

    def _update(self) -> None:
        r_min = min(r for r, _ in self.offsets)
        c_min = min(c for _, c in self.offsets)
        if r_min or c_min:
            self.transform = self.transform @ Affine.translation(c_min, r_min)
            self.offsets = [(r - r_min, c - c_min) for r, c in self.offsets]
        self.rows = max(r + t.height for (r, _), t in zip(self.offsets, self.tiles))
        self.cols = max(c + t.width for (_, c), t in zip(self.offsets, self.tiles))
        inv = ~self.transform
        self._inv = tuple(float(v) for v in inv[:6])
        self._single = len(self.tiles) == 1
        # last block used by scalar queries: (quad rows lo, hi, cols lo, hi, block, block row0, block col0)
        self._memo: tuple[int, int, int, int, NDArray[np.float32], int, int] | None = None

    # -- coordinates -----------------------------------------------------------------------------

    def centre_coords(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Native CRS coordinates -> continuous (row, col) in cell-centre units."""
        ia, ib, ic, id_, ie, if_ = self._inv
        return id_ * x + ie * y + if_ - 0.5, ia * x + ib * y + ic - 0.5

    def hull_bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the cell-centre hull: where bilinear heights exist."""
        pts = [self.transform @ (c + 0.5, r + 0.5) for r in (0, self.rows - 1) for c in (0, self.cols - 1)]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        return min(xs), min(ys), max(xs), max(ys)

    # -- cells -----------------------------------------------------------------------------------

    def gather(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """Heights of grid cells (NaN = no data) and whether any tile holds each cell."""
        if self._single:
            t = self.tiles[0]
            covered = (rows >= 0) & (rows < t.height) & (cols >= 0) & (cols < t.width)
            if covered.all():
                return t.gather(rows, cols), covered
            out = np.full(rows.shape, np.nan, np.float32)
            out[covered] = t.gather(rows[covered], cols[covered])
            return out, covered
        out = np.full(rows.shape, np.nan, np.float32)
        covered = np.zeros(rows.shape, bool)
        todo = np.ones(rows.shape, bool)
        for (r0, c0), t in zip(self.offsets, self.tiles):
            lr, lc = rows - r0, cols - c0
            m = todo & (lr >= 0) & (lr < t.height) & (lc >= 0) & (lc < t.width)
            if not m.any():
                continue
            v = t.gather(lr[m], lc[m])
            out[m] = v
            covered |= m
            todo[m] = np.isnan(v)
            if not todo.any():
                break
        return out, covered

    def bilinear(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
        """Bilinear heights at native (x, y) on cell centres; status OK / VOID / OUTSIDE per point."""
        rr, cc = self.centre_coords(x, y)
        with np.errstate(invalid="ignore"):
            inside = (rr >= -EDGE_TOL) & (rr <= self.rows - 1 + EDGE_TOL) & (cc >= -EDGE_TOL) & (cc <= self.cols - 1 + EDGE_TOL)
        rr = np.where(inside, np.clip(rr, 0.0, self.rows - 1), 0.0)
        cc = np.where(inside, np.clip(cc, 0.0, self.cols - 1), 0.0)
        i0 = np.minimum(np.floor(rr).astype(np.int64), self.rows - 2)
        j0 = np.minimum(np.floor(cc).astype(np.int64), self.cols - 2)
        fr, fc = rr - i0, cc - j0
        if self._single:
            z00, z01, z10, z11 = _quad_single(self.tiles[0], i0, j0)
            covered = inside
        else:
            quad, cov = self.gather(np.stack((i0, i0, i0 + 1, i0 + 1)), np.stack((j0, j0 + 1, j0, j0 + 1)))
            z00, z01, z10, z11 = quad
            w = np.stack(((1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc))
            covered = inside & np.all(cov | (w == 0), axis=0)
        gc = 1.0 - fc
        h = (z00 * gc + z01 * fc) * (1.0 - fr) + (z10 * gc + z11 * fc) * fr
        nan = np.isnan(h)
        if nan.any():  # a void corner, unless it only has zero weight (point on a cell-centre line)
            k = np.flatnonzero(nan)
            zk = np.stack((z00[k], z01[k], z10[k], z11[k]))
            frk, fck = fr[k], fc[k]
            wk = np.stack(((1 - frk) * (1 - fck), (1 - frk) * fck, frk * (1 - fck), frk * fck))
            need = wk > 0
            h[k] = np.where(np.any(need & np.isnan(zk), axis=0), np.nan, np.sum(np.where(need, wk * np.nan_to_num(zk), 0.0), axis=0))
        status = np.where(~covered, OUTSIDE, np.where(np.isnan(h), VOID, OK)).astype(np.int8)
        h[~covered] = np.nan
        return h, status

    def bilinear_scalar(self, x: float, y: float) -> tuple[int, float]:
        """Scalar :meth:`bilinear` for the control loop: (status, height)."""
        ia, ib, ic, id_, ie, if_ = self._inv
        rr = id_ * x + ie * y + if_ - 0.5
        cc = ia * x + ib * y + ic - 0.5
        if not (-EDGE_TOL <= rr <= self.rows - 1 + EDGE_TOL and -EDGE_TOL <= cc <= self.cols - 1 + EDGE_TOL):
            return OUTSIDE, math.nan
        rr = min(max(rr, 0.0), self.rows - 1.0)
        cc = min(max(cc, 0.0), self.cols - 1.0)
        i0 = min(int(rr), self.rows - 2)
        j0 = min(int(cc), self.cols - 2)
        memo = self._memo
        if memo is not None and memo[0] <= i0 < memo[1] and memo[2] <= j0 < memo[3]:
            blk = memo[4]
            li, lj = i0 - memo[5], j0 - memo[6]
        else:
            found = self._quad_block(i0, j0)
            if found is None:  # the quad straddles tiles, or an earlier tile holds one of its cells
                hv, st = self.bilinear(np.array([x]), np.array([y]))
                return int(st[0]), float(hv[0])
            blk, r_lo, c_lo = found
            li, lj = i0 - r_lo, j0 - c_lo
        fr, fc = rr - i0, cc - j0
        z00 = blk.item(li, lj)
        z01 = blk.item(li, lj + 1)
        z10 = blk.item(li + 1, lj)
        z11 = blk.item(li + 1, lj + 1)
        h = (z00 * (1.0 - fc) + z01 * fc) * (1.0 - fr) + (z10 * (1.0 - fc) + z11 * fc) * fr  # as bilinear()
        if h == h:
            return OK, h
        hv, st = self.bilinear(np.array([x]), np.array([y]))  # a void (a later tile may fill it) or NaN at zero weight
        return int(st[0]), float(hv[0])

    def _quad_block(self, i0: int, j0: int) -> tuple[NDArray[np.float32], int, int] | None:
        """(block, its first grid row, first grid col) holding the quad at (i0, j0) in the tile that has priority.

        Remembers the block (one block beyond the cache bound) for the next scalar queries, for the
        quads in it that no earlier tile touches.
        """
        for k, ((r0, c0), t) in enumerate(zip(self.offsets, self.tiles)):
            li, lj = i0 - r0, j0 - c0
            if li < -1 or lj < -1 or li >= t.height or lj >= t.width:
                continue  # this tile holds none of the four cells
            if li < 0 or lj < 0 or li + 1 >= t.height or lj + 1 >= t.width:
                return None
            bi = min(li // t.block_rows, t.n_block_rows - 1)
            bj = min(lj // t.block_cols, t.n_block_cols - 1)
            blk = t.block(bi, bj)
            r_lo, c_lo = r0 + bi * t.block_rows, c0 + bj * t.block_cols
            rect = [r_lo, r_lo + blk.shape[0] - 1, c_lo, c_lo + blk.shape[1] - 1]  # quad top-lefts in [lo, hi)
            for (er, ec), e in zip(self.offsets[:k], self.tiles[:k]):
                # quads touching tile e have top-left rows in [er - 1, er + height), cols likewise
                if not (rect[0] < er + e.height and er - 1 < rect[1] and rect[2] < ec + e.width and ec - 1 < rect[3]):
                    continue
                options = []
                if i0 >= er + e.height:
                    options.append([er + e.height, rect[1], rect[2], rect[3]])
                if i0 < er - 1:
                    options.append([rect[0], er - 1, rect[2], rect[3]])
                if j0 >= ec + e.width:
                    options.append([rect[0], rect[1], ec + e.width, rect[3]])
                if j0 < ec - 1:
                    options.append([rect[0], rect[1], rect[2], ec - 1])
                rect = max(options, key=lambda o: (o[1] - o[0]) * (o[3] - o[2]))
            self._memo = (rect[0], rect[1], rect[2], rect[3], blk, r_lo, c_lo)
            return blk, r_lo, c_lo
        return None

    def max_in_radius(self, rr: NDArray[np.float64], cc: NDArray[np.float64], jac: NDArray[np.float64],
                      radius_m: float) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
        """Highest cell whose quad can touch the disc of ``radius_m`` around each point.

        ``rr``, ``cc``: (N,) cell-centre coordinates; ``jac``: (N, 2, 2) cells (col, row) per metre
        (east, north) at each point, i.e. [[dcol/de, dcol/dn], [drow/de, drow/dn]]. Every cell within radius + one cell diagonal counts,
        so the result is >= the bilinear height anywhere in the disc.
        """
        n = rr.size
        h = np.full(n, np.nan)
        status = np.full(n, OUTSIDE, np.int8)
        with np.errstate(invalid="ignore"):
            inside = np.isfinite(rr) & np.isfinite(cc) & np.all(np.isfinite(jac), axis=(1, 2))
            inside &= np.abs(np.linalg.det(np.where(inside[:, None, None], jac, np.eye(2)))) > 0
        if not inside.any():
            return h, status
        jac = np.where(inside[:, None, None], jac, np.eye(2))
        jinv = np.linalg.inv(jac)                                 # metres per cell
        diag = np.maximum(np.hypot(*(jinv @ np.array([1.0, 1.0])).T), np.hypot(*(jinv @ np.array([1.0, -1.0])).T))
        reach = radius_m + diag                                   # (N,) metres
        kc = np.ceil(reach * np.hypot(jac[:, 0, 0], jac[:, 0, 1])) + 1
        kr = np.ceil(reach * np.hypot(jac[:, 1, 0], jac[:, 1, 1])) + 1
        kc = np.where(inside, kc, 0).astype(np.int64)
        kr = np.where(inside, kr, 0).astype(np.int64)
        idx = np.flatnonzero(inside)
        cells_per_point = (2 * kr[idx] + 2) * (2 * kc[idx] + 2)
        start = 0
        while start < idx.size:
            stop = start + 1
            budget = 4_000_000
            total = int(cells_per_point[start])
            while stop < idx.size and total + cells_per_point[stop] <= budget:
                total += int(cells_per_point[stop])
                stop += 1
            sel = idx[start:stop]
            start = stop
            kr_b, kc_b = int(kr[sel].max()), int(kc[sel].max())
            di = np.arange(-kr_b, kr_b + 2)
            dj = np.arange(-kc_b, kc_b + 2)
            base_i = np.floor(rr[sel]).astype(np.int64)
            base_j = np.floor(cc[sel]).astype(np.int64)
            I = base_i[:, None, None] + di[None, :, None]
            J = base_j[:, None, None] + dj[None, None, :]
            I, J = np.broadcast_arrays(I, J)
            d_c = J - cc[sel][:, None, None]
            d_r = I - rr[sel][:, None, None]
            js = jinv[sel]
            east = js[:, 0, 0, None, None] * d_c + js[:, 0, 1, None, None] * d_r
            north = js[:, 1, 0, None, None] * d_c + js[:, 1, 1, None, None] * d_r
            within = np.hypot(east, north) <= reach[sel][:, None, None]
            vals = np.full(I.shape, np.nan, np.float32)
            cov = np.zeros(I.shape, bool)
            vals[within], cov[within] = self.gather(I[within], J[within])
            uncovered = np.any(within & ~cov, axis=(1, 2))
            void = np.any(within & cov & np.isnan(vals), axis=(1, 2))
            best = np.max(np.where(within & cov & ~np.isnan(vals), vals, -np.inf), axis=(1, 2))
            status[sel] = np.where(uncovered, OUTSIDE, np.where(void, VOID, OK))
            h[sel] = np.where(status[sel] == OK, best, np.nan)
        return h, status


def _quad_single(t: Tile, i0: NDArray[np.int64], j0: NDArray[np.int64]) -> tuple[NDArray[np.float32], ...]:
    """Corner heights (z00, z01, z10, z11) of quads with top-left cells (i0, j0) in one tile: one block per quad."""
    if t.n_block_rows * t.n_block_cols == 1:
        blk = t.block(0, 0)
        flat, w = blk.reshape(-1), blk.shape[1]
        k = i0 * w + j0
        return flat[k], flat[k + 1], flat[k + w], flat[k + w + 1]
    bi = np.minimum(i0 // t.block_rows, t.n_block_rows - 1)
    bj = np.minimum(j0 // t.block_cols, t.n_block_cols - 1)
    ids = bi * t.n_block_cols + bj
    out = np.empty((4, i0.size), np.float32)
    if i0.size == 0:
        return tuple(out)
    uniq = np.unique(ids)
    for b in uniq:
        b_i, b_j = divmod(int(b), t.n_block_cols)
        blk = t.block(b_i, b_j)
        flat, w = blk.reshape(-1), blk.shape[1]
        sel = slice(None) if uniq.size == 1 else (ids == b)
        k = (i0[sel] - b_i * t.block_rows) * w + (j0[sel] - b_j * t.block_cols)
        out[0, sel] = flat[k]
        out[1, sel] = flat[k + 1]
        out[2, sel] = flat[k + w]
        out[3, sel] = flat[k + w + 1]
    return tuple(out)
