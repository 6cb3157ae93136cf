"""Property-based fuzzing (hypothesis) of every mission reader and of DEM opening.

The property: for any bytes in a file with a format's extension, ``load_mission`` returns a
:class:`Mission` (and ``Terrain.open`` an open terrain whose bounds, ``info()`` and a height query
work), or raises a :class:`TerrafollowError` whose message names the file. Any other exception, a
run longer than the per-input bound, or peak memory growing past the bound is a failure.

Inputs per format come from hypothesis strategies: mutations (bit flips, byte sets, truncation,
deletion, duplication, insertion of random bytes or of tokens that break parsers, numbers replaced
by absurd ones) of seed files (the real missions and DEMs in ``../shared/data`` when present, plus
small generated ones), and format-aware generators (random .plan JSON and QGC WPL items, CSV
tables, GPX/KML documents, KMZ archives including a zip bomb, ESRI ASCII headers such as
10^9 x 10^9 cells or a NaN cell size, small GeoTIFFs with damaged georeferencing tags).

Run: ``.venv/bin/python fuzz/fuzz_inputs.py [--count 10000] [--formats plan,kml,...]``. Each
format runs in a worker process; the parent kills a worker that spends more than ``--timeout-s``
on one input and records that input as a hang. Every failure is written under ``--failures-dir``
with a command line that replays it; the exit status is 1 if there was any failure.
Replay one input: ``fuzz/fuzz_inputs.py --replay FILE``.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import resource
import select
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
MISSION_FORMATS = ("plan", "wpl", "kml", "kmz", "gpx", "csv")
DEM_FORMATS = ("tif", "hgt", "asc")
FORMATS = MISSION_FORMATS + DEM_FORMATS
SUFFIX = {"plan": ".plan", "wpl": ".waypoints", "kml": ".kml", "kmz": ".kmz", "gpx": ".gpx", "csv": ".csv",
          "tif": ".tif", "hgt": ".hgt", "asc": ".asc"}
# SRTM tiles are recognised by their name (GDAL's SRTMHGT driver), so fuzzed .hgt files keep one.
FILE_NAME = {"hgt": "N37W004.hgt"}
MAX_RSS_GROWTH_BYTES = 1 << 30          # one input may not grow the worker's peak memory by more
ADDRESS_SPACE_LIMIT_BYTES = 12 << 30    # a backstop so a runaway allocation cannot take the machine
WORKER_CHUNK = 200                      # inputs per hypothesis run in a worker

# -- seeds --------------------------------------------------------------------------------------

_KML = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:gx="http://www.google.com/kml/ext/2.2"><Document><name>r</name>
<Placemark><name>route</name><LineString><altitudeMode>relativeToGround</altitudeMode>
<coordinates>-3.35,37.0,40 -3.31,37.05,40 -3.30,37.10,40</coordinates></LineString></Placemark>
<Placemark><name>WP1</name><Point><coordinates>-3.35,37.0,40</coordinates></Point></Placemark>
</Document></kml>
"""
_KML_TRACK = """<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:gx="http://www.google.com/kml/ext/2.2"><Document>
<Placemark><name>t</name><MultiGeometry><gx:Track><gx:altitudeMode>absolute</gx:altitudeMode><gx:coord>-3.3 37.0 1200</gx:coord>
<gx:coord>-3.31 37.01 1210</gx:coord></gx:Track><LineString><coordinates>-3.32,37.02 -3.33,37.03</coordinates></LineString></MultiGeometry></Placemark>
</Document></kml>
"""
_KML_POINTS = """<?xml version="1.0" encoding="ISO-8859-1"?>
<kml><Folder><Placemark><name>A\xe9</name><Point><altitudeMode>absolute</altitudeMode><coordinates>-0.55,39.44,300</coordinates></Point></Placemark>
<Placemark><Point><coordinates>-0.56,39.41</coordinates></Point></Placemark>
<Placemark><Polygon><outerBoundaryIs><LinearRing><coordinates>0,0 1,1 1,0 0,0</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>
</Folder></kml>
"""
_GPX = """<?xml version="1.0" encoding="UTF-8"?>
<gpx version="1.1" creator="x" xmlns="http://www.topografix.com/GPX/1/1"><metadata><name>m</name></metadata>
<wpt lat="37.0" lon="-3.3"><ele>1200</ele><name>w</name></wpt>
<rte><name>r</name><rtept lat="37.0" lon="-3.35"><ele>1000.5</ele></rtept><rtept lat="37.05" lon="-3.31"/></rte>
<trk><trkseg><trkpt lat="37.0" lon="-3.3"><ele>1</ele></trkpt></trkseg><trkseg><trkpt lat="37.1" lon="-3.2"/></trkseg></trk>
</gpx>
"""
_GPX_TRACK = """<?xml version="1.0"?>
<gpx version="1.0"><trk><name>t</name><trkseg><trkpt lat="39.44" lon="-0.55"><ele>300</ele></trkpt>
<trkpt lat="39.42" lon="-0.56"><ele>310</ele></trkpt></trkseg></trk></gpx>
"""
_WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t37.0\t-3.35\t1000\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t30\t1
2\t0\t3\t178\t1\t6\t-1\t0\t0\t0\t0\t1
3\t0\t10\t16\t0\t0\t0\t0\t37.01\t-3.34\t40\t1
4\t0\t10\t16\t0\t0\t0\t0\t37.02\t-3.33\t40\t1
5\t0\t0\t177\t3\t1\t0\t0\t0\t0\t0\t1
6\t0\t3\t21\t0\t0\t0\t0\t37.03\t-3.32\t0\t1
"""
_WPL_120 = """QGC WPL 120
# comment
1 0 3 16 0 0 0 0 37.0 -3.35 40 1
2 0 3 20 0 0 0 0 0 0 0 1
"""
_CSV = """# route
lat;lon;agl_m;speed_mps;name
37,0;-3,35;40;5;a
37,01;-3,34;;6;b
"""
_CSV_QGC = """Index,Name,Latitude,Longitude,Altitude,Type,Command,Frame,Param1,Param2,Param3,Param4
0,home,37.0,-3.35,1000,wp,16,0,0,0,0,0
1,a,37.01,-3.34,1040,wp,16,3,0,0,0,0
2,b,0,0,1030,wp,22,3,0,0,0,0
3,c,37.02,-3.33,1040,wp,21,10,0,0,0,0
"""
_CSV_PLAIN = "latitude,longitude,amsl_m\n37.0,-3.35,1000\n37.1,-3.3,1100\n"


def _plan(items: list[dict], **mission: object) -> str:
    body = {"version": 2, "items": items, "plannedHomePosition": [37.0, -3.35, 1000], "hoverSpeed": 5,
            "vehicleType": 2, "firmwareType": 3, **mission}
    return json.dumps({"fileType": "Plan", "version": 1, "groundStation": "QGroundControl", "mission": body,
                       "geoFence": {}, "rallyPoints": {}})


def _simple(command: int, frame: int, lat: float, lon: float, alt: float, jump: int, **extra: object) -> dict:
    return {"type": "SimpleItem", "command": command, "frame": frame, "doJumpId": jump, "autoContinue": True,
            "params": [0, 0, 0, None, lat, lon, alt], **extra}


_PLANS = (
    _plan([_simple(22, 3, 0, 0, 30, 1), _simple(16, 3, 37.01, -3.34, 40, 2, AltitudeMode=3, Altitude=40),
           _simple(178, 2, 0, 0, 0, 3, params=[1, 6, -1, 0, 0, 0, 0]), _simple(16, 10, 37.02, -3.33, 40, 4),
           _simple(177, 2, 0, 0, 0, 5, params=[2, 1, 0, 0, 0, 0, 0]),
           _simple(20, 2, 0, 0, 0, 6)]),
    _plan([{"type": "ComplexItem", "complexItemType": "survey", "version": 5,
            "TransectStyleComplexItem": {"CameraCalc": {"DistanceMode": 3, "DistanceToSurface": 50},
                                         "Items": [_simple(16, 3, 37.0, -3.3, 50, 1), _simple(16, 3, 37.01, -3.3, 50, 2)]}},
           {"type": "ComplexItem", "complexItemType": "fwLandingPattern", "landingApproachCoordinate": [37.1, -3.3, 60],
            "landCoordinate": [37.11, -3.3, 0], "useDoChangeSpeed": True, "finalApproachSpeed": 12}], vehicleType=1, cruiseSpeed=15),
)


@dataclass(frozen=True)
class Corpus:
    """Seed files of every format: real files from ``../shared/data`` where present, plus generated ones;
    ``bomb``: a KMZ whose KML inflates far past the mission size limit."""

    seeds: dict[str, tuple[bytes, ...]]
    bomb: bytes


def _kmz(kml: bytes, name: str = "doc.kml", extra: dict[str, bytes] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(name, kml)
        for k, v in (extra or {}).items():
            z.writestr(k, v)
    return buf.getvalue()


def zip_bomb(uncompressed_bytes: int = 1 << 30) -> bytes:
    """A KMZ whose doc.kml inflates to ``uncompressed_bytes`` (deflate at ~1000:1 for repeated bytes)."""
    buf = io.BytesIO()
    chunk = b" " * (1 << 20)
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        with z.open("doc.kml", "w", force_zip64=True) as f:
            f.write(b'<?xml version="1.0"?><kml><Document>')
            for _ in range(uncompressed_bytes >> 20):
                f.write(chunk)
            f.write(b"</Document></kml>")
    return buf.getvalue()


def _geotiffs() -> list[bytes]:
    """Small GeoTIFFs: projected and geographic, striped and tiled, int16 and float32, with nodata."""
    import numpy as np
    import rasterio
    from affine import Affine
    from rasterio.io import MemoryFile

    rng = np.random.default_rng(2022)
    out = []
    for crs, transform, dtype, extra in (
        ("EPSG:32611", Affine(30.0, 0, 380000.0, 0, -30.0, 3800000.0), "int16", {}),
        ("EPSG:4326", Affine(1 / 1200, 0, -3.5, 0, -1 / 1200, 37.2), "float32", {"tiled": True, "blockxsize": 16, "blockysize": 16}),
        ("EPSG:25830", Affine(5.0, 0, 440000.0, 0, -5.0, 4100000.0), "float32", {"compress": "deflate"}),
    ):
        data = (rng.normal(1000, 50, (24, 32))).astype(dtype)
        data[3, 4] = -32768 if dtype == "int16" else np.nan
        with MemoryFile() as mem:
            with mem.open(driver="GTiff", width=32, height=24, count=1, dtype=dtype, crs=crs, transform=transform,
                          nodata=-32768 if dtype == "int16" else None, **extra) as ds:
                ds.write(data, 1)
            out.append(bytes(mem.read()))
    del rasterio
    return out


_ASC = """ncols 6
nrows 4
xllcorner 440000
yllcorner 4100000
cellsize 5
NODATA_value -9999
1 2 3 4 5 6
2 3 4 5 6 7
3 4 -9999 6 7 8
4 5 6 7 8 9
"""


def build_corpus(bomb_bytes: int = 1 << 30) -> Corpus:
    """Seeds for every format (``../shared/data`` files are read in place, never copied into the repo),
    and a zip bomb inflating to ``bomb_bytes``."""
    def shared(pattern: str) -> list[bytes]:
        return [p.read_bytes() for p in sorted(SHARED.glob(pattern))] if SHARED.is_dir() else []

    kml = shared("missions/*.kml") + [_KML.encode(), _KML_TRACK.encode(), _KML_POINTS.encode("latin-1")]
    seeds = {
        "plan": [p.encode() for p in _PLANS],
        "wpl": [_WPL.encode(), _WPL_120.encode()],
        "kml": kml,
        "kmz": [_kmz(k) for k in kml[:2]] + [_kmz(_KML.encode(), "routes/a.kml", {"images/x.png": b"\x89PNG"})],
        "gpx": [_GPX.encode(), _GPX_TRACK.encode()],
        "csv": [_CSV.encode(), _CSV_QGC.encode(), _CSV_PLAIN.encode()],
        "tif": shared("dem/*.tif") + _geotiffs(),
        "hgt": shared("dem/N37W004.hgt") or [b"\x00\x01" * (1201 * 1201)],
        "asc": shared("dem/*.asc") + [_ASC.encode()],
    }
    return Corpus({k: tuple(v) for k, v in seeds.items()}, zip_bomb(bomb_bytes))


# -- strategies ---------------------------------------------------------------------------------

_TOKENS = [
    b'encoding="UTF-Z"', b'<?xml version="1.0" encoding="utf-32"?>', b'<?xml version="1.0" encoding="UTF-16"?>',
    b"\xef\xbb\xbf", b"\xff\xfe", b"\x00", b"\xc3\x28", b"&amp;", b"&#0;", b"&#x110000;", b"]]>", b"<!--", b"<![CDATA[",
    b'<!DOCTYPE kml [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;"><!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">]>',
    b"&c;", b'<!DOCTYPE x SYSTEM "file:///etc/passwd">', b"NaN", b"nan", b"inf", b"-Infinity", b"1e309", b"-1e309",
    b"1" * 5000, b"9" * 400, b"0x1p3", b"1_000", b"\xd9\xa3", b"-0", b"null", b"true", b"[]", b"{}", b"[[[[[[[[[[",
    b"\n", b"\r\n", b"\r", b"\t", b";", b",", b",,,,", b'"', b"#", b"QGC WPL 110\n", b"PK\x03\x04", b"\x1a",
]
_NUMBERS = [b"0", b"-1", b"1e309", b"-1e309", b"nan", b"NaN", b"inf", b"1e-320", b"4294967296", b"1e9", b"1000000000",
            b"-2147483649", b"9" * 400, b"1" * 5000, b"", b"1,5", b"0.", b".", b"-", b"1e", b"1.7976931348623157e308",
            b"37.05", b"-3.31", b"40", b"1", b"2", b"3", b"10", b"16", b"0.5"]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _percent(percent: int) -> st.SearchStrategy[bool]:
    """True in about ``percent`` % of draws (hypothesis favours the ends of an integer range, so use its middle)."""
    return st.integers(0, 99).map(lambda k: 30 <= k < 30 + percent)


@st.composite
def mutated(draw: st.DrawFn, seeds: tuple[bytes, ...], max_ops: int = 6) -> bytes:
    """A seed with 1..max_ops random mutations applied."""
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(("flip", "set", "truncate", "delete", "duplicate", "insert", "token", "number")))
        pos = draw(st.integers(0, len(data)))
        if op == "flip" and data:
            data[min(pos, len(data) - 1)] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and data:
            data[min(pos, len(data) - 1)] = draw(st.sampled_from((0, 0xFF, 0x7F, 0x80, draw(st.integers(0, 255)))))
        elif op == "truncate":
            del data[pos:]
        elif op == "delete":
            del data[pos:pos + draw(st.integers(1, 64))]
        elif op == "duplicate":
            chunk = data[pos:pos + draw(st.integers(1, 256))]
            data[pos:pos] = chunk * draw(st.integers(1, 50))
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif op == "token":
            data[pos:pos] = draw(st.sampled_from(_TOKENS))
        elif op == "number":
            numbers = list(_NUMBER.finditer(bytes(data[:200_000])))
            if numbers:
                m = numbers[draw(st.integers(0, len(numbers) - 1))]
                data[m.start():m.end()] = draw(st.sampled_from(_NUMBERS))
    return bytes(data)


def _number_text() -> st.SearchStrategy[str]:
    return st.one_of(
        st.floats(-89.0, 89.0).map(repr),
        st.floats(-179.0, 179.0).map(lambda v: f"{v:.6f}"),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
        st.integers(-(10 ** 30), 10 ** 30).map(str),
        st.sampled_from([n.decode() for n in _NUMBERS]),
        st.text(alphabet="0123456789.-+eE,naifNI x", max_size=12),
    )


def _json_value() -> st.SearchStrategy[object]:
    scalar = st.one_of(st.none(), st.booleans(), st.integers(-(10 ** 400), 10 ** 400), st.floats(), st.text(max_size=8))
    return st.recursive(scalar, lambda c: st.lists(c, max_size=8) | st.dictionaries(st.text(max_size=8), c, max_size=5), max_leaves=20)


_COMMANDS = [16, 17, 18, 19, 20, 21, 22, 31, 36, 82, 84, 85, 93, 94, 80, 95, 177, 178, 183, 600, 601, 5000, 31000, 92, 0, 1, 40000]


@st.composite
def plan_documents(draw: st.DrawFn) -> bytes:
    """Random QGC plans: SimpleItems and ComplexItems with absurd numbers, nulls, wrong types."""
    absurd = st.one_of(st.none(), st.floats(), st.integers(-(10 ** 400), 10 ** 400), st.booleans(), st.text(max_size=3))
    plausible = st.one_of(st.floats(-89.0, 89.0), st.sampled_from([0, 37.0, -3.3, 40, 1, 2, -1, -2, None]))
    # mostly plausible values, so that inputs get past the first item into the mission rules
    number = _percent(10).flatmap(lambda bad: absurd if bad else plausible)

    def simple() -> st.SearchStrategy[dict]:
        return st.fixed_dictionaries(
            {"type": st.just("SimpleItem"), "command": st.one_of(st.sampled_from(_COMMANDS), number),
             "frame": st.one_of(st.sampled_from([0, 2, 3, 5, 6, 10, 11, 1, 99]), number),
             "params": st.one_of(st.lists(number, min_size=7, max_size=7), st.lists(number, min_size=7, max_size=7),
                                 st.lists(number, max_size=9))},
            optional={"doJumpId": st.one_of(st.integers(-2, 20), number), "AltitudeMode": st.sampled_from([1, 2, 3, None]),
                      "Altitude": number, "coordinate": st.lists(number, max_size=4)})

    complex_item = st.fixed_dictionaries(
        {"type": st.just("ComplexItem"),
         "complexItemType": st.sampled_from(["survey", "CorridorScan", "fwLandingPattern", "vtolLandingPattern", "StructureScan", "x"])},
        optional={"TransectStyleComplexItem": st.fixed_dictionaries(
                      {"Items": st.lists(simple(), max_size=4)},
                      optional={"CameraCalc": st.fixed_dictionaries({}, optional={"DistanceMode": st.sampled_from([1, 3]),
                                                                                  "DistanceToSurface": number}),
                                "FollowTerrain": st.booleans()}),
                  "landingApproachCoordinate": st.lists(number, max_size=4), "loiterCoordinate": st.lists(number, max_size=4),
                  "landCoordinate": st.lists(number, max_size=4), "useDoChangeSpeed": st.booleans(),
                  "finalApproachSpeed": number, "altitudesAreRelative": _json_value()})
    items = st.lists(st.integers(0, 99).flatmap(lambda k: complex_item if 30 <= k < 40 else _json_value() if 40 <= k < 45 else simple()),
                     max_size=12)
    mission = st.fixed_dictionaries({"items": items, "version": st.integers(0, 99).map(lambda k: {33: 1, 34: 3}.get(k, 2))},
                                    optional={"plannedHomePosition": st.lists(number, min_size=3, max_size=3),
                                              "hoverSpeed": number, "cruiseSpeed": number, "vehicleType": number})
    rare = draw(st.integers(0, 99))     # a few documents break the top level
    doc = {"fileType": "plan" if rare == 40 else "Plan",
           "mission": draw(_json_value()) if rare == 41 else draw(mission)}
    if rare == 42:
        doc["mission"]["complexItems"] = []
    text = json.dumps(doc, allow_nan=True)
    if draw(_percent(5)):                                           # nesting deeper than the recursion limit
        depth = draw(st.integers(0, 200_000))
        text = "[" * depth + text + "]" * depth
    return text.encode()


@st.composite
def wpl_documents(draw: st.DrawFn) -> bytes:
    header = draw(st.sampled_from(["QGC WPL 110", "QGC WPL 120", "QGC WPL 110 ", "QGC WPL", "QGC WPL 130", "qgc wpl 110"]))
    field = st.one_of(_number_text(), st.sampled_from([str(c) for c in _COMMANDS]), st.sampled_from(["0", "3", "10", "1"]))
    lines = draw(st.lists(st.lists(field, min_size=10, max_size=13), max_size=12))
    sep = draw(st.sampled_from(["\t", " ", "  "]))
    return ("\n".join([header, *(sep.join(fields) for fields in lines)]) + "\n").encode()


_CSV_COLUMNS = ["lat", "lon", "latitude", "longitude", "lng", "agl_m", "amsl_m", "rel_alt_m", "alt", "speed_mps", "name",
                "Index", "Name", "Latitude", "Longitude", "Altitude", "Type", "Command", "Frame", "Param1", "Param2",
                "Param3", "Param4", ""]


@st.composite
def csv_documents(draw: st.DrawFn) -> bytes:
    delimiter = draw(st.sampled_from([",", ";", "\t"]))
    header = draw(st.lists(st.sampled_from(_CSV_COLUMNS), min_size=1, max_size=13))
    cell = st.one_of(_number_text(), st.sampled_from(["", '"', '""', "a\"b", "37,5", "16", "3"]), st.text(max_size=5))
    rows = draw(st.lists(st.lists(cell, min_size=max(0, len(header) - 1), max_size=len(header) + 1), max_size=10))
    newline = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return newline.join([delimiter.join(header), *(delimiter.join(r) for r in rows)]).encode()


def _attr(value: str) -> str:
    return value.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")


@st.composite
def gpx_documents(draw: st.DrawFn) -> bytes:
    num = _number_text()

    def point(tag: str) -> st.SearchStrategy[str]:
        ele = st.one_of(st.just(""), num.map(lambda v: f"<ele>{_attr(v)}</ele>"))
        attrs = st.lists(st.tuples(st.sampled_from(["lat", "lon", "x"]), num), max_size=3)
        return st.tuples(attrs, ele).map(lambda p: f"<{tag} {' '.join(f'{k}={chr(34)}{_attr(v)}{chr(34)}' for k, v in p[0])}>{p[1]}</{tag}>")

    rte = st.lists(point("rtept"), max_size=5).map(lambda ps: f"<rte><name>r</name>{''.join(ps)}</rte>")
    seg = st.lists(point("trkpt"), max_size=5).map(lambda ps: f"<trkseg>{''.join(ps)}</trkseg>")
    trk = st.lists(seg, max_size=3).map(lambda ss: f"<trk>{''.join(ss)}</trk>")
    body = draw(st.lists(st.one_of(point("wpt"), rte, trk), max_size=6))
    encoding = draw(st.sampled_from(["UTF-8", "utf-8", "ISO-8859-1", "UTF-Z", "ascii", "utf-16", "", "cp1252"]))
    decl = f'<?xml version="1.0" encoding="{encoding}"?>' if encoding else ""
    root = draw(st.sampled_from(['<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1">', "<gpx>", "<GPX>"]))
    return f"{decl}{root}{''.join(body)}</{root[1:4]}>".encode("utf-8")


@st.composite
def kml_documents(draw: st.DrawFn) -> bytes:
    num = _number_text()
    tuple_text = st.lists(num, min_size=1, max_size=4).map(",".join)
    coords = st.lists(tuple_text, max_size=5).map(lambda ts: f"<coordinates>{_attr(' '.join(ts))}</coordinates>")
    mode = st.one_of(st.just(""), st.sampled_from(["relativeToGround", "absolute", "clampToGround", "relativeToSeaFloor", "x"])
                     .map(lambda m: f"<altitudeMode>{m}</altitudeMode>"))
    line = st.tuples(mode, coords).map(lambda p: f"<LineString>{p[0]}{p[1]}</LineString>")
    point = st.tuples(mode, coords).map(lambda p: f"<Point>{p[0]}{p[1]}</Point>")
    track = st.lists(st.lists(num, max_size=4).map(" ".join), max_size=4).map(
        lambda cs: "<gx:Track>" + "".join(f"<gx:coord>{_attr(c)}</gx:coord>" for c in cs) + "</gx:Track>")
    geometry = st.one_of(line, point, track, st.lists(st.one_of(line, point), max_size=3).map(lambda g: f"<MultiGeometry>{''.join(g)}</MultiGeometry>"))
    placemark = st.tuples(st.text(max_size=4).map(_attr), st.lists(geometry, max_size=2)).map(
        lambda p: f"<Placemark><name>{p[0]}</name>{''.join(p[1])}</Placemark>")
    body = "".join(draw(st.lists(placemark, max_size=6)))
    if draw(_percent(5)):                     # deep nesting: Placemarks in Placemarks, Folders in Folders
        tag, depth = draw(st.sampled_from(["Placemark", "Folder", "MultiGeometry"])), draw(st.integers(1, 20_000))
        body = f"<{tag}>" * depth + body + f"</{tag}>" * depth
    encoding = draw(st.sampled_from(["UTF-8", "UTF-Z", "utf-32", "ISO-8859-1", "", "latin-2", "UTF-16"]))
    decl = f'<?xml version="1.0" encoding="{encoding}"?>' if encoding else ""
    root = draw(st.sampled_from(['<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:gx="http://www.google.com/kml/ext/2.2">',
                                 '<kml xmlns:gx="http://www.google.com/kml/ext/2.2">', '<Document xmlns:gx="x">']))
    close = "</kml>" if root.startswith("<kml") else "</Document>"
    return f"{decl}{root}<Document>{body}</Document>{close}".encode()


@st.composite
def kmz_documents(draw: st.DrawFn, kml_seeds: tuple[bytes, ...], bomb: bytes) -> bytes:
    """Zips: a mutated or generated KML under several names, several entries, stored or deflated, or the bomb."""
    if draw(_percent(5)):
        return bomb
    kml = draw(st.one_of(mutated(kml_seeds), kml_documents()))
    names = draw(st.lists(st.sampled_from(["doc.kml", "DOC.KML", "a.kml", "dir/b.kml", "x.txt", "../evil.kml"]), min_size=1, max_size=3,
                          unique=True))
    buf = io.BytesIO()
    method = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA]))
    with zipfile.ZipFile(buf, "w", method) as z:
        for name in names:
            z.writestr(name, kml)
    return buf.getvalue()


_ASC_VALUES = ["6", "4", "2", "1", "0", "-5", "1000000000", "4294967297", "9223372036854775808", "nan", "NaN", "inf",
               "-inf", "1e309", "1e-300", "5", "0.5", "-1", "1e300", "x", "", "440000", "4100000"]


@st.composite
def asc_documents(draw: st.DrawFn) -> bytes:
    """ESRI ASCII grids with absurd headers: 10^9 x 10^9 cells, NaN/inf/zero/negative cell sizes, missing keys."""
    value = st.one_of(st.sampled_from(_ASC_VALUES), _number_text())
    keys = ["ncols", "nrows", "xllcorner", "yllcorner", "cellsize", "NODATA_value"]
    alternatives = {"xllcorner": "xllcenter", "yllcorner": "yllcenter", "cellsize": "dx"}
    lines = []
    for key in keys:
        if draw(_percent(10)):
            continue
        if key in alternatives and draw(st.booleans()):
            key = alternatives[key]
        lines.append(f"{key} {draw(value)}")
        if key == "dx":
            lines.append(f"dy {draw(value)}")
    rows = draw(st.lists(st.lists(st.one_of(st.sampled_from(["1", "2.5", "-9999", "nan", "1e39"]), _number_text()),
                                  max_size=8).map(" ".join), max_size=6))
    return "\n".join(lines + rows).encode()


def _tiff_tags(data: bytes) -> list[tuple[int, int]]:
    """(tag id, byte offset of its 12-byte IFD entry) of a classic little-endian TIFF's first IFD."""
    if data[:4] != b"II*\x00" or len(data) < 8:
        return []
    ifd = int.from_bytes(data[4:8], "little")
    if ifd + 2 > len(data):
        return []
    count = int.from_bytes(data[ifd:ifd + 2], "little")
    return [(int.from_bytes(data[e:e + 2], "little"), e) for e in range(ifd + 2, min(len(data) - 12, ifd + 2 + 12 * count), 12)]


