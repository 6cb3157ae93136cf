"""The built-in terrain: matplotlib's ``jacksboro_fault_dem.npz`` sample, USGS 3 arc-second data.

The file holds ``elevation`` (344, 403) int16 metres (NAVD88, orthometric), ``dx``/``dy`` (degrees,
1/1200) and ``xmin``/``xmax``/``ymin``/``ymax``. The x span is exactly 403 * dx and the y span 344 * dy,
so the four values are cell-edge bounds. ``ymin`` (36.733) is larger than ``ymax`` (36.446): the keys
name the y of the first and last row, not the minimum and maximum. Row 0 is the north edge, as in any
north-up raster and as matplotlib's own example pairs them (``y = linspace(ymin, ymax, nrows)``); the
high ground (up to 1076 m) then falls in the Tennessee Cumberland Mountains south of the Kentucky line
and the low Kentucky plateau to the north, which matches the region. The grid is wrapped as an
in-memory GeoTIFF in EPSG:4326 so it goes through the same rasterio code path as any file.
"""

from __future__ import annotations

import numpy as np
from affine import Affine
from matplotlib import cbook
from rasterio.io import MemoryFile

from terrafollow.terrain.datum import VerticalDatum
from terrafollow.terrain.terrain import Terrain

BUILTIN_NAME = "builtin:jacksboro_fault_dem.npz"


def _north_up(west: float, north: float, xsize: float, ysize: float) -> Affine:
    """GDAL geotransform of a north-up grid whose top-left corner is (west, north)."""
    return Affine(xsize, 0.0, west, 0.0, -ysize, north)


def builtin_terrain(cache_bytes: int = 64 << 20, smoothing_m: float = 0.0) -> Terrain:
    """matplotlib's Jacksboro fault DEM (Tennessee, 36.45-36.73 N, 84.41-84.08 W), orthometric heights."""
    path = cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)
    with np.load(path) as dem:
        z = np.asarray(dem["elevation"], dtype=np.int16)
        dx, dy = float(dem["dx"]), float(dem["dy"])
        west = float(dem["xmin"])
        north = float(max(dem["ymin"], dem["ymax"]))
    memfile = MemoryFile()
    with memfile.open(driver="GTiff", width=z.shape[1], height=z.shape[0], count=1, dtype="int16",
                      crs="EPSG:4326", transform=_north_up(west, north, dx, dy)) as dst:
        dst.write(z, 1)
        dst.update_tags(AREA_OR_POINT="Area", SOURCE=str(path))
    dataset = memfile.open()
    return Terrain._build([(BUILTIN_NAME, (dataset, memfile))], crs=None, vertical_datum=VerticalDatum.ORTHOMETRIC,
                          cache_bytes=cache_bytes, smoothing_m=smoothing_m)
