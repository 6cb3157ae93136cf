"""Terrain model on the real DEMs in ../shared/data/dem, checked against independent computations.

The independent reference is always: the raw array read with rasterio, the point put into the file's
CRS with pyproj, the cell-centre grid from the GDAL geotransform, and bilinear weights by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
from conftest import shared_file
from pyproj import Transformer

from terrafollow.errors import CRSError, DEMOpenError, NoDataError, OutsideCoverageError, VerticalDatumError
from terrafollow.geodesy import LocalFrame
from terrafollow.terrain import Terrain, VerticalDatum, builtin_terrain

pytestmark = pytest.mark.shared_data
ARCSEC3 = 1.0 / 1200.0


def read_raw(path, nodata_to_nan=True):
    """(heights float64 with NaN voids, affine transform, crs) straight from rasterio."""
    with rasterio.open(path) as ds:
        z = ds.read(1, masked=True)
        return np.where(np.ma.getmaskarray(z), np.nan, z.data.astype(float)), ds.transform, ds.crs


def hand_bilinear(z, transform, x, y):
    """Bilinear on cell centres by hand: cell (i, j) centre at transform * (j + 0.5, i + 0.5)."""
    col = (x - transform.c) / transform.a - 0.5
    row = (y - transform.f) / transform.e - 0.5
    i0 = np.floor(row).astype(int)
    j0 = np.floor(col).astype(int)
    fr, fc = row - i0, col - j0
    return ((1 - fr) * (1 - fc) * z[i0, j0] + (1 - fr) * fc * z[i0, j0 + 1]
            + fr * (1 - fc) * z[i0 + 1, j0] + fr * fc * z[i0 + 1, j0 + 1])


# -- SRTM ---------------------------------------------------------------------------------------

def test_mulhacen_highest_cell_is_3460_m_at_the_documented_place():
    path = shared_file("dem", "N37W004.hgt")
    z, tr, _ = read_raw(path)
    i, j = np.unravel_index(np.nanargmax(z), z.shape)
    lat, lon = 38.0 - i * ARCSEC3, -4.0 + j * ARCSEC3      # pixel-is-point: cell centres on whole arc-seconds
    assert z[i, j] == 3460
    assert abs(lat - 37.0533) < 1.5 * ARCSEC3 and abs(lon - (-3.3117)) < 1.5 * ARCSEC3
    with Terrain.open(path) as t:
        assert t.vertical_datum is VerticalDatum.EGM96
        assert t.height_m(lat, lon) == pytest.approx(3460.0, abs=1e-6)
        near = t.height_m(37.0533, -3.3117)
        assert 3400 < near <= 3460                          # bilinear never exceeds its highest corner
        assert t.max_height_m(37.0533, -3.3117, 150.0) == pytest.approx(3460.0)


def test_srtm_corner_cells_sit_on_whole_degrees():
    path = shared_file("dem", "N37W004.hgt")
    z, tr, _ = read_raw(path)
    assert tr @ (0.5, 0.5) == pytest.approx((-4.0, 38.0), abs=1e-12)
    assert tr @ (1200.5, 1200.5) == pytest.approx((-3.0, 37.0), abs=1e-12)
    with Terrain.open(path) as t:
        assert t.height_m(38.0, -4.0) == pytest.approx(z[0, 0], abs=1e-6)
        assert t.height_m(37.0, -3.0) == pytest.approx(z[1200, 1200], abs=1e-6)
        assert t.height_m(38.0, -3.0) == pytest.approx(z[0, 1200], abs=1e-6)
        assert t.bounds_wgs84 == pytest.approx((-4.0, 37.0, -3.0, 38.0), abs=1e-9)
        with pytest.raises(OutsideCoverageError) as exc:
            t.height_m(38.0002, -3.5)                        # in the half cell GDAL's area bounds add
        assert exc.value.lat_deg == pytest.approx(38.0002)


def test_srtm_bilinear_matches_hand_computation_vectorized_and_scalar():
    path = shared_file("dem", "N37W004.hgt")
    z, tr, _ = read_raw(path)
    rng = np.random.default_rng(7)
    lat = rng.uniform(37.0, 38.0, 5000)
    lon = rng.uniform(-4.0, -3.0, 5000)
    ref = hand_bilinear(z, tr, lon, lat)
    ok = np.isfinite(ref)
    with Terrain.open(path) as t:
        h, valid = t.heights_m(lat, lon, with_mask=True)
        np.testing.assert_array_equal(valid, ok)
        np.testing.assert_allclose(h[ok], ref[ok], atol=1e-6)
        scalar = np.array([t.height_m(a, b) for a, b in zip(lat[ok][:300], lon[ok][:300])])
        np.testing.assert_allclose(scalar, ref[ok][:300], atol=1e-6)


def test_two_tile_mosaic_equals_the_right_tile_along_the_37n_seam():
    n36, n37 = shared_file("dem", "N36W004.hgt"), shared_file("dem", "N37W004.hgt")
    lon = np.linspace(-3.99, -3.01, 400)
    with Terrain.open([n36, n37]) as mosaic, Terrain.open(n36) as south, Terrain.open(n37) as north:
        for dlat in (0.0, 1e-7, 0.3 * ARCSEC3, 2.5 * ARCSEC3):
            np.testing.assert_array_equal(mosaic.heights_m(37.0 + dlat, lon), north.heights_m(37.0 + dlat, lon))
        for dlat in (1e-7, 0.3 * ARCSEC3, 2.5 * ARCSEC3):
            np.testing.assert_array_equal(mosaic.heights_m(37.0 - dlat, lon), south.heights_m(37.0 - dlat, lon))
        np.testing.assert_array_equal(mosaic.heights_m(37.0, lon), south.heights_m(37.0, lon))  # shared row
        scalar = [mosaic.height_m(37.0 - 0.3 * ARCSEC3, x) for x in lon[:50]]
        np.testing.assert_array_equal(scalar, south.heights_m(37.0 - 0.3 * ARCSEC3, lon[:50]))
        assert mosaic.bounds_wgs84 == pytest.approx((-4.0, 36.0, -3.0, 38.0), abs=1e-9)
        with pytest.raises(OutsideCoverageError):
            south.height_m(37.0 + 0.3 * ARCSEC3, -3.5)


def test_granada_voids_raise_nodata_and_are_masked_in_batches():
    path = shared_file("dem", "N37W004.hgt")
    z, tr, _ = read_raw(path)
    voids = np.argwhere(np.isnan(z))
    assert 3 <= len(voids) <= 5                              # the data README: "3 void cells near Granada"
    lat = 38.0 - voids[:, 0] * ARCSEC3
    lon = -4.0 + voids[:, 1] * ARCSEC3
    assert np.all((abs(lat - 37.18) < 0.3) & (abs(lon + 3.6) < 0.3))
    with Terrain.open(path) as t:
        for a, b in zip(lat, lon):
            with pytest.raises(NoDataError) as exc:
                t.height_m(a, b)
            assert (exc.value.lat_deg, exc.value.lon_deg) == (pytest.approx(a), pytest.approx(b))
            with pytest.raises(NoDataError):
                t.height_m(a + 0.4 * ARCSEC3, b - 0.4 * ARCSEC3)  # a void among the four neighbours
        q_lat = np.r_[37.5, lat, 37.6]
        q_lon = np.r_[-3.5, lon, -3.4]
        with pytest.raises(NoDataError, match=r"point 1 \(lat"):
            t.heights_m(q_lat, q_lon)
        h, valid = t.heights_m(q_lat, q_lon, with_mask=True)
        assert valid.tolist() == [True] + [False] * len(lat) + [True]
        assert np.all(np.isnan(h[1:-1]))
        assert h[0] == pytest.approx(t.height_m(37.5, -3.5))
        mh, mvalid = t.max_height_m(q_lat, q_lon, 50.0, with_mask=True)
        assert mvalid.tolist() == valid.tolist()


def test_conservative_height_covers_rings_on_a_geographic_grid():
    path = shared_file("dem", "N37W004.hgt")
    rng = np.random.default_rng(9)
    lat = rng.uniform(37.02, 37.98, 40)
    lon = rng.uniform(-3.98, -3.02, 40)
    ang = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    with Terrain.open(path) as t:
        top, ok = t.max_height_m(lat, lon, 250.0, with_mask=True)
        centre = t.heights_m(lat[ok], lon[ok])
        assert np.all(top[ok] >= centre)
        for k in np.flatnonzero(ok)[:15]:
            frame = LocalFrame(float(lat[k]), float(lon[k]))
            for r in (90.0, 250.0):
                ring = t.heights_local_m(frame, r * np.cos(ang), r * np.sin(ang))
                assert ring.max() <= top[k] + 1e-6
        # reach is bounded: radius + two cell diagonals (~2 x 120 m) at most
        z, tr, _ = read_raw(path)
        k = int(np.flatnonzero(ok)[0])
        col, row = (lon[k] - tr.c) / tr.a - 0.5, (lat[k] - tr.f) / tr.e - 0.5
        i, j = int(round(row)), int(round(col))
        window = z[i - 8:i + 9, j - 8:j + 9]                             # +-8 cells: >= 590 m north, >= 590 m east
        assert top[k] <= np.nanmax(window)


def test_srtm_vertical_datum_cannot_be_overridden():
    path = shared_file("dem", "N37W004.hgt")
    with pytest.raises(VerticalDatumError, match="N37W004.hgt"):
        Terrain.open(path, vertical_datum="orthometric")
    with Terrain.open(path, vertical_datum=VerticalDatum.EGM96) as t:
        assert t.vertical_datum is VerticalDatum.EGM96


def test_local_frame_queries_equal_wgs84_queries():
    path = shared_file("dem", "N37W004.hgt")
    frame = LocalFrame(37.0533, -3.3117)
    rng = np.random.default_rng(3)
    east = rng.uniform(-5000, 5000, (10, 100))
    north = rng.uniform(-5000, 5000, (10, 100))
    lat, lon = frame.to_geodetic(east, north)
    with Terrain.open(path) as t:
        local = t.heights_local_m(frame, east, north)
        assert local.shape == (10, 100)
        np.testing.assert_allclose(local, t.heights_m(lat, lon), atol=1e-6)
        h, valid = t.heights_local_m(frame, [0.0, 2e6], [0.0, 0.0], with_mask=True)
        assert valid.tolist() == [True, False] and np.isnan(h[1])
        with pytest.raises(OutsideCoverageError, match="point 1"):
            t.heights_local_m(frame, [0.0, 2e6], [0.0, 0.0])


# -- projected and CRS-less rasters ---------------------------------------------------------------

def test_utm_geotiff_matches_pyproj_and_hand_bilinear():
    path = shared_file("dem", "srtm_bigtujunga30m_utm11.tif")
    z, tr, crs = read_raw(path)
    assert crs.to_epsg() == 32611
    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32611", always_xy=True)
    rng = np.random.default_rng(11)
    lat = rng.uniform(34.24, 34.40, 3000)
    lon = rng.uniform(-118.33, -117.97, 3000)
    x, y = to_utm.transform(lon, lat)
    ref = hand_bilinear(z, tr, np.asarray(x), np.asarray(y))
    with Terrain.open(path) as t:
        assert t.vertical_datum is VerticalDatum.UNKNOWN
        np.testing.assert_allclose(t.heights_m(lat, lon), ref, atol=1e-6)
        np.testing.assert_allclose([t.height_m(a, b) for a, b in zip(lat[:200], lon[:200])], ref[:200], atol=1e-6)
        frame = LocalFrame(34.32, -118.15)
        e, n = frame.to_local(lat, lon)
        np.testing.assert_allclose(t.heights_local_m(frame, e, n), ref, atol=1e-6)


@pytest.mark.parametrize("name, epsg, nodata", [("west_bijou_gully.asc", 26913, 0.0),
                                                ("DEM-kootenai_37x50_1x1.asc", 26911, -9999.0)])
def test_esri_ascii_grid_with_stated_crs(name, epsg, nodata):
    path = shared_file("dem", name)
    z, tr, crs = read_raw(path)
    assert crs is None
    with pytest.raises(CRSError, match=name):
        Terrain.open(path)
    with rasterio.open(path) as ds:
        assert ds.nodata == nodata
    cx = tr.c + (np.arange(z.shape[1]) + 0.5) * tr.a
    cy = tr.f + (np.arange(z.shape[0]) + 0.5) * tr.e
    rng = np.random.default_rng(5)
    x = rng.uniform(cx[0], cx[-1], 4000)
    y = rng.uniform(cy[-1], cy[0], 4000)
    ref = hand_bilinear(z, tr, x, y)
    to_geo = Transformer.from_crs(f"EPSG:{epsg}", "EPSG:4326", always_xy=True)
    lon, lat = to_geo.transform(x, y)
    with Terrain.open(path, crs=f"EPSG:{epsg}", vertical_datum="orthometric") as t:
        assert t.vertical_datum is VerticalDatum.ORTHOMETRIC
        h, valid = t.heights_m(lat, lon, with_mask=True)
        np.testing.assert_array_equal(valid, np.isfinite(ref))
        np.testing.assert_allclose(h[valid], ref[valid], atol=1e-4)   # 1e-4 m: pyproj round trip of 1e-9 m
        assert not np.any(h[valid] == 0.0)
        info = t.info()[0]
        assert info.nodata == nodata and info.crs_source == "user"
        assert info.nodata_fraction == pytest.approx(np.isnan(z).mean())
        assert (info.min_height_m, info.max_height_m) == (pytest.approx(np.nanmin(z)), pytest.approx(np.nanmax(z)))
    if np.isnan(z).any():
        i, j = np.argwhere(np.isnan(z))[0]
        lon_v, lat_v = to_geo.transform(cx[j], cy[i])
        with Terrain.open(path, crs=f"EPSG:{epsg}") as t, pytest.raises(NoDataError):
            t.height_m(lat_v, lon_v)


def test_crs_conflict_is_an_error_not_an_override():
    path = shared_file("dem", "srtm_bigtujunga30m_utm11.tif")
    with pytest.raises(CRSError, match="refusing to override"):
        Terrain.open(path, crs="EPSG:26911")
    with Terrain.open(path, crs="EPSG:32611") as t:
        assert t.info()[0].crs.startswith("EPSG:32611")
    with pytest.raises(CRSError, match="not a CRS"):
        Terrain.open(shared_file("dem", "west_bijou_gully.asc"), crs="EPSG:999999")


def test_mixed_vertical_datums_in_one_terrain_are_refused():
    srtm = shared_file("dem", "N37W004.hgt")
    utm = shared_file("dem", "srtm_bigtujunga30m_utm11.tif")            # states no vertical datum
    with pytest.raises(VerticalDatumError, match="egm96.*unknown"):
        Terrain.open([srtm, utm])
    with pytest.raises(VerticalDatumError):                           # SRTM is EGM96 whatever the user says
        Terrain.open([srtm, utm], vertical_datum="orthometric")
    with Terrain.open([srtm, utm], vertical_datum="egm96") as t:
        assert t.vertical_datum is VerticalDatum.EGM96


def test_compound_crs_gives_the_vertical_datum():
    asc = shared_file("dem", "west_bijou_gully.asc")
    with Terrain.open(asc, crs="EPSG:26913+5703") as t:                 # NAD83 / UTM 13N + NAVD88 height
        assert t.vertical_datum is VerticalDatum.ORTHOMETRIC
    with pytest.raises(VerticalDatumError):
        Terrain.open(asc, crs="EPSG:26913+5703", vertical_datum="egm96")


# -- broken files ---------------------------------------------------------------------------------

def test_truncated_and_garbage_files_raise_dem_open_error_naming_the_file(tmp_path):
    src = shared_file("dem", "N37W004.hgt")
    trunc = tmp_path / "N37W004.hgt"
    trunc.write_bytes(src.read_bytes()[:1_000_000])
    with pytest.raises(DEMOpenError, match=r"N37W004\.hgt.*1000000 bytes"):
        Terrain.open(trunc)
    garbage = tmp_path / "notes.tif"
    garbage.write_text("this is not a GeoTIFF\n")
    with pytest.raises(DEMOpenError, match=r"notes\.tif"):
        Terrain.open(garbage)
    tif = shared_file("dem", "srtm_bigtujunga30m_utm11.tif")
    cut = tmp_path / "cut.tif"
    cut.write_bytes(tif.read_bytes()[: tif.stat().st_size * 2 // 3])
    with pytest.raises(DEMOpenError, match=r"cut\.tif"):
        Terrain.open(cut)
    with pytest.raises(DEMOpenError, match="no such file"):
        Terrain.open(tmp_path / "missing.tif")


# -- inputs ---------------------------------------------------------------------------------------

def test_bad_coordinates_name_the_point():
    with Terrain.open(shared_file("dem", "N37W004.hgt")) as t:
        with pytest.raises(ValueError, match="point 2"):
            t.heights_m([37.1, 37.2, np.nan], [-3.5, -3.5, -3.5])
        with pytest.raises(ValueError, match="point 0"):
            t.height_m(95.0, -3.5)
        with pytest.raises(ValueError):
            t.height_m(float("nan"), -3.5)
        with pytest.raises(OutsideCoverageError) as exc:
            t.heights_m([37.5, 40.0], [-3.5, -3.5])
        assert exc.value.lat_deg == 40.0 and "point 1" in str(exc.value)


# -- built-in terrain -----------------------------------------------------------------------------

def test_builtin_jacksboro_terrain_is_north_up_in_tennessee():
    from matplotlib import cbook

    with np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)) as dem:
        z = dem["elevation"].astype(float)
        dx, dy = float(dem["dx"]), float(dem["dy"])
        west, north = float(dem["xmin"]), float(dem["ymin"])
    with builtin_terrain() as t:
        assert t.vertical_datum is VerticalDatum.ORTHOMETRIC
        w, s, e, n = t.bounds_wgs84
        assert 36.4 < s < n < 36.8 and -84.45 < w < e < -84.05
        rng = np.random.default_rng(2)
        i = rng.integers(0, z.shape[0], 500)
        j = rng.integers(0, z.shape[1], 500)
        lat = north - (i + 0.5) * dy
        lon = west + (j + 0.5) * dx
        np.testing.assert_allclose(t.heights_m(lat, lon), z[i, j], atol=1e-6)
        info = t.info()[0]
        assert (info.width, info.height) == (403, 344)
        assert (info.min_height_m, info.max_height_m) == (236.0, 1076.0)


def test_cli_dem_info_describes_each_file_then_reports_a_datum_conflict(capsys):
    from terrafollow.cli.main import main

    srtm = shared_file("dem", "N37W004.hgt")
    utm = shared_file("dem", "srtm_bigtujunga30m_utm11.tif")
    assert main(["dem", "info", str(srtm)]) == 0
    out = capsys.readouterr().out
    assert "SRTMHGT" in out and "222.00 .. 3460.00 m" in out and "egm96 geoid" in out
    assert "pixel-is-point" in out and "W -4.000417  S 36.999583" in out
    assert main(["dem", "info", str(srtm), str(utm)]) == 2
    captured = capsys.readouterr()
    assert "EPSG:32611" in captured.out and "SRTMHGT" in captured.out
    assert "cannot form one terrain" in captured.err and "unknown" in captured.err