_GEO_TAGS = (33550, 33922, 34264, 34735, 34736, 34737)  # ModelPixelScale, ModelTiepoint, ModelTransformation, GeoKeys...


@st.composite
def damaged_geotiffs(draw: st.DrawFn, seeds: tuple[bytes, ...]) -> bytes:
    """Small GeoTIFFs whose georeferencing (or any other) IFD entries are renamed, zeroed or pointed elsewhere."""
    data = bytearray(draw(st.sampled_from(seeds)))
    tags = _tiff_tags(bytes(data))
    if not tags:
        return bytes(data)
    geo = [t for t in tags if t[0] in _GEO_TAGS]
    for _ in range(draw(st.integers(1, 3))):
        tag, entry = draw(st.sampled_from(geo if geo and draw(st.booleans()) else tags))
        part = draw(st.sampled_from(("id", "type", "count", "value", "values")))
        if part == "id":
            data[entry:entry + 2] = draw(st.sampled_from([65000, 0, tag + 1])).to_bytes(2, "little")
        elif part == "type":
            data[entry + 2:entry + 4] = draw(st.integers(0, 20)).to_bytes(2, "little")
        elif part == "count":
            data[entry + 4:entry + 8] = draw(st.sampled_from([0, 1, 2, 0xFFFFFFFF, draw(st.integers(0, 1 << 32 - 1))])).to_bytes(4, "little")
        elif part == "value":
            data[entry + 8:entry + 12] = draw(st.integers(0, (1 << 32) - 1)).to_bytes(4, "little")
        else:  # overwrite the doubles the entry points to (pixel scale, tie points) with NaN, inf, 0 or huge values
            offset = int.from_bytes(data[entry + 8:entry + 12], "little")
            double = draw(st.sampled_from([math.nan, math.inf, -math.inf, 0.0, 1e308, -1e-308, 1.0]))
            k = draw(st.integers(0, 5))
            if offset + 8 * (k + 1) <= len(data):
                data[offset + 8 * k:offset + 8 * (k + 1)] = __import__("struct").pack("<d", double)
    return bytes(data)


