"""Gaussian smoothing of DEM windows that keeps voids void and leaves planes unchanged.

A local-linear Gaussian smoother: at each valid cell a plane is fitted by least squares to the valid
cells around it, weighted by a Gaussian of the distance, and the plane's value at the cell is kept.
Away from edges and voids the weights are symmetric and this is exactly the Gaussian-weighted mean;
next to a raster edge or a void the plane fit removes the bias a one-sided mean would have on a slope
(a sloping plane stays exactly a plane everywhere). No-data cells stay NaN and never contribute.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def kernel_radius_cells(sigma_cells: float) -> int:
    """Half-width of the truncated Gaussian kernel, cells (3 sigma)."""
    return int(math.ceil(3.0 * sigma_cells)) if sigma_cells > 0 else 0


def _kernels(sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    k = np.arange(-kernel_radius_cells(sigma), kernel_radius_cells(sigma) + 1, dtype=float)
    g = np.exp(-0.5 * (k / sigma) ** 2)
    return g, g * k, g * k * k


def smooth_window(z: NDArray[np.floating], sigma_rows: float, sigma_cols: float) -> NDArray[np.float32]:
    """Smooth a 2-D height window (NaN = no data) with Gaussian sigmas in cells along rows and columns.

    Returns float32 of the same shape; NaN exactly where ``z`` is NaN.
    """
    from scipy.ndimage import correlate1d  # here, not at import: only smoothing needs scipy.ndimage

    valid = np.isfinite(z)
    w = valid.astype(float)
    wz = np.where(valid, z, 0.0).astype(float)
    gr = _kernels(sigma_rows)
    gc = _kernels(sigma_cols)

    def sep(a: NDArray[np.float64], pr: int, pc: int) -> NDArray[np.float64]:
        tmp = correlate1d(a, gr[pr], axis=0, mode="constant", cval=0.0)
        return correlate1d(tmp, gc[pc], axis=1, mode="constant", cval=0.0)

    s00, sx, sy = sep(w, 0, 0), sep(w, 0, 1), sep(w, 1, 0)
    sxx, syy, sxy = sep(w, 0, 2), sep(w, 2, 0), sep(w, 1, 1)
    tz, txz, tyz = sep(wz, 0, 0), sep(wz, 0, 1), sep(wz, 1, 0)
    # Normal equations [[s00 sx sy] [sx sxx sxy] [sy sxy syy]] [a b c] = [tz txz tyz]; Cramer's rule for a.
    det = s00 * (sxx * syy - sxy * sxy) - sx * (sx * syy - sxy * sy) + sy * (sx * sxy - sxx * sy)
    num = tz * (sxx * syy - sxy * sxy) - sx * (txz * syy - sxy * tyz) + sy * (txz * sxy - sxx * tyz)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = tz / s00
        fit = num / det
    well_posed = np.abs(det) > 1e-6 * np.maximum(s00, 1e-300) ** 3
    out = np.where(well_posed, fit, mean)
    return np.where(valid, out, np.nan).astype(np.float32)
