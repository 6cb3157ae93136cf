"""Plain CSV waypoint tables: one row per waypoint, in flight order.

The first non-comment line is the header; columns are matched case-insensitively:

* latitude: ``lat``, ``latitude``, ``lat_deg``; longitude: ``lon``, ``lng``, ``long``,
  ``longitude``, ``lon_deg`` (WGS84 degrees, both required);
* at most one height column, whose name says its reference: ``agl_m`` (also ``agl``,
  ``height_agl_m``, ``alt_agl_m``) -> TERRAIN, ``amsl_m`` (``alt_amsl_m``) -> AMSL, ``rel_alt_m``
  (``alt_rel_m``, ``relative_alt_m``) -> RELATIVE. A bare ``alt`` / ``altitude`` / ``height`` is an
  error: its reference is unknown;
* optional ``speed_mps`` (``speed``, ``speed_m_s``): the speed to fly to that waypoint.

Other columns (names, notes) are ignored. An empty height or speed cell means "not given".
Separators ``,``, ``;`` or tab are detected from the header; with ``;`` a decimal comma
(``39,4437``) is read as a decimal point, as European spreadsheets write it. Lines starting with ``#`` and blank
lines are skipped. Sources are "line N" (1-based line number in the file).

QGroundControl's CSV export (header ``Index,Name,Latitude,Longitude,Altitude,Type,Command,Frame,
Param1..Param4``) is a MAVLink item table: its first row is the home position; QGC adds the home
altitude to every item not in frame 0, so that is subtracted again to recover param7 in the
item's own frame, and the rows then follow :mod:`terrafollow.mission.mavlink_items`.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from terrafollow.errors import MissionError
from terrafollow.mission._text import decode_text, parse_float
from terrafollow.mission.mavlink_items import FRAMES, MissionItem, convert_items
from terrafollow.mission.model import AltitudeFrame, Mission, make_waypoint

_LAT = {"lat", "latitude", "lat_deg", "latitude_deg"}
_LON = {"lon", "lng", "long", "longitude", "lon_deg", "longitude_deg"}
_HEIGHTS = {
    **dict.fromkeys(("agl_m", "agl", "height_agl_m", "alt_agl_m"), AltitudeFrame.TERRAIN),
    **dict.fromkeys(("amsl_m", "alt_amsl_m"), AltitudeFrame.AMSL),
    **dict.fromkeys(("rel_alt_m", "alt_rel_m", "relative_alt_m"), AltitudeFrame.RELATIVE),
}
_AMBIGUOUS_HEIGHTS = {"alt", "alt_m", "altitude", "altitude_m", "height", "height_m", "ele", "elevation", "z"}
_SPEED = {"speed_mps", "speed", "speed_m_s"}


def _column(header: list[str], names: set[str], what: str, path: str, required: bool) -> int | None:
    found = [i for i, h in enumerate(header) if h in names]
    if len(found) > 1:
        raise MissionError(f"several {what} columns: {', '.join(header[i] for i in found)}", path=path, location="header")
    if not found and required:
        raise MissionError(f"no {what} column (expected one of {', '.join(sorted(names))})", path=path, location="header")
    return found[0] if found else None


def _cell(row: list[str], index: int | None, what: str, path: str, location: str, decimal_comma: bool = False) -> float | None:
    if index is None or not row[index].strip():
        return None
    return parse_float(row[index], what, path, location, decimal_comma)


def read_csv(data: bytes, path: str) -> Mission:
    """Read a CSV waypoint table's bytes; see the module docstring for the columns."""
    text = decode_text(data, path, "CSV")
    rows = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise MissionError("CSV file has no header line", path=path)
    header_line = rows[0][1]
    delimiter = next((d for d in (",", ";", "\t") if d in header_line), ",")
    header = [h.strip().lower() for h in next(csv.reader([header_line], delimiter=delimiter))]
    if {"command", "frame", "latitude", "longitude", "altitude"} <= set(header):
        return _read_qgc_items(rows, header, delimiter, path)
    lat_col = _column(header, _LAT, "latitude", path, True)
    lon_col = _column(header, _LON, "longitude", path, True)
    ambiguous = [h for h in header if h in _AMBIGUOUS_HEIGHTS]
    if ambiguous:
        raise MissionError(f"column {ambiguous[0]!r} does not say what the height is measured from: name it "
                           "agl_m (above ground), amsl_m (above sea level) or rel_alt_m (above home)", path=path, location="header")
    height_col = _column(header, set(_HEIGHTS), "height", path, False)
    frame = _HEIGHTS[header[height_col]] if height_col is not None else AltitudeFrame.UNSPECIFIED
    speed_col = _column(header, _SPEED, "speed", path, False)

    waypoints = []
    for number, line in rows[1:]:
        location = f"line {number}"
        row = next(csv.reader([line], delimiter=delimiter))
        if len(row) != len(header):
            raise MissionError(f"{len(row)} fields, the header has {len(header)}", path=path, location=location)
        comma = delimiter == ";"
        lat = _cell(row, lat_col, "latitude", path, location, comma)
        lon = _cell(row, lon_col, "longitude", path, location, comma)
        if lat is None or lon is None:
            raise MissionError("latitude and longitude are required", path=path, location=location)
        height = _cell(row, height_col, header[height_col] if height_col is not None else "", path, location, comma)
        if height is not None and frame is AltitudeFrame.TERRAIN and height < 0.0:
            raise MissionError(f"height above ground {height} m is below the ground", path=path, location=location)
        speed = _cell(row, speed_col, "speed", path, location, comma)
        waypoints.append(make_waypoint(path, lat, lon, height, frame if height is not None else AltitudeFrame.UNSPECIFIED,
                                       speed, location))
    if not waypoints:
        raise MissionError("CSV file has a header but no waypoint rows", path=path)
    return Mission(path=path, waypoints=tuple(waypoints), name=Path(path).stem, format="csv")