@st.composite
def hgt_documents(draw: st.DrawFn, seeds: tuple[bytes, ...]) -> bytes:
    """SRTM tiles cut to the wrong size, extended, or with random (void, extreme) heights written in."""
    data = draw(st.sampled_from(seeds))
    size = draw(st.sampled_from([0, 1, 2, 1201 * 1201 * 2 - 1, 1201 * 1201 * 2 + 1, 3601 * 3601 * 2 // 2,
                                 draw(st.integers(0, len(data)))]))
    return data[:size] + (b"\x80\x00" * ((size - len(data)) // 2) if size > len(data) else b"")


def strategy(fmt: str, corpus: Corpus) -> st.SearchStrategy[bytes]:
    """Every input hypothesis draws for ``fmt``."""
    seeds = corpus.seeds[fmt]
    if fmt == "plan":
        return st.one_of(mutated(seeds), plan_documents())
    if fmt == "wpl":
        return st.one_of(mutated(seeds), wpl_documents())
    if fmt == "csv":
        return st.one_of(mutated(seeds), csv_documents())
    if fmt == "gpx":
        return st.one_of(mutated(seeds), gpx_documents())
    if fmt == "kml":
        return st.one_of(mutated(seeds), kml_documents())
    if fmt == "kmz":
        return st.one_of(mutated(seeds), kmz_documents(corpus.seeds["kml"], corpus.bomb))
    if fmt == "asc":
        return st.one_of(mutated(seeds), asc_documents())
    if fmt == "hgt":
        return st.one_of(mutated(seeds, max_ops=3), hgt_documents(seeds))
    if fmt == "tif":
        small = tuple(s for s in seeds if len(s) < 100_000) or seeds
        return st.one_of(mutated(seeds, max_ops=3), mutated(small), damaged_geotiffs(small))
    raise ValueError(fmt)


# -- the property -------------------------------------------------------------------------------

def check_file(path: Path, fmt: str) -> tuple[str, str | None]:
    """("parsed", None) for a mission / usable terrain, ("refused", None) for a TerrafollowError naming
    the file in one line, ("failed", why) for anything else."""
    from terrafollow.errors import TerrafollowError

    name = os.fspath(path)
    try:
        if fmt in MISSION_FORMATS:
            from terrafollow.mission import load_mission

            mission = load_mission(name)
            if not mission.waypoints or not all(math.isfinite(w.lat_deg) and math.isfinite(w.lon_deg) for w in mission.waypoints):
                return "failed", f"mission with unusable waypoints: {mission.waypoints!r}"[:500]
            return "parsed", None
        from terrafollow.terrain import Terrain

        with Terrain.open(name, crs="EPSG:25830" if fmt == "asc" else None) as terrain:
            west, south, east, north = terrain.bounds_wgs84
            if not all(math.isfinite(v) for v in (west, south, east, north)) or west > east or south > north:
                return "failed", f"opened with unusable WGS84 bounds {terrain.bounds_wgs84}"
            terrain.info()
            try:
                terrain.height_m((south + north) / 2, (west + east) / 2)
            except TerrafollowError as exc:
                if name not in str(exc):
                    return "failed", f"query error does not name the file: {type(exc).__name__}: {exc}"
        return "parsed", None
    except TerrafollowError as exc:
        if name not in str(exc):
            return "failed", f"{type(exc).__name__} does not name the file: {exc}"
        if "\n" in str(exc).strip():
            return "failed", f"{type(exc).__name__} message is not one line: {exc!r}"
        return "refused", None
    except Exception:  # the property under test: nothing else may escape
        return "failed", "unexpected exception:\n" + traceback.format_exc(limit=12)


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# -- worker: run hypothesis on one format, report each input to the parent ------------------------

def _worker(fmt: str, count: int, seed_value: int, work: Path, out: io.TextIOBase) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT_BYTES, ADDRESS_SPACE_LIMIT_BYTES))
    corpus = build_corpus(bomb_bytes=1 << 30 if fmt == "kmz" else 0)
    inputs = strategy(fmt, corpus)
    path = work / FILE_NAME.get(fmt, f"input{SUFFIX[fmt]}")
    done = [0]

    def one(data: bytes) -> None:
        path.write_bytes(data)
        before = peak_rss_bytes()
        print(f"BEGIN {done[0]}", file=out, flush=True)
        t0 = time.perf_counter()
        kind, problem = check_file(path, fmt)
        elapsed = time.perf_counter() - t0
        growth = peak_rss_bytes() - before
        if problem is None and growth > MAX_RSS_GROWTH_BYTES:
            problem = f"peak memory grew by {growth >> 20} MB on one input"
        print("END " + json.dumps({"i": done[0], "s": round(elapsed, 4), "kind": kind, "problem": problem}), file=out, flush=True)
        done[0] += 1

    # Hypothesis keeps memory for the examples of a run (~one input each: 2.9 MB per SRTM tile), so
    # the inputs come in runs of WORKER_CHUNK, each with its own seed, to keep the worker bounded.
    for chunk in range(count):
        if done[0] >= count:
            break
        start, n = done[0], min(WORKER_CHUNK, count - done[0])
        run = seed(seed_value * 100_003 + chunk)(settings(
            max_examples=n, database=None, deadline=None, phases=[Phase.generate],
            suppress_health_check=list(HealthCheck))(given(inputs)(lambda data: one(data) if done[0] < start + n else None)))
        run()
        if done[0] == start:
            raise SystemExit(f"{fmt}: hypothesis generated no input")


