"""KML / KMZ (the paper's mission files), GPX and CSV routes, and the same route in every format."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from terrafollow.errors import MissionError
from terrafollow.geodesy import distance_m
from terrafollow.mission import AltitudeFrame, Mission, load_mission

KML_NS = "http://www.opengis.net/kml/2.2"


# ---------------------------------------------------------------- the real mission files

@pytest.mark.shared_data
@pytest.mark.parametrize("name, paper_m, waypoints", [
    ("calicanto_rural.kml", 3238.0, 2),
    ("mulhacen_mountain.kml", 6193.0, 3),
    ("bigtujunga_steep.kml", 5600.0, 2),
])
def test_real_kml_missions_length_and_height(name, paper_m, waypoints):
    m = load_mission(shared_file("missions", name))
    assert m.format == "kml"
    assert len(m.waypoints) == waypoints
    # The files' coordinates are rounded to 1e-6 deg (0.1 m); the paper's lengths are given to the
    # metre but its method (likely spherical) differs from the WGS84 geodesic by up to ~0.3 %;
    # Big Tujunga is only documented as "about 5.6 km".
    tolerance = 0.02 if name.startswith("bigtujunga") else 0.003
    assert m.length_m == pytest.approx(paper_m, rel=tolerance)
    assert all(w.alt_m == 40.0 and w.alt_frame is AltitudeFrame.TERRAIN for w in m.waypoints)
    assert m.home is None and m.skipped == ()


@pytest.mark.shared_data
def test_calicanto_runs_north_to_south():
    m = load_mission(shared_file("missions", "calicanto_rural.kml"))
    assert m.lat_deg[0] > m.lat_deg[-1]
    assert m.lat_deg.shape == m.lon_deg.shape == (2,)


@pytest.mark.shared_data
def test_kmz_holding_the_paper_file_reads_the_same(tmp_path):
    kml = shared_file("missions", "mulhacen_mountain.kml")
    kmz = tmp_path / "mulhacen.kmz"
    with zipfile.ZipFile(kmz, "w") as z:
        z.writestr("files/readme.txt", "not a kml")
        z.writestr("doc.kml", kml.read_bytes())
    a, b = load_mission(kml), load_mission(kmz)
    assert b.format == "kmz"
    np.testing.assert_array_equal(a.lat_deg, b.lat_deg)
    np.testing.assert_array_equal(a.lon_deg, b.lon_deg)


# ---------------------------------------------------------------- KML details

def _kml(body: str, ns: str = f' xmlns="{KML_NS}" xmlns:gx="http://www.google.com/kml/ext/2.2"') -> str:
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<kml{ns}><Document><name>test route</name>{body}</Document></kml>\n'


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    return path


def test_kml_points_in_document_order_absolute_altitude(tmp_path):
    body = "".join(
        f"<Placemark><name>WP{k}</name><Point><altitudeMode>absolute</altitudeMode>"
        f"<coordinates>{lon},{lat},{alt}</coordinates></Point></Placemark>"
        for k, (lat, lon, alt) in enumerate([(39.44, -0.56, 300), (39.43, -0.55, 310), (39.42, -0.56, 290)], start=1))
    m = load_mission(_write(tmp_path, "points.kml", _kml(body)))
    assert [w.source for w in m.waypoints] == ["Placemark 'WP1'", "Placemark 'WP2'", "Placemark 'WP3'"]
    assert m.lat_deg.tolist() == [39.44, 39.43, 39.42]
    assert [w.alt_m for w in m.waypoints] == [300, 310, 290]
    assert all(w.alt_frame is AltitudeFrame.AMSL for w in m.waypoints)
    assert m.name == "test route"


def test_kml_without_namespace_multiline_coordinates_and_clamp_to_ground(tmp_path):
    body = ("<Placemark><name>path</name><LineString><coordinates>\n"
            "   -0.5589,39.4437,0\n\t-0.5585,39.4300,0   -0.55811 , 39.41458 , 0\n</coordinates></LineString></Placemark>")
    m = load_mission(_write(tmp_path, "plain.kml", _kml(body, ns="")))
    assert m.lon_deg.tolist() == [-0.5589, -0.5585, -0.55811]
    # clampToGround is the KML default: altitudes are ignored by KML's definition.
    assert all(w.alt_m is None and w.alt_frame is AltitudeFrame.UNSPECIFIED for w in m.waypoints)
    assert m.waypoints[2].source == "Placemark 'path' point 3"


def test_kml_gx_track_and_gx_altitude_mode(tmp_path):
    body = ("<Placemark><name>track</name><gx:Track><gx:altitudeMode>relativeToSeaFloor</gx:altitudeMode>"
            "<when>2024-01-01T00:00:00Z</when><when>2024-01-01T00:01:00Z</when>"
            "<gx:coord>-0.5589 39.4437 35</gx:coord><gx:coord>-0.5581 39.4146 35</gx:coord></gx:Track></Placemark>")
    m = load_mission(_write(tmp_path, "track.kml", _kml(body)))
    assert len(m.waypoints) == 2
    assert all(w.alt_m == 35 and w.alt_frame is AltitudeFrame.TERRAIN for w in m.waypoints)


def test_kml_qgc_export_uses_flight_path_and_lists_the_balloons(tmp_path):
    # QGroundControl's "Save KML": a Folder of per-item Point balloons plus a "Flight Path" line.
    points = "".join(
        f"<Placemark><name>{k} </name><Point><altitudeMode>absolute</altitudeMode><coordinates>{lon},{lat},280</coordinates></Point></Placemark>"
        for k, (lat, lon) in enumerate([(39.4437, -0.5589), (39.4420, -0.5589), (39.4405, -0.5595)]))
    line = ("<Placemark><name>Flight Path</name><LineString><extrude>1</extrude><tessellate>1</tessellate>"
            "<altitudeMode>absolute</altitudeMode><coordinates>-0.5589,39.4437,241.3\n-0.5589,39.4437,271.3\n"
            "-0.5589,39.442,281.3\n-0.5595,39.4405,281.3\n</coordinates></LineString></Placemark>")
    m = load_mission(_write(tmp_path, "qgc.kml", _kml(f"<Folder><name>Items</name>{points}</Folder>{line}")))
    assert len(m.waypoints) == 4
    assert {s for s, _ in m.skipped} == {"Placemark '0'", "Placemark '1'", "Placemark '2'"}


def test_kml_multigeometry_lines_join_in_order(tmp_path):
    body = ("<Placemark><name>legs</name><MultiGeometry>"
            "<LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString>"
            "<LineString><coordinates>-0.55,39.43 -0.56,39.42</coordinates></LineString>"
            "</MultiGeometry></Placemark>")
    m = load_mission(_write(tmp_path, "multi.kml", _kml(body)))
    assert m.lat_deg.tolist() == [39.44, 39.43, 39.43, 39.42]


def test_kml_in_latin1_declared_encoding(tmp_path):
    text = _kml("<Placemark><name>Cañada</name><LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString></Placemark>")
    text = text.replace('encoding="UTF-8"', 'encoding="ISO-8859-1"')
    m = load_mission(_write(tmp_path, "latin.kml", text.encode("latin-1")))
    assert m.waypoints[0].source == "Placemark 'Cañada' point 1"


@pytest.mark.parametrize("body, what", [
    ("<Placemark><name>a</name><LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString></Placemark>"
     "<Placemark><name>b</name><LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString></Placemark>",
     "several Placemarks"),
    ("<Placemark><name>r</name><LineString><coordinates>-0.56,39.44 -0.55,99.43</coordinates></LineString></Placemark>",
     "latitude 99.43"),
    ("<Placemark><name>r</name><LineString><coordinates>-190.56,39.44</coordinates></LineString></Placemark>",
     "longitude -190.56"),
    ("<Placemark><name>r</name><LineString><coordinates>-0.56,39.44 -0.55;39.43</coordinates></LineString></Placemark>",
     "coordinate 2"),
    ("<Placemark><name>r</name><LineString><coordinates>  </coordinates></LineString></Placemark>", "no coordinates"),
    ("<Placemark><name>r</name><LineString><altitudeMode>onTheMoon</altitudeMode><coordinates>-0.56,39.44</coordinates></LineString></Placemark>",
     "altitudeMode"),
    ("<Placemark><name>area</name><Polygon><outerBoundaryIs><LinearRing><coordinates>-0.56,39.44 -0.55,39.43 -0.56,39.42 -0.56,39.44"
     "</coordinates></LinearRing></outerBoundaryIs></Polygon></Placemark>", "no LineString"),
])
def test_kml_errors_name_the_placemark(tmp_path, body, what):
    with pytest.raises(MissionError, match=what):
        load_mission(_write(tmp_path, "bad.kml", _kml(body)))


def test_kml_syntax_error_names_line(tmp_path):
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "broken.kml", '<?xml version="1.0"?>\n<kml>\n<Document>\n<Placemark>\n</kml>\n'))
    assert info.value.location == "line 5, column 2"


def test_kmz_that_is_not_a_zip(tmp_path):
    with pytest.raises(MissionError, match="not a KMZ"):
        load_mission(_write(tmp_path, "bad.kmz", b"PK\x03\x04 this is not really a zip archive"))


# ---------------------------------------------------------------- GPX

def _gpx(body: str, version: str = "1.1") -> str:
    ns = f"http://www.topografix.com/GPX/{version.replace('.', '/')}"
    return f'<?xml version="1.0"?>\n<gpx version="{version}" creator="test" xmlns="{ns}">{body}</gpx>\n'


def test_gpx_route_wins_over_waypoints_and_ele_is_amsl(tmp_path):
    body = ('<wpt lat="39.5" lon="-0.5"><name>POI</name></wpt>'
            '<rte><name>ridge</name><rtept lat="39.4437" lon="-0.5589"><ele>250.5</ele></rtept>'
            '<rtept lat="39.41458" lon="-0.55811"><ele>260</ele></rtept></rte>')
    m = load_mission(_write(tmp_path, "r.gpx", _gpx(body)))
    assert [w.source for w in m.waypoints] == ["rtept 1", "rtept 2"]
    assert [(w.alt_m, w.alt_frame) for w in m.waypoints] == [(250.5, AltitudeFrame.AMSL), (260.0, AltitudeFrame.AMSL)]
    assert m.name == "ridge"
    assert dict(m.skipped) == {"wpt 1": "waypoint ignored: the route is the rte 'ridge'"}


def test_gpx_10_track_segments_join(tmp_path):
    body = ('<trk><name>t</name><trkseg><trkpt lat="39.44" lon="-0.56"/><trkpt lat="39.43" lon="-0.56"/></trkseg>'
            '<trkseg><trkpt lat="39.42" lon="-0.56"><ele>5</ele></trkpt></trkseg></trk>')
    m = load_mission(_write(tmp_path, "t.gpx", _gpx(body, version="1.0")))
    assert m.lat_deg.tolist() == [39.44, 39.43, 39.42]
    assert m.waypoints[0].alt_frame is AltitudeFrame.UNSPECIFIED and m.waypoints[2].alt_m == 5.0
    assert m.waypoints[2].source == "trkpt 3"


def test_gpx_waypoints_only(tmp_path):
    body = '<wpt lat="39.44" lon="-0.56"/><wpt lat="39.43" lon="-0.55"/>'
    m = load_mission(_write(tmp_path, "w.gpx", _gpx(body)))
    assert [w.source for w in m.waypoints] == ["wpt 1", "wpt 2"]


@pytest.mark.parametrize("body, where, what", [
    ('<rte><name>empty</name></rte>', "rte", "no <rtept>"),
    ('<rte><rtept lat="39.4" lon="-0.5"/></rte><rte><rtept lat="39.4" lon="-0.5"/></rte>', None, "2 <rte>"),
    ('<rte><rtept lat="39.4" lon="-0.5"/><rtept lat="91.0" lon="-0.5"/></rte>', "rtept 2", "latitude 91.0"),
    ('<rte><rtept lat="39.4" lon="NaN"/></rte>', "rtept 1", "not a number"),
    ('<rte><rtept lat="39.4"/></rte>', "rtept 1", "'lon'"),
    ('<metadata><name>nothing</name></metadata>', None, "no route"),
])
def test_gpx_errors(tmp_path, body, where, what):
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "bad.gpx", _gpx(body)))
    assert info.value.location == where
    assert what in str(info.value)


# ---------------------------------------------------------------- CSV

def test_csv_aliases_agl_terrain_and_speed(tmp_path):
    text = "# exported by a spreadsheet\nLatitude;Longitude;AGL_m;speed_mps;name\n39,4437;-0,5589;40;8,5;start\n39.41458;-0.55811;;;end\n"
    m = load_mission(_write(tmp_path, "route.csv", text))
    assert [w.source for w in m.waypoints] == ["line 3", "line 4"]
    assert (m.waypoints[0].alt_m, m.waypoints[0].alt_frame, m.waypoints[0].speed_mps) == (40.0, AltitudeFrame.TERRAIN, 8.5)
    assert (m.waypoints[1].alt_m, m.waypoints[1].alt_frame, m.waypoints[1].speed_mps) == (None, AltitudeFrame.UNSPECIFIED, None)


@pytest.mark.parametrize("text, where, what", [
    ("lat,lon\n39.44,-0.56\nnan,-0.55\n", "line 3", "not a number"),
    ("lat,lon\n39.44,-0.56\n39.43,200\n", "line 3", "longitude 200.0"),
    ("lat,lon\n39.44,-0.56,40\n", "line 2", "3 fields, the header has 2"),
    ("lat,lon,agl_m\n39.44,-0.56,-5\n", "line 2", "below the ground"),
    ("lat,lon,speed_mps\n39.44,-0.56,0\n", "line 2", "speed"),
    ("lat,lon,alt\n39.44,-0.56,40\n", "header", "agl_m"),
    ("lat,lon,agl_m,amsl_m\n39.44,-0.56,40,300\n", "header", "several height"),
    ("x,y\n1,2\n", "header", "no latitude"),
    ("lat,lon\n", None, "no waypoint rows"),
    ("lat,lon\n39.44,-0.56\n39.43,-0.5\xe9\n".encode("latin-1"), "line 3", "UTF-8"),
])
def test_csv_errors(tmp_path, text, where, what):
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "bad.csv", text))
    assert info.value.location == where
    assert what in str(info.value)


# ---------------------------------------------------------------- loader

@pytest.mark.parametrize("name, content, what", [
    ("route.shp", b"whatever", "unknown mission file extension '.shp'"),
    ("missing.plan", None, "no such file"),
    ("empty.gpx", b"  \n", "empty"),
    ("noise.gpx", bytes(range(256)) * 4, "not well-formed"),
])
def test_loader_errors(tmp_path, name, content, what):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(MissionError, match=what) as info:
        load_mission(path)
    assert str(path) in str(info.value)


def test_explicit_format_overrides_extension(tmp_path):
    path = _write(tmp_path, "route.dat", "lat,lon\n39.44,-0.56\n")
    assert load_mission(path, format="csv").lat_deg.tolist() == [39.44]
    with pytest.raises(MissionError, match="unknown mission format"):
        load_mission(path, format="shapefile")


def test_mission_needs_a_waypoint():
    with pytest.raises(MissionError, match="no navigation waypoint"):
        Mission(path="x.kml", waypoints=())


# ---------------------------------------------------------------- one route, every format

def _as_plan(m: Mission) -> str:
    items = [{"AMSLAltAboveTerrain": None, "Altitude": 40, "AltitudeMode": 4, "autoContinue": True, "command": 16,
              "doJumpId": k, "frame": 10, "params": [0, 0, 0, None, float(lat), float(lon), 40], "type": "SimpleItem"}
             for k, (lat, lon) in enumerate(zip(m.lat_deg, m.lon_deg), start=1)]
    return json.dumps({"fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
                       "mission": {"firmwareType": 3, "items": items, "plannedHomePosition": [float(m.lat_deg[0]), float(m.lon_deg[0]), 0],
                                   "version": 2}})


def _as_wpl(m: Mission) -> str:
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{m.lat_deg[0]:.8f}\t{m.lon_deg[0]:.8f}\t0\t1"]
    lines += [f"{k}\t0\t10\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t40\t1" for k, (lat, lon) in enumerate(zip(m.lat_deg, m.lon_deg), start=1)]
    return "\r\n".join(lines) + "\r\n"


def _as_gpx(m: Mission) -> str:
    pts = "".join(f'<rtept lat="{lat:.8f}" lon="{lon:.8f}"/>' for lat, lon in zip(m.lat_deg, m.lon_deg))
    return _gpx(f"<rte><name>r</name>{pts}</rte>")


def _as_csv(m: Mission) -> str:
    return "lat,lon,agl_m\n" + "".join(f"{lat:.8f},{lon:.8f},40\n" for lat, lon in zip(m.lat_deg, m.lon_deg))


@pytest.mark.shared_data
def test_same_route_in_every_format_gives_the_same_mission(tmp_path):
    source = load_mission(shared_file("missions", "mulhacen_mountain.kml"))
    writers = {"r.plan": _as_plan, "r.waypoints": _as_wpl, "r.gpx": _as_gpx, "r.csv": _as_csv}
    for name, writer in writers.items():
        m = load_mission(_write(tmp_path, name, writer(source)))
        assert len(m.waypoints) == len(source.waypoints), name
        # 1e-8 deg printed precision is 1 mm on the ground.
        assert np.all(distance_m(m.lat_deg, m.lon_deg, source.lat_deg, source.lon_deg) < 0.01), name
        assert m.length_m == pytest.approx(source.length_m, abs=0.01), name
        if name != "r.gpx":
            assert all((w.alt_m, w.alt_frame) == (40.0, AltitudeFrame.TERRAIN) for w in m.waypoints), name


def test_qgc_csv_export_is_read_as_mavlink_items(tmp_path):
    # QGroundControl's "Export CSV": home row first, altitudes converted to AMSL with the home
    # altitude added to every item that is not in frame 0.
    text = "\n".join([
        "Index,Name,Latitude,Longitude,Altitude,Type,Command,Frame,Param1,Param2,Param3,Param4",
        "0,WPT000,39.44370000,-0.55890000,241.30,Waypoint,16,0,0.000000,0.000000,0.000000,0.000000",
        "1,WPT001,39.44370000,-0.55890000,271.30,Takeoff,22,3,0.000000,0.000000,0.000000,nan",
        "2,WPT002,0.00000000,0.00000000,0.00,Change Speed,178,2,1.000000,7.000000,-1.000000,0.000000",
        "3,WPT003,39.44200000,-0.55890000,281.30,Waypoint,16,3,0.000000,0.000000,0.000000,nan",
        "4,WPT004,39.44050000,-0.55950000,281.30,Waypoint,16,10,0.000000,0.000000,0.000000,nan",
        "5,WPT005,0.00000000,0.00000000,0.00,Return To Launch,20,2,0.000000,0.000000,0.000000,0.000000",
    ])
    m = load_mission(_write(tmp_path, "qgc.csv", text))
    assert m.home is not None and m.home.alt_m == 241.3
    assert [w.command for w in m.waypoints] == [22, 16, 16]
    assert [w.alt_m for w in m.waypoints] == pytest.approx([30.0, 40.0, 40.0])
    assert [w.alt_frame for w in m.waypoints] == [AltitudeFrame.RELATIVE, AltitudeFrame.RELATIVE, AltitudeFrame.TERRAIN]
    assert [w.speed_mps for w in m.waypoints] == [None, 7.0, 7.0]
    assert m.end_action is not None and m.end_action.value == "return_to_launch"


def test_directory_and_extension_named_format(tmp_path):
    with pytest.raises(MissionError, match="directory"):
        load_mission(tmp_path, format="gpx")
    path = _write(tmp_path, "route.dat", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n1\t0\t3\t16\t0\t0\t0\t0\t39.44\t-0.56\t40\t1\n")
    assert load_mission(path, format="waypoints").format == "wpl"


# ---------------------------------------------------------------- damaged and hostile files (issue 13)

_ROUTE = "<Placemark><name>Cañada</name><LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString></Placemark>"
_GPX_ROUTE = '<rte><rtept lat="39.44" lon="-0.56"/><rtept lat="39.43" lon="-0.55"/></rte>'


@pytest.mark.parametrize("name, text", [
    ("typo.kml", _kml(_ROUTE).replace('encoding="UTF-8"', 'encoding="UTF-Z"')),
    ("typo.gpx", _gpx(_GPX_ROUTE).replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="UTF-Z"?>')),
    ("codec.kml", _kml(_ROUTE).replace('encoding="UTF-8"', 'encoding="zlib"')),   # a Python codec, not a text encoding
])
def test_unknown_declared_xml_encoding_is_a_one_line_error_naming_the_file(tmp_path, name, text):
    path = _write(tmp_path, name, text.replace("Cañada", "Canada"))
    with pytest.raises(MissionError) as info:
        load_mission(path)
    message = str(info.value)
    assert message.startswith(f"{path}: line 1: the XML declaration names encoding") and "\n" not in message
    assert "not a known text encoding" in message


def test_xml_in_a_multibyte_encoding_expat_lacks_is_decoded_as_declared(tmp_path):
    text = _kml(_ROUTE.replace("Cañada", "富士山")).replace('encoding="UTF-8"', 'encoding="Shift_JIS"')
    m = load_mission(_write(tmp_path, "sjis.kml", text.encode("shift_jis")))
    assert m.waypoints[0].source == "Placemark '富士山' point 1" and m.lat_deg.tolist() == [39.44, 39.43]


def _zip_with(member: str, writes: int, chunk: bytes) -> bytes:
    import io
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, z.open(member, "w", force_zip64=True) as f:
        f.write(b'<?xml version="1.0"?><kml><Document>')
        for _ in range(writes):
            f.write(chunk)
        f.write(b"</Document></kml>")
    return buf.getvalue()


def test_kmz_zip_bomb_is_refused_without_inflating_it_whole(tmp_path):
    import tracemalloc
    bomb = _zip_with("doc.kml", 200, b" " * (1 << 20))      # 200 MiB of KML in a ~200 kB archive
    assert len(bomb) < 1 << 20
    path = _write(tmp_path, "bomb.kmz", bomb)
    tracemalloc.start()
    try:
        with pytest.raises(MissionError, match=r"bomb\.kmz: 'doc\.kml' in the KMZ archive inflates to more than 67108864 bytes"):
            load_mission(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 150 << 20                              # stops at the 64 MiB limit: never holds the whole document


@pytest.mark.parametrize("damage", ["offset", "version"])
def test_kmz_with_a_damaged_central_directory_is_a_mission_error(tmp_path, damage):
    data = bytearray(_zip_with("doc.kml", 1, _ROUTE.encode()))
    if damage == "offset":                                            # central directory offset past the end
        eocd = data.rfind(b"PK\x05\x06")
        data[eocd + 16:eocd + 20] = (0xFFFFFF00).to_bytes(4, "little")
    else:                                                             # "version needed to extract" 14.8
        entry = data.rfind(b"PK\x01\x02")
        data[entry + 6:entry + 8] = (148).to_bytes(2, "little")
    with pytest.raises(MissionError, match=r"cd\.kmz: (not a KMZ \(zip\) archive|cannot read .doc\.kml. from the KMZ archive)"):
        load_mission(_write(tmp_path, "cd.kmz", bytes(data)))


def test_mission_file_size_is_capped_before_reading(tmp_path):
    huge = tmp_path / "huge.gpx"
    with open(huge, "wb") as f:                          # a sparse 1 GB file: nothing is written to disk
        f.truncate(1 << 30)
    with pytest.raises(MissionError, match=r"huge\.gpx: more than 67108864 bytes: far too large for a mission file"):
        load_mission(huge)


def test_names_with_line_breaks_stay_on_the_error_line(tmp_path):
    line = "<LineString><coordinates>-0.56,39.44 -0.55,39.43</coordinates></LineString>"
    body = f"<Placemark><name>north\n  ridge</name>{line}</Placemark><Placemark><name>b</name>{line}</Placemark>"
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "names.kml", _kml(body)))
    assert "\n" not in str(info.value) and "Placemark 'north ridge'" in str(info.value)
    gpx = _gpx('<rte><name>r\n1</name><rtept lat="39.44" lon="-0.56"/></rte><rte><name>r2</name></rte>')
    with pytest.raises(MissionError) as info:
        load_mission(_write(tmp_path, "names.gpx", gpx))
    assert "\n" not in str(info.value) and "'r 1'" in str(info.value)


def test_placemark_inside_a_placemark_is_refused(tmp_path):
    """Nested Placemarks are not KML; read as before, one Point counted once per enclosing Placemark
    (and the search was quadratic: 20 000 levels, a 460 kB file, took minutes)."""
    body = "<Placemark><name>a</name><Placemark><Point><coordinates>-0.56,39.44</coordinates></Point></Placemark></Placemark>"
    with pytest.raises(MissionError, match=r"nested\.kml: Placemark #2: a Placemark inside another Placemark"):
        load_mission(_write(tmp_path, "nested.kml", _kml(body)))


def test_ardupilot_metres_are_its_spheres():
    """ArduPilot's Location (AP_Common) maps 1e-7 deg of latitude to LOCATION_SCALING_FACTOR = 1e-7 x pi / 180 x
    6378100 m and of longitude to that x cos(lat): its NED metres against the ellipsoid's, from two points 1 km
    apart north and east at Mulhacen's latitude."""
    from terrafollow.geodesy import GEOD, ardupilot_metre_scale

    lat, lon = 37.05, -3.31
    k_east, k_north = ardupilot_metre_scale(lat)
    lon2, lat2, _ = GEOD.fwd(lon, lat, 0.0, 1000.0)
    ap_north_m = (lat2 - lat) * 1e7 * 0.011131884502145034
    assert k_north * 1000.0 == pytest.approx(ap_north_m, rel=2e-6)
    lon3, lat3, _ = GEOD.fwd(lon, lat, 90.0, 1000.0)
    ap_east_m = (lon3 - lon) * 1e7 * 0.011131884502145034 * np.cos(np.radians(lat))
    assert k_east * 1000.0 == pytest.approx(ap_east_m, rel=2e-6)
    assert (k_east, k_north) == pytest.approx((0.99877, 1.00307), abs=1e-5)
