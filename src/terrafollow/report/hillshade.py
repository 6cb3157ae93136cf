"""The map's background: a hillshade of the DEM itself around the flown track (no tile server).

Heights are sampled on a regular grid of the report's local east/north frame (bilinear, as the
controller reads them), shaded with ``matplotlib.colors.LightSource`` (light from the north-west,
the cartographic convention) over a terrain colour ramp, with labelled contour lines, and encoded
as one embedded JPEG: drawing contours in the browser would cost the page seconds to open.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LightSource, Normalize
from matplotlib.figure import Figure
from numpy.typing import NDArray

from terrafollow.geodesy import LocalFrame


@dataclass(frozen=True)
class Hillshade:
    """A shaded-relief image over ``east_m`` x ``north_m`` (cell centres, m) with the heights it shows.

    ``heights_m``: (rows, cols), row 0 at the south edge, NaN off the DEM. ``data_uri``: the image
    (north up) as ``data:image/jpeg;base64,...``. ``contour_m``: the contour interval drawn, m.
    """

    east_m: NDArray[np.float64]
    north_m: NDArray[np.float64]
    heights_m: NDArray[np.float64]
    data_uri: str
    contour_m: float

    @property
    def cell_m(self) -> float:
        return float(self.east_m[1] - self.east_m[0]) if self.east_m.size > 1 else 0.0


def nice_step(span: float, count: int) -> float:
    """A round step (1, 2, 2.5, 5 x 10^k) giving about ``count`` intervals over ``span``."""
    raw = max(span / max(count, 1), 1e-9)
    mag = 10 ** np.floor(np.log10(raw))
    return float(min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag))


def hillshade(terrain, frame: LocalFrame, east_range_m: tuple[float, float], north_range_m: tuple[float, float],
              max_cells: int = 1200, vertical_exaggeration: float = 1.5) -> Hillshade:
    """Shaded relief of ``terrain`` over the given local ranges (m), at most ``max_cells`` per side.

    The shading and contours are drawn from heights smoothed over half a DEM cell: bilinear
    heights have slope jumps at every cell edge, which light would show as facets.
    """
    (e0, e1), (n0, n1) = east_range_m, north_range_m
    dem_cell_m = min(min(info.resolution_m) for info in terrain.info())
    cell = max(max(e1 - e0, n1 - n0) / max_cells, dem_cell_m / 4)  # finer adds nothing the browser would show
    east = np.arange(e0 + cell / 2, e1, cell)
    north = np.arange(n0 + cell / 2, n1, cell)
    ee, nn = np.meshgrid(east, north)
    heights, valid = terrain.heights_local_m(frame, ee.ravel(), nn.ravel(), with_mask=True)
    z = np.where(np.asarray(valid, bool), np.asarray(heights, float), np.nan).reshape(ee.shape)
    ok = np.isfinite(z)
    span = float(np.nanmax(z) - np.nanmin(z)) if np.any(ok) else 0.0
    step = nice_step(span, 14) if span > 0 else 0.0
    smooth = _smoothed(z, 0.5 * dem_cell_m / cell)
    return Hillshade(east, north, z, _jpeg_uri(_shade(smooth, cell, vertical_exaggeration), smooth, step), step)


def _smoothed(z: NDArray[np.float64], sigma_cells: float) -> NDArray[np.float64]:
    """Gaussian-smoothed heights (NaN kept where there is no data)."""
    if sigma_cells < 0.5:
        return z
    from scipy.ndimage import gaussian_filter

    ok = np.isfinite(z)
    weight = gaussian_filter(ok.astype(float), sigma_cells)
    total = gaussian_filter(np.where(ok, z, 0.0), sigma_cells)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, total / weight, np.nan)


def _shade(z: NDArray[np.float64], cell_m: float, vert_exag: float) -> NDArray[np.float64]:
    """RGB (rows, cols, 3) in 0..1, row 0 south; cells without data light grey."""
    ok = np.isfinite(z)
    if not np.any(ok):
        return np.full(z.shape + (3,), 0.85)
    filled = np.where(ok, z, np.nanmin(z))
    lo, hi = float(np.nanmin(z)), float(np.nanmax(z))
    hi = hi if hi > lo else lo + 1.0
    norm = Normalize(lo - 0.25 * (hi - lo), hi)  # start the ramp above its sea-blue end
    ls = LightSource(azdeg=315, altdeg=45)
    # shade the grid north-up (row 0 north) so the light comes from the north-west
    rgb = ls.shade(filled[::-1], cmap=colormaps["gist_earth"], norm=norm, blend_mode="soft",
                   vert_exag=vert_exag, dx=cell_m, dy=cell_m)[::-1, :, :3]
    rgb = 0.82 * rgb + 0.18  # lighter, so the tracks drawn over it stand out
    rgb[~ok] = 0.85
    return rgb


def _jpeg_uri(rgb: NDArray[np.float64], z: NDArray[np.float64], step_m: float, quality: int = 80) -> str:
    """The relief with contour lines every ``step_m`` (labelled every other), as a JPEG data URI."""
    rows, cols = z.shape
    fig = Figure(figsize=(cols / 100, rows / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.imshow(np.clip(rgb, 0, 1), origin="lower", extent=(0, cols, 0, rows), interpolation="nearest")
    if step_m > 0 and np.sum(np.isfinite(z)) > 4:
        levels = np.arange(np.ceil(np.nanmin(z) / step_m) * step_m, np.nanmax(z), step_m)
        x = np.arange(cols) + 0.5
        y = np.arange(rows) + 0.5
        cs = ax.contour(x, y, z, levels=levels, colors="#3a2a18", linewidths=0.5, alpha=0.45)
        ax.clabel(cs, levels=levels[::2], fontsize=7, fmt="%.0f", inline=True, colors="#3a2a18")
    ax.set_xlim(0, cols)
    ax.set_ylim(0, rows)
    buf = io.BytesIO()
    fig.savefig(buf, format="jpeg", dpi=100, pil_kwargs={"quality": quality})
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