# -- parent -------------------------------------------------------------------------------------

@dataclass
class FormatResult:
    fmt: str
    inputs: int = 0
    parsed: int = 0
    refused: int = 0
    failures: int = 0
    hangs: int = 0
    max_s: float = 0.0
    wall_s: float = 0.0


def _save_failure(failures_dir: Path, fmt: str, data: bytes, problem: str) -> Path:
    failures_dir.mkdir(parents=True, exist_ok=True)
    digest = __import__("hashlib").sha256(data).hexdigest()[:12]
    target = failures_dir / f"{fmt}-{digest}{SUFFIX[fmt]}"
    if fmt in FILE_NAME:
        target = failures_dir / f"{fmt}-{digest}" / FILE_NAME[fmt]
        target.parent.mkdir(exist_ok=True)
    target.write_bytes(data)
    target.with_name(target.name + ".problem.txt").write_text(problem + "\n")
    return target


def run_format(fmt: str, count: int, timeout_s: float, failures_dir: Path, base_seed: int, log: Callable[[str], None]) -> FormatResult:
    """Run ``count`` inputs of ``fmt`` in worker processes (restarted after a hang or crash)."""
    result = FormatResult(fmt)
    t_start = time.perf_counter()
    attempt = 0
    shm = Path("/dev/shm") if Path("/dev/shm").is_dir() else None
    while result.inputs < count:
        work = Path(tempfile.mkdtemp(prefix=f"fuzz-{fmt}-", dir=shm))
        input_path = work / FILE_NAME.get(fmt, f"input{SUFFIX[fmt]}")
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", fmt, "--count", str(count - result.inputs),
               "--seed", str(base_seed + 1000 * attempt + FORMATS.index(fmt)), "--work", str(work)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        attempt += 1
        started: float | None = None
        stopped_for: str | None = None
        assert proc.stdout is not None
        while True:
            wait = timeout_s if started is None else max(0.0, started + timeout_s - time.perf_counter())
            ready, _, _ = select.select([proc.stdout], [], [], wait if started is not None else max(wait, 120.0))
            if not ready:
                if started is not None:
                    stopped_for = f"hang: no result within {timeout_s:g} s"
                else:
                    stopped_for = "worker stalled between inputs"
                proc.kill()
                break
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("BEGIN"):
                started = time.perf_counter()
            elif line.startswith("END"):
                started = None
                record = json.loads(line[4:])
                result.inputs += 1
                result.max_s = max(result.max_s, record["s"])
                result.parsed += record["kind"] == "parsed"
                result.refused += record["kind"] == "refused"
                if record["s"] > timeout_s:
                    record["problem"] = record["problem"] or f"took {record['s']:.1f} s, over the {timeout_s:g} s bound"
                if record["problem"]:
                    result.failures += 1
                    saved = _save_failure(failures_dir, fmt, input_path.read_bytes(), record["problem"])
                    log(f"FAIL {fmt} input {result.inputs}: {record['problem'].strip()}\n  reproduce: "
                        f"{sys.executable} {__file__} --replay {saved}")
                if result.inputs % 1000 == 0:
                    log(f"  {fmt}: {result.inputs}/{count} inputs, {result.failures} failures, "
                        f"{time.perf_counter() - t_start:.0f} s")
        proc.wait()
        stderr = proc.stderr.read() if proc.stderr else ""
        if stopped_for is None and proc.returncode != 0:
            stopped_for = f"worker died (exit {proc.returncode}): {stderr.strip()[-2000:]}"
        if stopped_for is not None:
            if started is not None or "died" in stopped_for:
                data = input_path.read_bytes() if input_path.exists() else b""
                result.inputs += 1
                result.failures += 1
                result.hangs += "hang" in stopped_for
                saved = _save_failure(failures_dir, fmt, data, stopped_for)
                log(f"FAIL {fmt} input {result.inputs}: {stopped_for}\n  reproduce: {sys.executable} {__file__} --replay {saved}")
            elif "stalled" in stopped_for:
                raise SystemExit(f"{fmt}: worker stalled outside any input: {stderr[-2000:]}")
        shutil.rmtree(work, ignore_errors=True)
        if attempt > count + 10:
            raise SystemExit(f"{fmt}: too many worker restarts")
    result.wall_s = time.perf_counter() - t_start
    return result


