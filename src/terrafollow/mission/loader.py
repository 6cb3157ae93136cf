"""``load_mission``: pick the reader from the format or the file extension."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from terrafollow.errors import MissionError
from terrafollow.mission._text import MAX_DOCUMENT_BYTES
from terrafollow.mission.csv_table import read_csv
from terrafollow.mission.gpx import read_gpx
from terrafollow.mission.kml import read_kml
from terrafollow.mission.model import Mission
from terrafollow.mission.qgc_plan import read_plan
from terrafollow.mission.wpl import read_wpl

READERS: dict[str, Callable[[bytes, str], Mission]] = {
    "plan": read_plan,
    "wpl": read_wpl,
    "kml": read_kml,
    "kmz": read_kml,
    "gpx": read_gpx,
    "csv": read_csv,
}
EXTENSIONS = {
    ".plan": "plan",
    ".waypoints": "wpl",
    ".txt": "wpl",
    ".kml": "kml",
    ".kmz": "kmz",
    ".gpx": "gpx",
    ".csv": "csv",
}


def load_mission(path: str | os.PathLike[str], format: str | None = None) -> Mission:
    """Read a mission file into a :class:`Mission` of navigation waypoints in flight order.

    ``format``: "plan" (QGroundControl JSON), "wpl" (QGC WPL 110/120 text, Mission Planner /
    ArduPilot ``.waypoints``), "kml", "kmz", "gpx" or "csv" (an extension such as "waypoints"
    also works); None picks it from the extension (.plan, .waypoints/.txt, .kml, .kmz, .gpx,
    .csv). Raises :class:`MissionError` naming the file and the line or item for a missing,
    unreadable or malformed file.
    """
    name = os.fspath(path)
    if format is None:
        suffix = Path(name).suffix.lower()
        if suffix not in EXTENSIONS:
            known = ", ".join(EXTENSIONS)
            raise MissionError(f"unknown mission file extension {suffix or '(none)'!r}; known: {known} (or pass format=)", path=name)
        format = EXTENSIONS[suffix]
    key = format.lower().lstrip(".")
    reader = READERS.get(key) or READERS.get(EXTENSIONS.get(f".{key}", ""))
    if reader is None:
        raise MissionError(f"unknown mission format {format!r}; known: {', '.join(READERS)}", path=name)
    try:
        with open(name, "rb") as f:  # read at most the limit: the size of a device or pipe is unknown beforehand
            data = f.read(MAX_DOCUMENT_BYTES + 1)
    except FileNotFoundError:
        raise MissionError("no such file", path=name) from None
    except IsADirectoryError:
        raise MissionError("is a directory, not a mission file", path=name) from None
    except OSError as exc:
        raise MissionError(f"cannot read: {exc.strerror or exc}", path=name) from None
    if len(data) > MAX_DOCUMENT_BYTES:
        raise MissionError(f"more than {MAX_DOCUMENT_BYTES} bytes: far too large for a mission file", path=name)
    if not data.strip():
        raise MissionError("file is empty", path=name)
    return reader(data, name)
