"""KML 2.2 (OGC 07-147r2) and KMZ routes: the format of the seed paper's mission files.

* The route is the line geometry (``LineString``, or Google's ``gx:Track`` with ``gx:coord``) of
  ONE Placemark; several lines in that Placemark's ``MultiGeometry`` are joined in document order.
  Line geometries in more than one Placemark are an error (which one is the route?).
* Without any line, the route is the ``Point`` Placemarks in document order ("Placemark 'WP2'").
  When a line exists, Point Placemarks (e.g. the per-item balloons QGroundControl exports beside
  its "Flight Path") and Polygons are listed in ``Mission.skipped``.
* ``coordinates`` are whitespace-separated ``lon,lat[,alt]`` tuples, possibly over several lines.
* ``altitudeMode`` (KML or ``gx:``) of the geometry: ``relativeToGround`` and
  ``relativeToSeaFloor`` (over land: above ground) -> TERRAIN; ``absolute`` -> AMSL (KML: "above
  sea level"); ``clampToGround`` (the KML default) and ``clampToSeaFloor`` -> UNSPECIFIED, alt None,
  because KML says the altitude is then ignored.
* Elements are matched by local name, so the KML 2.2 namespace, Google's older 2.0 / 2.1
  namespaces and files without a namespace all work. KMZ is a zip holding ``doc.kml`` (or, if
  absent, its first ``.kml`` entry).
"""

from __future__ import annotations

import codecs
import io
import lzma
import re
import zipfile
import zlib
import xml.etree.ElementTree as ET
from pathlib import Path

from terrafollow.errors import MissionError
from terrafollow.mission._text import MAX_DOCUMENT_BYTES, one_line
from terrafollow.mission.model import AltitudeFrame, Mission, Waypoint, make_waypoint

_ALTITUDE_MODES = {
    "relativetoground": AltitudeFrame.TERRAIN,
    "relativetoseafloor": AltitudeFrame.TERRAIN,
    "absolute": AltitudeFrame.AMSL,
    "clamptoground": AltitudeFrame.UNSPECIFIED,
    "clamptoseafloor": AltitudeFrame.UNSPECIFIED,
}
_LINE_TAGS = ("LineString", "Track")
_COMMA = re.compile(r"\s*,\s*")


def _local(tag: object) -> str:
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _child(element: ET.Element, name: str) -> ET.Element | None:
    for child in element:
        if _local(child.tag) == name:
            return child
    return None


def _text(element: ET.Element | None) -> str:
    return (element.text or "").strip() if element is not None else ""


_DECLARED_ENCODING = re.compile(rb"""^\s*<\?xml[^>]*?\sencoding\s*=\s*["']([^"']*)["']""")


def parse_xml(data: bytes, path: str, what: str) -> ET.Element:
    """Root element of an XML document; MissionError with line/column on a syntax error.

    Expat decodes UTF-8, UTF-16, ISO-8859-1, ASCII and Python's single-byte codecs itself; a document
    declaring another text encoding Python knows (Shift_JIS, UTF-32, ...) is decoded by Python first.
    An encoding no codec knows (``encoding="UTF-Z"``) is a MissionError naming it.
    """
    try:
        return _fromstring(data, path, what)
    except (LookupError, ValueError):  # expat has no decoder for the declared encoding
        pass
    declared = _DECLARED_ENCODING.match(data[:1024])
    encoding = declared.group(1).decode("ascii", "replace") if declared else "(undeclared)"
    try:
        if not codecs.lookup(encoding)._is_text_encoding:
            raise LookupError(encoding)
        text = data.decode(encoding)
    except LookupError:
        raise MissionError(f"the XML declaration names encoding {encoding!r}, which is not a known text encoding; "
                           f"not a readable {what} file", path=path, location="line 1") from None
    except UnicodeError as exc:
        raise MissionError(f"not {encoding} text as its XML declaration says ({exc})", path=path, location="line 1") from None
    return _fromstring(text, path, what)


def _fromstring(data: bytes | str, path: str, what: str) -> ET.Element:
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        line, column = exc.position
        raise MissionError(f"not well-formed XML, not a {what} file ({exc})", path=path, location=f"line {line}, column {column}") from None


# what zipfile raises on damaged archives: its own errors, bad offsets and sizes (ValueError, EOFError),
# unsupported versions or methods (NotImplementedError), encrypted entries (RuntimeError), bad streams
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, RuntimeError,
               NotImplementedError, zlib.error, lzma.LZMAError)


