"""Vertical datums of DEM heights, inferred from the raster where it says, else stated by the user.

terrafollow never converts heights between datums. A geoid <-> ellipsoid conversion needs a PROJ
geoid grid (e.g. ``us_nga_egm96_15.tif``); none is bundled and none can be downloaded offline, so
:func:`geoid_grid_available` reports whether PROJ can actually find one and callers must treat the
datum as a label (SRTM heights are above the EGM96 geoid: ~ +50 m from the WGS84 ellipsoid in Spain).
"""

from __future__ import annotations

import warnings
from enum import Enum
from typing import TYPE_CHECKING

from terrafollow.errors import ConfigurationError

if TYPE_CHECKING:
    from pyproj import CRS


class VerticalDatum(str, Enum):
    """What a DEM height is measured from."""

    EGM96 = "egm96"                      # EGM96 geoid (SRTM)
    EGM2008 = "egm2008"                  # EGM2008 geoid
    ORTHOMETRIC = "orthometric"          # a national levelling datum (NAVD88, Alicante/REDNAP, EVRF, ...)
    WGS84_ELLIPSOID = "wgs84-ellipsoid"  # ellipsoidal heights, as GNSS reports them
    UNKNOWN = "unknown"                  # neither the file nor the user says

    @classmethod
    def parse(cls, value: "str | VerticalDatum | None") -> "VerticalDatum | None":
        """Accept an enum member, its value (case-insensitive) or None; raise ConfigurationError otherwise."""
        if value is None or isinstance(value, VerticalDatum):
            return value
        text = str(value).strip().lower().replace("_", "-")
        for member in cls:
            if text in (member.value, member.name.lower().replace("_", "-")):
                return member
        choices = ", ".join(m.value for m in cls)
        raise ConfigurationError(f"vertical datum {value!r} is not one of: {choices}")


def datum_from_crs(crs: CRS | None) -> VerticalDatum | None:
    """The vertical datum a CRS states (compound/vertical/3-D geographic), or None if it states none."""
    if crs is None:
        return None
    parts = crs.sub_crs_list if crs.is_compound else [crs]
    for part in parts:
        if part.is_vertical:
            name = f"{part.name} {part.datum.name if part.datum else ''}".lower().replace(" ", "")
            if "egm96" in name:
                return VerticalDatum.EGM96
            if "egm2008" in name or "egm08" in name:
                return VerticalDatum.EGM2008
            return VerticalDatum.ORTHOMETRIC
        datum_name = part.datum.name if part.datum else ""
        if part.is_geographic and len(part.axis_info) == 3 and ("WGS 84" in datum_name or "World Geodetic System 1984" in datum_name):
            return VerticalDatum.WGS84_ELLIPSOID
    return None


_GEOID_CRS = {VerticalDatum.EGM96: "EPSG:4326+5773", VerticalDatum.EGM2008: "EPSG:4326+3855"}


def geoid_grid_available(datum: VerticalDatum) -> bool:
    """True if PROJ has a grid to turn ``datum`` heights into WGS84 ellipsoidal heights on this machine."""
    if datum is VerticalDatum.WGS84_ELLIPSOID:
        return True
    source = _GEOID_CRS.get(datum)
    if source is None:
        return False
    from pyproj.transformer import TransformerGroup

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # pyproj warns when the best operation's grid is missing
        group = TransformerGroup(source, "EPSG:4979", always_xy=True)
    return bool(group.best_available and group.transformers
                and "ballpark" not in group.transformers[0].description.lower())