_QGC_PARAMS = ("param1", "param2", "param3", "param4")


def _read_qgc_items(rows: list[tuple[int, str]], header: list[str], delimiter: str, path: str) -> Mission:
    """QGroundControl's CSV export: home first, then one MAVLink item per row (see module docstring)."""
    missing = [c for c in _QGC_PARAMS if c not in header]
    if missing:
        raise MissionError(f"QGroundControl CSV without columns {', '.join(missing)}", path=path, location="header")
    col = {name: header.index(name) for name in ("latitude", "longitude", "altitude", "command", "frame", *_QGC_PARAMS)}
    home = None
    home_alt = 0.0
    items = []
    for seq, (number, line) in enumerate(rows[1:]):
        location = f"line {number}"
        row = next(csv.reader([line], delimiter=delimiter))
        if len(row) != len(header):
            raise MissionError(f"{len(row)} fields, the header has {len(header)}", path=path, location=location)
        values = {}
        for name, index in col.items():
            value = _cell(row, index, name, path, location)
            values[name] = float("nan") if value is None else value
        for name in ("command", "frame"):
            if not (math.isfinite(values[name]) and values[name] == int(values[name])):
                raise MissionError(f"{name} {row[col[name]]!r} is not an integer", path=path, location=location)
        command, frame = int(values["command"]), int(values["frame"])
        lat, lon, alt = values["latitude"], values["longitude"], values["altitude"]
        if seq == 0:
            home_alt = alt
            if not (lat == 0.0 and lon == 0.0):
                home = make_waypoint(path, lat, lon, alt, FRAMES.get(frame, AltitudeFrame.AMSL), None, f"{location} (home)", command)
            continue
        param7 = alt if frame == 0 else alt - home_alt
        params = (*(values[c] for c in _QGC_PARAMS), lat, lon, param7)
        items.append(MissionItem(seq, command, frame, params, location))  # type: ignore[arg-type]
    if not items:
        raise MissionError("QGroundControl CSV has no mission items after the home row", path=path)
    return convert_items(items, path, None).mission(path, "csv", home)
