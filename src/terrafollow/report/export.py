"""The flown 3-D track for Google Earth and other viewers: KML, GPX or CZML, every row, per-point AGL.

* KML: a ``gx:Track`` (``altitudeMode absolute``: metres above mean sea level, Google Earth's
  geoid) with ``when`` per point and ``ExtendedData`` arrays ``agl_m``, ``ground_m``, ``error_m``.
* GPX 1.1: one ``trk`` of ``trkpt`` with ``ele`` (mean sea level) and ``time``; AGL, ground
  and controller error in ``extensions`` (namespace ``urn:terrafollow:gpx:1``).
* CZML (Cesium): a document packet with the clock, and a track packet with a sampled
  ``position.cartographicDegrees`` (heights above the WGS84 *ellipsoid*, as CZML defines them)
  and sampled ``properties`` ``agl_m``, ``ground_m``, ``error_m``.

Heights come from the log in the DEM's vertical datum. Where a format wants another datum the
heights are converted with PROJ's geoid grid when this machine has it; otherwise they are written
unchanged and the file's description (and :attr:`Export.note`) says by how much they may be off.
Logs hold time since start only; the absolute times are ``start`` plus the log's ``t_s``.
"""

from __future__ import annotations

import json
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pyproj import Transformer

import terrafollow
from terrafollow.errors import ConfigurationError
from terrafollow.report.run import Run
from terrafollow.terrain.datum import VerticalDatum, geoid_grid_available

FORMATS = ("kml", "gpx", "czml")
KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"
GPX_NS = "http://www.topografix.com/GPX/1/1"
TF_NS = "urn:terrafollow:gpx:1"
_GEOID_CRS = {VerticalDatum.EGM96: "EPSG:4326+5773", VerticalDatum.EGM2008: "EPSG:4326+3855"}
_MSL = (VerticalDatum.EGM96, VerticalDatum.EGM2008, VerticalDatum.ORTHOMETRIC)


@dataclass(frozen=True)
class Export:
    """A written track: ``path``, number of ``points``, and ``note`` on its heights (None if exact)."""

    path: Path
    points: int
    note: str | None


def _to_ellipsoid(datum: VerticalDatum, lat: NDArray, lon: NDArray, h: NDArray, inverse: bool = False) -> NDArray:
    src = _GEOID_CRS[datum]
    pair = ("EPSG:4979", src) if inverse else (src, "EPSG:4979")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        t = Transformer.from_crs(*pair, always_xy=True)
    return np.asarray(t.transform(lon, lat, h)[2], float)


def export_heights(datum: VerticalDatum, lat: NDArray, lon: NDArray, h: NDArray, want: str
                   ) -> tuple[NDArray[np.float64], str | None]:
    """Heights ``h`` (m, ``datum``) for a format that wants ``"msl"`` or ``"ellipsoid"`` heights, and a note
    when they could not be converted exactly."""
    if want == "msl":
        if datum in _MSL:
            return h, None
        if datum is VerticalDatum.WGS84_ELLIPSOID and geoid_grid_available(VerticalDatum.EGM96):
            return _to_ellipsoid(VerticalDatum.EGM96, lat, lon, h, inverse=True), None
        if datum is VerticalDatum.UNKNOWN:
            return h, "the DEM's vertical datum is unknown: heights are written as the log has them, maybe not above mean sea level"
        return h, (f"heights are the DEM's ({datum.value}), not above mean sea level: off by the local geoid "
                   "height (tens of metres) because no geoid grid is installed for PROJ")
    if datum is VerticalDatum.WGS84_ELLIPSOID:
        return h, None
    if datum in _GEOID_CRS and geoid_grid_available(datum):
        return _to_ellipsoid(datum, lat, lon, h), None
    return h, (f"heights are above the DEM's datum ({datum.value}), not the WGS84 ellipsoid CZML expects: the "
               "track shows too low or high by the local geoid height (e.g. about +50 m in Spain); install PROJ's "
               "geoid grid (us_nga_egm96_15.tif) to convert")


def _datum(run: Run) -> VerticalDatum:
    """The datum of the run's heights: as recorded, else its DEM's, else unknown."""
    if run.datum in {d.value for d in VerticalDatum}:
        return VerticalDatum.parse(run.datum)
    if run.dem is not None:
        with run.dem.open() as terrain:
            return terrain.vertical_datum
    return VerticalDatum.UNKNOWN


def _iso(t: datetime) -> str:
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-4] + "Z"


def default_start(run: Run) -> datetime:
    """Start time when none is given: the log file's modification time less the flight's duration."""
    path = Path(run.source)
    end = datetime.fromtimestamp(path.stat().st_mtime, timezone.utc) if path.is_file() else datetime.now(timezone.utc)
    return end - timedelta(seconds=float(run.log.t_s[-1] - run.log.t_s[0]))


def export_track(run: Run, fmt: str, out_path: str | Path, start: datetime | None = None) -> Export:
    """Write the mission-leg track of ``run`` as ``fmt`` (kml, gpx or czml) to ``out_path``."""
    if fmt not in FORMATS:
        raise ConfigurationError(f"track format {fmt!r} is not one of {', '.join(FORMATS)}")
    start = start or default_start(run)
    if start.tzinfo is None:
        raise ConfigurationError(f"start time {start.isoformat()} needs a time zone (e.g. ...Z or +02:00)")
    log = run.leg_log
    datum = _datum(run)
    t = log.t_s - log.t_s[0]
    want = "ellipsoid" if fmt == "czml" else "msl"
    h, note = export_heights(datum, log.lat_deg, log.lon_deg, log.alt_m, want)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    wanted = "not recorded" if run.target_agl_m is None else f"{run.target_agl_m:g} m"
    desc = (f"{run.label}: {len(log)} points every {period:.1f} s from {run.source}; wanted height above the DEM "
            f"ground {wanted}; DEM datum {datum.value}; times = {_iso(start)} + the log's t_s. "
            f"Made by terrafollow {terrafollow.__version__}." + (f" NOTE: {note}." if note else ""))
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = {"kml": _kml, "gpx": _gpx, "czml": _czml}[fmt]
    writer(out, run, start, t, h, desc)
    return Export(out, len(log), note)


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    el = ET.SubElement(parent, tag, attrib)
    if text is not None:
        el.text = text
    return el


