"""Command-line plumbing shared by command modules: choose and open the terrain.

Any command that needs terrain calls :func:`add_dem_arguments` on its parser and :func:`open_dem`
on the parsed arguments::

    --dem PATH [PATH ...]   DEM files forming one terrain (any GDAL raster; tiles may overlap);
                            the word ``builtin`` (also the default) is matplotlib's Jacksboro DEM
    --dem-crs CRS           horizontal CRS for files without one (ESRI ASCII), e.g. EPSG:25830
    --vertical-datum DATUM  datum of heights for files that do not state it (egm96, orthometric, ...)
    --smooth-m SIGMA        Gaussian smoothing of the DEM, metres (default 0: none)
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

from terrafollow.errors import ConfigurationError
from terrafollow.terrain.datum import VerticalDatum

if TYPE_CHECKING:
    from terrafollow.terrain import Terrain

BUILTIN_WORD = "builtin"


def add_dem_arguments(parser: argparse.ArgumentParser, paths_option: bool = True) -> None:
    """Add --dem (unless ``paths_option`` is False: the caller has its own paths), --dem-crs, --vertical-datum, --smooth-m."""
    if paths_option:
        parser.add_argument("--dem", nargs="+", action="extend", metavar="PATH", default=None,
                            help=f"DEM files forming one terrain (default: {BUILTIN_WORD!r}, matplotlib's Jacksboro fault DEM)")
    parser.add_argument("--dem-crs", metavar="CRS", default=None,
                        help="horizontal CRS for DEM files that carry none (ESRI ASCII grids), e.g. EPSG:25830")
    parser.add_argument("--vertical-datum", choices=[d.value for d in VerticalDatum], default=None,
                        help="vertical datum of heights in DEM files that do not state it (SRTM .hgt is egm96)")
    parser.add_argument("--smooth-m", type=float, default=0.0, metavar="SIGMA",
                        help="Gaussian smoothing of DEM heights, sigma in metres (default 0: off)")


def open_from_args(paths: Sequence[str] | None, dem_crs: str | None = None, vertical_datum: str | None = None,
                   smooth_m: float = 0.0) -> Terrain:
    """Open a terrain from command-line values; no paths or the single word 'builtin' -> the Jacksboro DEM."""
    from terrafollow.terrain import BUILTIN_NAME, Terrain, builtin_terrain

    items = list(paths or [])
    if not items or items == [BUILTIN_WORD]:
        if dem_crs is not None:
            raise ConfigurationError(f"--dem-crs {dem_crs} was given but the built-in terrain ({BUILTIN_NAME}) has its own CRS (EPSG:4326)")
        if vertical_datum is not None and VerticalDatum.parse(vertical_datum) not in (VerticalDatum.ORTHOMETRIC, VerticalDatum.UNKNOWN):
            raise ConfigurationError(f"--vertical-datum {vertical_datum} was given but the built-in terrain ({BUILTIN_NAME}) "
                                     "is orthometric (NAVD88)")
        return builtin_terrain(smoothing_m=smooth_m)
    if BUILTIN_WORD in items:
        raise ConfigurationError(f"{BUILTIN_WORD!r} cannot be mixed with DEM files; give it alone")
    return Terrain.open(items, crs=dem_crs, vertical_datum=vertical_datum, smoothing_m=smooth_m)


def open_dem(args: argparse.Namespace) -> Terrain:
    """The terrain the parsed arguments of :func:`add_dem_arguments` describe."""
    return open_from_args(getattr(args, "dem", None), args.dem_crs, args.vertical_datum, args.smooth_m)


def uses_builtin_dem(args: argparse.Namespace) -> bool:
    """True if the parsed arguments select the built-in Jacksboro terrain (no --dem, or --dem builtin)."""
    items = list(getattr(args, "dem", None) or [])
    return not items or items == [BUILTIN_WORD]
