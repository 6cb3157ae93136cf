"""Terrain heights from DEM rasters: any GDAL format and CRS, tiles as one mosaic, bilinear, cached blocks.

>>> with Terrain.open(["N36W004.hgt", "N37W004.hgt"]) as t:     # doctest: +SKIP
...     t.height_m(37.0533, -3.3117), t.vertical_datum           # ~3460 m above the EGM96 geoid

ESRI ASCII grids carry no CRS: ``Terrain.open("mdt05.asc", crs="EPSG:25830",
vertical_datum="orthometric")``. Heights are never converted between vertical datums.
"""

from terrafollow.terrain.builtin import BUILTIN_NAME, builtin_terrain
from terrafollow.terrain.datum import VerticalDatum, geoid_grid_available
from terrafollow.terrain.terrain import DEMInfo, Terrain

__all__ = ["BUILTIN_NAME", "DEMInfo", "Terrain", "VerticalDatum", "builtin_terrain", "geoid_grid_available"]