_EXTRA = (("agl_m", "height above the DEM ground (m)"), ("ground_m", "DEM ground height (m, DEM datum)"),
          ("error_m", "controller error: reference - altitude (m)"))


def _kml(out: Path, run: Run, start: datetime, t: NDArray, h: NDArray, desc: str) -> None:
    ET.register_namespace("", KML_NS)
    ET.register_namespace("gx", GX_NS)
    k, gx = f"{{{KML_NS}}}", f"{{{GX_NS}}}"
    log = run.leg_log
    root = ET.Element(k + "kml")
    doc = _sub(root, k + "Document")
    _sub(doc, k + "name", f"terrafollow: {run.label}")
    _sub(doc, k + "description", desc)
    schema = _sub(doc, k + "Schema", id="terrafollow_track", name="terrafollow_track")
    for name, label in _EXTRA:
        field = _sub(schema, gx + "SimpleArrayField", name=name, type="float")
        _sub(field, k + "displayName", label)
    style = _sub(doc, k + "Style", id="track")
    _sub(_sub(style, k + "LineStyle"), k + "color", "ffbf5f1f")
    _sub(style.find(k + "LineStyle"), k + "width", "3")
    place = _sub(doc, k + "Placemark")
    _sub(place, k + "name", run.label)
    _sub(place, k + "styleUrl", "#track")
    track = _sub(place, gx + "Track")
    _sub(track, k + "altitudeMode", "absolute")
    for dt in t:
        _sub(track, k + "when", _iso(start + timedelta(seconds=float(dt))))
    for lon, lat, alt in zip(log.lon_deg, log.lat_deg, h):
        _sub(track, gx + "coord", f"{lon:.7f} {lat:.7f} {alt:.2f}")
    data = _sub(_sub(track, k + "ExtendedData"), k + "SchemaData", schemaUrl="#terrafollow_track")
    for name, _ in _EXTRA:
        arr = _sub(data, gx + "SimpleArrayData", name=name)
        for v in getattr(log, name):
            _sub(arr, gx + "value", f"{v:.2f}")
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)


def _gpx(out: Path, run: Run, start: datetime, t: NDArray, h: NDArray, desc: str) -> None:
    ET.register_namespace("", GPX_NS)
    ET.register_namespace("tf", TF_NS)
    g, tf = f"{{{GPX_NS}}}", f"{{{TF_NS}}}"
    log = run.leg_log
    root = ET.Element(g + "gpx", version="1.1", creator=f"terrafollow {terrafollow.__version__}")
    meta = _sub(root, g + "metadata")
    _sub(meta, g + "name", f"terrafollow: {run.label}")
    _sub(meta, g + "desc", desc)
    _sub(meta, g + "time", _iso(start))
    trk = _sub(root, g + "trk")
    _sub(trk, g + "name", run.label)
    seg = _sub(trk, g + "trkseg")
    for i in range(len(log)):
        pt = _sub(seg, g + "trkpt", lat=f"{log.lat_deg[i]:.7f}", lon=f"{log.lon_deg[i]:.7f}")
        _sub(pt, g + "ele", f"{h[i]:.2f}")
        _sub(pt, g + "time", _iso(start + timedelta(seconds=float(t[i]))))
        ext = _sub(pt, g + "extensions")
        for name, _ in _EXTRA:
            _sub(ext, tf + name, f"{getattr(log, name)[i]:.2f}")
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)


def _czml(out: Path, run: Run, start: datetime, t: NDArray, h: NDArray, desc: str) -> None:
    log = run.leg_log
    begin, end = _iso(start), _iso(start + timedelta(seconds=float(t[-1])))
    interval = f"{begin}/{end}"
    position = np.column_stack([np.round(t, 3), np.round(log.lon_deg, 7), np.round(log.lat_deg, 7), np.round(h, 2)])

    def sampled(values: NDArray) -> dict:
        return {"epoch": begin, "number": np.column_stack([np.round(t, 3), np.round(values, 2)]).ravel().tolist()}

    packets = [
        {"id": "document", "name": f"terrafollow: {run.label}", "version": "1.0", "description": desc,
         "clock": {"interval": interval, "currentTime": begin, "multiplier": 10, "range": "LOOP_STOP",
                   "step": "SYSTEM_CLOCK_MULTIPLIER"}},
        {"id": "track", "name": run.label, "availability": interval, "description": desc,
         "position": {"epoch": begin, "interpolationAlgorithm": "LINEAR", "interpolationDegree": 1,
                      "cartographicDegrees": position.ravel().tolist()},
         "path": {"material": {"solidColor": {"color": {"rgba": [31, 95, 191, 255]}}}, "width": 3,
                  "leadTime": 0, "trailTime": float(t[-1]) + 1.0, "resolution": 1},
         "point": {"pixelSize": 8, "color": {"rgba": [209, 73, 91, 255]},
                   "outlineColor": {"rgba": [255, 255, 255, 255]}, "outlineWidth": 1},
         "properties": {name: sampled(getattr(log, name)) for name, _ in _EXTRA}},
    ]
    out.write_text(json.dumps(packets, separators=(",", ":")))
