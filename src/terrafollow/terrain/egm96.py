"""DEM heights in the vertical datum ArduPilot's terrain grid expects: metres above the EGM96 geoid.

ArduPilot fills its grid from the ground station (MAVProxy and Mission Planner answer from SRTM,
whose heights are above the EGM96 geoid) and compares the grid with its own AMSL altitude, so the
heights it is sent must be EGM96 orthometric heights.

- EGM96 DEM (SRTM .hgt, or declared ``egm96``): sent unchanged.
- Orthometric DEM (a national levelling datum: NAVD88, Alicante/REDNAP, EVRF, ...): sent unchanged;
  such heights differ from EGM96 heights by the difference between the national geoid model and
  EGM96, typically well under 2 m, which is smaller than one TERRAIN_DATA step at any useful
  TERRAIN_SPACING. The service says so.
- EGM2008 or WGS84 ellipsoidal heights: converted with pyproj when PROJ finds the geoid grids
  (``us_nga_egm96_15.tif``, and ``us_nga_egm08_25.tif`` for EGM2008), refused otherwise (the
  difference is tens of metres for ellipsoidal heights, up to metres for EGM2008 in mountains).
- Unknown datum: refused; state it with ``--vertical-datum``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

from terrafollow.errors import VerticalDatumError
from terrafollow.terrain.ap_grid import HeightSampler
from terrafollow.terrain.datum import _GEOID_CRS, VerticalDatum, geoid_grid_available

_EGM96_CRS = _GEOID_CRS[VerticalDatum.EGM96]
_SOURCE_CRS = {VerticalDatum.WGS84_ELLIPSOID: "EPSG:4979", VerticalDatum.EGM2008: _GEOID_CRS[VerticalDatum.EGM2008]}
_GRIDS = {VerticalDatum.WGS84_ELLIPSOID: "us_nga_egm96_15.tif",
          VerticalDatum.EGM2008: "us_nga_egm08_25.tif and us_nga_egm96_15.tif"}


@dataclass(frozen=True)
class Egm96Heights:
    """Turns heights of ``source`` datum into EGM96 heights; ``note`` says what is sent and why."""

    source: VerticalDatum
    note: str
    _transformer: Transformer | None = field(default=None, repr=False, compare=False)

    def __call__(self, lat_deg: ArrayLike, lon_deg: ArrayLike, heights_m: ArrayLike) -> NDArray[np.float64]:
        h = np.asarray(heights_m, float)
        if self._transformer is None:
            return h
        _, _, out = self._transformer.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float), h)
        return np.asarray(out, float)


def egm96_heights(datum: VerticalDatum, dem: str = "the DEM") -> Egm96Heights:
    """How to send heights of ``datum`` to ArduPilot; raises VerticalDatumError where it cannot be done."""
    if datum is VerticalDatum.EGM96:
        return Egm96Heights(datum, f"{dem} heights are above the EGM96 geoid, as ArduPilot's SRTM grid: sent unchanged")
    if datum is VerticalDatum.ORTHOMETRIC:
        return Egm96Heights(datum, f"{dem} heights are orthometric (a national levelling datum): sent unchanged as EGM96 "
                                   "heights; the national geoid differs from EGM96 by typically under 2 m")
    if datum in _SOURCE_CRS:
        if not geoid_grid_available(datum) or not geoid_grid_available(VerticalDatum.EGM96):
            raise VerticalDatumError(
                f"{dem} heights are {datum.value} but ArduPilot's terrain grid is above the EGM96 geoid, and PROJ has "
                f"no geoid grid to convert them on this machine (needs {_GRIDS[datum]}; `projsync --file NAME` "
                "installs one): refusing to send heights that would be wrong by up to tens of metres")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            tr = Transformer.from_crs(_SOURCE_CRS[datum], _EGM96_CRS, always_xy=True, only_best=True)
        return Egm96Heights(datum, f"{dem} heights are {datum.value}: converted to EGM96 with PROJ ({tr.description})", tr)
    raise VerticalDatumError(f"{dem} does not state its vertical datum and ArduPilot's terrain grid is above the EGM96 geoid: "
                             "state it with --vertical-datum (egm96 for SRTM-derived DEMs, orthometric for national ones)")


def ardupilot_sampler(terrain) -> tuple[HeightSampler, str]:
    """A :data:`~terrafollow.terrain.ap_grid.HeightSampler` of ``terrain`` in EGM96 heights, and the note
    saying what is sent; raises VerticalDatumError for a datum that cannot be converted here."""
    names = ", ".join(terrain.paths) if len(terrain.paths) <= 2 else f"{terrain.paths[0]} and {len(terrain.paths) - 1} other files"
    convert = egm96_heights(terrain.vertical_datum, names)

    def sample(lat_deg: NDArray[np.float64], lon_deg: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        h, ok = terrain.heights_m(lat_deg, lon_deg, with_mask=True)
        return convert(lat_deg, lon_deg, h), np.asarray(ok, bool)

    return sample, convert.note