def _kmz_document(data: bytes, path: str) -> bytes:
    """The KML document of a KMZ; MissionError for a damaged archive or one inflating past MAX_DOCUMENT_BYTES."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except _ZIP_ERRORS as exc:  # a damaged directory, an unknown zip version
        raise MissionError(f"not a KMZ (zip) archive: {exc}", path=path) from None
    with archive:
        names = [n for n in archive.namelist() if n.lower().endswith(".kml")]
        if not names:
            raise MissionError("KMZ archive holds no .kml file", path=path)
        chosen = next((n for n in names if n.lower() == "doc.kml"), names[0])
        try:
            with archive.open(chosen) as member:
                document = member.read(MAX_DOCUMENT_BYTES + 1)
        except _ZIP_ERRORS as exc:
            raise MissionError(f"cannot read {chosen!r} from the KMZ archive: {exc}", path=path) from None
        if len(document) > MAX_DOCUMENT_BYTES:
            raise MissionError(f"{chosen!r} in the KMZ archive inflates to more than {MAX_DOCUMENT_BYTES} bytes, "
                               "far too large for a mission (a zip bomb?)", path=path)
        return document


def _frame(geometry: ET.Element, path: str, location: str) -> AltitudeFrame:
    mode = _text(_child(geometry, "altitudeMode")) or "clampToGround"
    frame = _ALTITUDE_MODES.get(mode.lower())
    if frame is None:
        raise MissionError(f"unknown altitudeMode {mode!r}", path=path, location=location)
    return frame


def _tuples(geometry: ET.Element, path: str, location: str) -> list[tuple[str, list[str]]]:
    """(label, [lon, lat(, alt)]) strings of a LineString / Point / gx:Track."""
    if _local(geometry.tag) == "Track":
        coords = [c for c in geometry if _local(c.tag) == "coord"]
        return [(f"gx:coord {k}", _text(c).split()) for k, c in enumerate(coords, start=1)]
    text = _COMMA.sub(",", _text(_child(geometry, "coordinates")))
    return [(f"coordinate {k}", t.split(",")) for k, t in enumerate(text.split(), start=1)]


def _waypoints(geometry: ET.Element, path: str, label: str, single: bool) -> list[Waypoint]:
    frame = _frame(geometry, path, label)
    tuples = _tuples(geometry, path, label)
    if not tuples:
        raise MissionError(f"{_local(geometry.tag)} has no coordinates", path=path, location=label)
    if single and len(tuples) != 1:
        raise MissionError(f"Point has {len(tuples)} coordinate tuples, expected one", path=path, location=label)
    waypoints = []
    for k, (tuple_label, parts) in enumerate(tuples, start=1):
        source = label if single else f"{label} point {k}"
        if len(parts) not in (2, 3):
            raise MissionError(f"{tuple_label} {','.join(parts)!r} is not lon,lat[,alt]", path=path, location=source)
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise MissionError(f"{tuple_label} {','.join(parts)!r} is not lon,lat[,alt] numbers", path=path, location=source) from None
        lon, lat = values[0], values[1]
        alt = values[2] if len(values) == 3 and frame is not AltitudeFrame.UNSPECIFIED else None
        waypoints.append(make_waypoint(path, lat, lon, alt, frame if alt is not None else AltitudeFrame.UNSPECIFIED, None, source))
    return waypoints


def _placemarks(root: ET.Element, path: str) -> list[ET.Element]:
    """Placemarks in document order; a Placemark inside another is an error (KML nests Features only
    in a Document or Folder), which also keeps the per-Placemark searches below linear in the file size."""
    found: list[ET.Element] = []
    stack: list[tuple[ET.Element, bool]] = [(root, False)]
    while stack:
        element, inside = stack.pop()
        is_placemark = _local(element.tag) == "Placemark"
        if is_placemark:
            if inside:
                raise MissionError("a Placemark inside another Placemark; KML holds Placemarks in a Document or Folder",
                                   path=path, location=f"Placemark #{len(found) + 1}")
            found.append(element)
        stack.extend((child, inside or is_placemark) for child in reversed(element))
    return found


def read_kml(data: bytes, path: str) -> Mission:
    """Read a KML or KMZ file's bytes (a zip is read as KMZ); see the module docstring."""
    is_kmz = data[:4] == b"PK\x03\x04"
    if is_kmz:
        data = _kmz_document(data, path)
    root = parse_xml(data, path, "KML")
    if _local(root.tag) != "kml":
        raise MissionError(f"root element is <{_local(root.tag)}>, not <kml>", path=path)

    placemarks = _placemarks(root, path)
    labelled = []
    for k, placemark in enumerate(placemarks, start=1):
        name = one_line(_text(_child(placemark, "name")))
        labelled.append((f"Placemark '{name}'" if name else f"Placemark #{k}", placemark))

    line_marks = [(label, pm, [g for g in pm.iter() if _local(g.tag) in _LINE_TAGS]) for label, pm in labelled]
    line_marks = [entry for entry in line_marks if entry[2]]
    skipped: list[tuple[str, str]] = []
    waypoints: list[Waypoint] = []
    if len(line_marks) > 1:
        names = ", ".join(label for label, _, _ in line_marks)
        raise MissionError(f"several Placemarks hold a route line ({names}); keep the one to fly", path=path)
    if line_marks:
        route_label, route_pm, lines = line_marks[0]
        for n, line in enumerate(lines, start=1):
            label = route_label if len(lines) == 1 else f"{route_label} {_local(line.tag)} {n}"
            waypoints.extend(_waypoints(line, path, label, single=False))
        for label, pm in labelled:
            kinds = sorted({_local(g.tag) for g in pm.iter() if _local(g.tag) in ("Point", "Polygon")})
            if kinds:
                skipped.append((label, f"{'/'.join(kinds)} ignored: the route is the line in {route_label}"))
    else:
        for label, pm in labelled:
            points = [g for g in pm.iter() if _local(g.tag) == "Point"]
            for n, point in enumerate(points, start=1):
                point_label = label if len(points) == 1 else f"{label} Point {n}"
                waypoints.extend(_waypoints(point, path, point_label, single=True))
            if not points and any(_local(g.tag) == "Polygon" for g in pm.iter()):
                skipped.append((label, "Polygon is an area, not a route"))
    if not waypoints:
        raise MissionError("no LineString, gx:Track or Point Placemark: the KML holds no route", path=path)

    document = next((e for e in root.iter() if _local(e.tag) in ("Document", "Folder")), None)
    name = _text(_child(document, "name")) if document is not None else ""
    return Mission(
        path=path,
        waypoints=tuple(waypoints),
        name=name or Path(path).stem,
        format="kmz" if is_kmz else "kml",
        skipped=tuple(skipped),
    )