def _format_of(path: Path) -> str:
    for fmt, suffix in SUFFIX.items():
        if path.name.endswith(suffix):
            return fmt
    raise SystemExit(f"{path}: cannot tell the format from the name")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=10_000, help="inputs per format (%(default)s)")
    parser.add_argument("--formats", default=",".join(FORMATS), help="comma-separated subset of " + ",".join(FORMATS))
    parser.add_argument("--timeout-s", type=float, default=10.0, help="bound on one input's run time (%(default)s s)")
    parser.add_argument("--seed", type=int, default=0, help="hypothesis seed (%(default)s)")
    parser.add_argument("--failures-dir", type=Path, default=Path("fuzz-failures"), help="where failing inputs are written")
    parser.add_argument("--replay", type=Path, help="run one saved input and print the outcome")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.worker, args.count, args.seed, args.work, sys.stdout)
        return 0
    if args.replay:
        fmt = _format_of(args.replay)
        kind, problem = check_file(args.replay, fmt)
        print(f"{args.replay} ({fmt}): {kind}" + (f": {problem}" if problem else ""))
        return 0 if problem is None else 1
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = set(formats) - set(FORMATS)
    if unknown:
        parser.error(f"unknown formats {sorted(unknown)}; known: {', '.join(FORMATS)}")
    results = []
    for fmt in formats:
        results.append(run_format(fmt, args.count, args.timeout_s, args.failures_dir, args.seed, lambda m: print(m, flush=True)))
        r = results[-1]
        print(f"{fmt}: {r.inputs} inputs ({r.parsed} parsed, {r.refused} refused with an error naming the file), {r.failures} failures ({r.hangs} hangs), slowest {r.max_s:.2f} s, "
              f"{r.wall_s:.0f} s wall", flush=True)
    print("\nformat  inputs  parsed  refused  failures  hangs  slowest_s  wall_s")
    for r in results:
        print(f"{r.fmt:<7} {r.inputs:>6}  {r.parsed:>6}  {r.refused:>7}  {r.failures:>8}  {r.hangs:>5}  {r.max_s:>9.2f}  {r.wall_s:>6.0f}")
    total = sum(r.failures for r in results)
    print(f"total: {sum(r.inputs for r in results)} inputs, {total} failures")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
