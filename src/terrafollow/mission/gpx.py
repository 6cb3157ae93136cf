"""GPX 1.0 / 1.1 (topografix.com) routes, tracks and waypoints.

The route is chosen as: the ``rte`` (its ``rtept`` in order) if there is one, else the ``trk``
(all its ``trkseg`` joined in order), else the ``wpt`` list in document order. More than one
``rte`` (or, without a route, more than one ``trk``) is an error: which one is the mission?
Whatever is not the route (waypoints beside a route, tracks) is listed in ``Mission.skipped``.
``ele`` is AMSL (metres); a point without ``ele`` has no altitude. GPX has no planned speed.
Sources are "rtept 3", "trkpt 12" or "wpt 2" (1-based in the chosen route).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from terrafollow.errors import MissionError
from terrafollow.mission._text import one_line
from terrafollow.mission.kml import parse_xml
from terrafollow.mission.model import AltitudeFrame, Mission, Waypoint, make_waypoint


def _local(tag: object) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _children(element: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in element if _local(c.tag) == name]


def _name(element: ET.Element) -> str:
    names = _children(element, "name")
    return (names[0].text or "").strip() if names else ""


def _point(element: ET.Element, path: str, source: str) -> Waypoint:
    values = []
    for key in ("lat", "lon"):
        raw = element.get(key)
        if raw is None:
            raise MissionError(f"<{_local(element.tag)}> has no '{key}' attribute", path=path, location=source)
        try:
            values.append(float(raw))
        except ValueError:
            raise MissionError(f"{key} {raw!r} is not a number", path=path, location=source) from None
    alt = None
    ele = _children(element, "ele")
    if ele and (ele[0].text or "").strip():
        try:
            alt = float(ele[0].text)
        except ValueError:
            raise MissionError(f"ele {ele[0].text!r} is not a number", path=path, location=source) from None
    frame = AltitudeFrame.AMSL if alt is not None else AltitudeFrame.UNSPECIFIED
    return make_waypoint(path, values[0], values[1], alt, frame, None, source)


def read_gpx(data: bytes, path: str) -> Mission:
    """Read a GPX file's bytes; see the module docstring for the choice of route."""
    root = parse_xml(data, path, "GPX")
    if _local(root.tag) != "gpx":
        raise MissionError(f"root element is <{_local(root.tag)}>, not <gpx>", path=path)
    routes = _children(root, "rte")
    tracks = _children(root, "trk")
    wpts = _children(root, "wpt")
    skipped: list[tuple[str, str]] = []

    def several(kind: str, elements: list[ET.Element]) -> MissionError:
        names = ", ".join(f"'{one_line(_name(e))}'" if _name(e) else f"#{k}" for k, e in enumerate(elements, start=1))
        return MissionError(f"{len(elements)} <{kind}> elements ({names}); keep the one to fly", path=path)

    if routes:
        if len(routes) > 1:
            raise several("rte", routes)
        chosen, kind = routes[0], "rtept"
        points = _children(chosen, "rtept")
        label = "rte"
    elif tracks:
        if len(tracks) > 1:
            raise several("trk", tracks)
        chosen, kind = tracks[0], "trkpt"
        points = [p for seg in _children(chosen, "trkseg") for p in _children(seg, "trkpt")]
        label = "trk"
    elif wpts:
        chosen, kind, points, label = root, "wpt", wpts, "wpt list"
    else:
        raise MissionError("no <rte>, <trk> or <wpt>: the GPX holds no route", path=path)
    if not points:
        raise MissionError(f"<{label}> has no <{kind}> points", path=path, location=label)
    route_name = _name(chosen) if chosen is not root else ""
    what = f"{label} '{one_line(route_name)}'" if route_name else label
    if kind != "wpt":
        skipped += [(f"wpt {k}", f"waypoint ignored: the route is the {what}") for k in range(1, len(wpts) + 1)]
    if kind == "rtept":
        skipped += [(f"trk {k}", f"track ignored: the route is the {what}") for k in range(1, len(tracks) + 1)]
    waypoints = tuple(_point(p, path, f"{kind} {k}") for k, p in enumerate(points, start=1))
    metadata = _children(root, "metadata")
    name = route_name or (_name(metadata[0]) if metadata else "") or _name(root)
    return Mission(path=path, waypoints=waypoints, name=name or Path(path).stem, format="gpx", skipped=tuple(skipped))
