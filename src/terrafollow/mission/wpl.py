"""``QGC WPL`` plain-text missions (``.waypoints`` / ``.txt``) as Mission Planner, MAVProxy and
ArduPilot's test suite write them (mavlink.io "Mission Plain-Text File Format").

Line 1 is ``QGC WPL <version>``; every other non-blank line is one item of 12 fields separated by
tabs (any whitespace is accepted)::

    INDEX CURRENT_WP COORD_FRAME COMMAND PARAM1 PARAM2 PARAM3 PARAM4 X/LAT Y/LON Z/ALT AUTOCONTINUE

In version 110 (ArduPilot) the first item is the home position (sequence number 0, frame 0,
AMSL), not a waypoint; home is None when its lat/lon are 0, 0, and there is no home line when
the first item's INDEX is not 0. Version 120 (old QGroundControl)
has no home item. Like pymavlink's MAVWPLoader and the ground stations, the loader numbers items
by their order (home = 0), which is what DO_JUMP targets refer to; the INDEX column is checked to
be an integer but not used. Lines starting with ``#`` are comments (pymavlink accepts them) and
blank lines are ignored. The items then follow the rules of
:mod:`terrafollow.mission.mavlink_items`. Sources are "line N" (1-based, the header is line 1).
"""

from __future__ import annotations

import math

from terrafollow.errors import MissionError
from terrafollow.mission._text import decode_text, parse_float
from terrafollow.mission.mavlink_items import FRAMES, MissionItem, convert_items, frame_name
from terrafollow.mission.model import Mission, make_waypoint

_FIELDS = 12
_VERSIONS = ("110", "120")


def _int_field(text: str, what: str, path: str, location: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise MissionError(f"{what} {text!r} is not a number", path=path, location=location) from None
    if not math.isfinite(value) or value != int(value):
        raise MissionError(f"{what} {text!r} is not an integer", path=path, location=location)
    return int(value)


def read_wpl(data: bytes, path: str) -> Mission:
    """Read a ``QGC WPL 110`` / ``120`` file's bytes; see the module docstring."""
    text = decode_text(data, path, "QGC WPL text mission")
    lines = text.splitlines()
    header = lines[0].split() if lines else []
    if len(header) != 3 or header[:2] != ["QGC", "WPL"] or header[2] not in _VERSIONS:
        found = lines[0].strip()[:60] if lines else ""
        hint = " (for a CSV table pass format='csv')" if "," in found or ";" in found else ""
        raise MissionError(f"expected the header 'QGC WPL 110' (or 120), found {found!r}{hint}", path=path, location="line 1")
    has_home = header[2] == "110"

    home = None
    items: list[MissionItem] = []
    seq = 0 if has_home else 1
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        location = f"line {number}"
        fields = line.split()
        if len(fields) != _FIELDS:
            raise MissionError(
                f"expected {_FIELDS} fields (INDEX CURRENT_WP COORD_FRAME COMMAND PARAM1-4 LAT LON ALT AUTOCONTINUE), got {len(fields)}",
                path=path, location=location)
        index = _int_field(fields[0], "INDEX", path, location)
        if has_home and seq == 0 and index != 0:
            has_home, seq = False, 1
        frame = _int_field(fields[2], "COORD_FRAME", path, location)
        command = _int_field(fields[3], "COMMAND", path, location)
        names = ("PARAM1", "PARAM2", "PARAM3", "PARAM4", "LAT", "LON", "ALT")
        params = tuple(parse_float(f, n, path, location) for f, n in zip(fields[4:11], names))
        _int_field(fields[1], "CURRENT_WP", path, location)
        _int_field(fields[11], "AUTOCONTINUE", path, location)
        if has_home and seq == 0:
            lat, lon, alt = params[4], params[5], params[6]
            if not (lat == 0.0 and lon == 0.0):
                if frame not in FRAMES:
                    raise MissionError(f"home in {frame_name(frame)}: expected a global frame (0, AMSL)", path=path, location=location)
                home = make_waypoint(path, lat, lon, None if math.isnan(alt) else alt, FRAMES[frame], None, f"{location} (home)", command)
        else:
            items.append(MissionItem(seq, command, frame, params, location))  # type: ignore[arg-type]
        seq += 1
    if not items:
        raise MissionError("no mission items after the header" + (" and the home line" if has_home else ""), path=path)
    return convert_items(items, path, None).mission(path, "wpl", home)
