"""Terrain model on generated rasters: mosaics, block cache, smoothing, conservative heights, CLI."""

from __future__ import annotations

import numpy as np
import pytest
import rasterio
import rasterio.errors
from affine import Affine
from pyproj import Transformer

from terrafollow.cli.main import main
from terrafollow.errors import ConfigurationError, CRSError, DEMOpenError, NoDataError, OutsideCoverageError, VerticalDatumError
from terrafollow.geodesy import LocalFrame
from terrafollow.terrain import Terrain, VerticalDatum

CRS = "EPSG:25830"                      # ETRS89 / UTM 30N, the Spanish national grids' CRS
X0, Y0, CELL = 450_000.0, 4_110_000.0, 10.0
TO_GEO = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
SLOPE_E, SLOPE_N = 0.12, -0.07          # plane: 12 % up to the east, 7 % down to the north


def _north_up(west: float, north: float, xsize: float, ysize: float) -> Affine:
    """GDAL geotransform of a north-up grid whose top-left corner is (west, north)."""
    return Affine(xsize, 0.0, west, 0.0, -ysize, north)


def plane(x, y):
    return 1500.0 + SLOPE_E * (x - X0) + SLOPE_N * (y - Y0)


def write_tile(path, row0, col0, rows, cols, values=None, nodata=-9999.0, **extra):
    """A GeoTIFF whose cell (i, j) is global cell (row0 + i, col0 + j) of one 10 m grid; heights = plane."""
    tr = _north_up(X0 + col0 * CELL, Y0 - row0 * CELL, CELL, CELL)
    if values is None:
        jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
        x, y = tr.c + (jj + 0.5) * CELL, tr.f - (ii + 0.5) * CELL
        values = plane(x, y)
    with rasterio.open(path, "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                       crs=CRS, transform=tr, nodata=nodata, **extra) as dst:
        dst.write(values.astype(np.float32), 1)
    return path


def to_latlon(x, y):
    lon, lat = TO_GEO.transform(x, y)
    return np.asarray(lat), np.asarray(lon)


@pytest.fixture
def quad_tiles(tmp_path):
    """2 x 2 adjacent 100 x 120 cell tiles (no overlap): seams fall between cell centres of two files."""
    return [write_tile(tmp_path / f"t{r}{c}.tif", 100 * r, 120 * c, 100, 120) for r in (0, 1) for c in (0, 1)]


def random_xy(rng, n, margin=0.5):
    x = rng.uniform(X0 + margin * CELL, X0 + (240 - margin) * CELL, n)
    y = rng.uniform(Y0 - (200 - margin) * CELL, Y0 - margin * CELL, n)
    return x, y


def test_mosaic_of_adjacent_tiles_is_seamless(quad_tiles):
    rng = np.random.default_rng(0)
    x, y = random_xy(rng, 5000)
    # include the one-cell strips between tiles, which no single tile covers with cell centres
    x = np.r_[x, np.full(50, X0 + 120 * CELL), rng.uniform(X0 + 5, X0 + 2395, 50)]
    y = np.r_[y, rng.uniform(Y0 - 1995, Y0 - 5, 50), np.full(50, Y0 - 100 * CELL)]
    lat, lon = to_latlon(x, y)
    with Terrain.open(quad_tiles) as t:
        np.testing.assert_allclose(t.heights_m(lat, lon), plane(x, y), atol=2e-3)   # float32 storage of ~1500 m
        np.testing.assert_allclose([t.height_m(a, b) for a, b in zip(lat[-100:], lon[-100:])], plane(x, y)[-100:], atol=2e-3)
        assert len(t.info()) == 4
        outside_lat, outside_lon = to_latlon(X0 + 2.0, Y0 - 500.0)        # inside the area, outside cell centres
        with pytest.raises(OutsideCoverageError):
            t.height_m(outside_lat, outside_lon)
    with Terrain.open(quad_tiles[:1]) as single:
        lat1, lon1 = to_latlon(X0 + 120 * CELL, Y0 - 500.0)
        with pytest.raises(OutsideCoverageError):
            single.height_m(lat1, lon1)


def test_later_tile_fills_voids_of_an_earlier_one(tmp_path):
    z = np.full((50, 50), 700.0)
    z[20:23, 30:33] = -9999.0
    holed = write_tile(tmp_path / "holed.tif", 0, 0, 50, 50, values=z)
    full = write_tile(tmp_path / "full.tif", 0, 0, 50, 50, values=np.full((50, 50), 710.0))
    lat, lon = to_latlon(X0 + 31.5 * CELL, Y0 - 21.5 * CELL)
    with Terrain.open(holed) as t, pytest.raises(NoDataError):
        t.height_m(lat, lon)
    with Terrain.open([holed, full]) as t:
        assert t.height_m(lat, lon) == pytest.approx(710.0)
        far_lat, far_lon = to_latlon(X0 + 5.5 * CELL, Y0 - 5.5 * CELL)
        assert t.height_m(far_lat, far_lon) == pytest.approx(700.0)      # first tile wins where it has data


def test_scalar_queries_agree_with_batches_on_overlapping_tiles_with_voids(tmp_path):
    rng = np.random.default_rng(8)
    a = rng.normal(500.0, 20.0, (60, 70))
    a[10:14, 50:60] = -9999.0                                        # voids inside the overlap
    b = rng.normal(520.0, 20.0, (80, 60))
    b[70:72, 5:8] = -9999.0                                          # voids nobody fills
    ta = write_tile(tmp_path / "a.tif", 0, 0, 60, 70, values=a)
    tb = write_tile(tmp_path / "b.tif", 20, 40, 80, 60, values=b)    # overlaps a's rows 20-59, cols 40-69
    x = rng.uniform(X0, X0 + 100 * CELL, 3000)
    y = rng.uniform(Y0 - 100 * CELL, Y0, 3000)
    lat, lon = to_latlon(x, y)
    for order in ([ta, tb], [tb, ta]):
        with Terrain.open(order) as t:
            h, valid = t.heights_m(lat, lon, with_mask=True)
            assert 0.3 < valid.mean() < 0.95
            for k in range(lat.size):
                if valid[k]:
                    assert t.height_m(lat[k], lon[k]) == h[k]
                else:
                    with pytest.raises((NoDataError, OutsideCoverageError)):
                        t.height_m(lat[k], lon[k])


def test_block_cache_stays_bounded_and_blocks_agree_with_whole_reads(tmp_path):
    rng = np.random.default_rng(1)
    z = rng.normal(1000.0, 50.0, (1100, 1300))
    z[500:503, 640:645] = -9999.0
    path = write_tile(tmp_path / "big.tif", 0, 0, 1100, 1300, values=z, tiled=True, blockxsize=128, blockysize=128)
    x = rng.uniform(X0 + 5, X0 + 12995, 20000)
    y = rng.uniform(Y0 - 10995, Y0 - 5, 20000)
    x[10:20] = X0 + (642 + rng.uniform(0, 1, 10)) * CELL           # next to the void
    y[10:20] = Y0 - (501 + rng.uniform(0, 1, 10)) * CELL
    with Terrain.open(path, cache_bytes=1 << 20) as small, Terrain.open(path, cache_bytes=64 << 20) as whole:
        tile = small._tiles[0]
        assert tile.n_block_rows > 4 and tile.n_block_cols > 4
        x[:5] = X0 + (tile.block_cols * 3 + 0.5) * CELL               # on block seams (shared cell column/row)
        y[5:10] = Y0 - (tile.block_rows * 2 + 0.5) * CELL
        lat, lon = to_latlon(x, y)
        h_small, v_small = small.heights_m(lat, lon, with_mask=True)
        assert small.cache_nbytes <= (1 << 20) + 4 * 257 * 257 * 4
        h_whole, v_whole = whole.heights_m(lat, lon, with_mask=True)
        np.testing.assert_array_equal(v_small, v_whole)
        np.testing.assert_array_equal(h_small[v_small], h_whole[v_whole])
        assert not v_small.all()
        np.testing.assert_array_equal([small.height_m(a, b) for a, b in zip(lat[:200][v_small[:200]], lon[:200][v_small[:200]])],
                                      h_whole[:200][v_whole[:200]])


def test_smoothing_leaves_a_plane_unchanged_everywhere_including_edges(quad_tiles):
    rng = np.random.default_rng(2)
    x, y = random_xy(rng, 3000)
    lat, lon = to_latlon(x, y)
    with Terrain.open(quad_tiles, smoothing_m=25.0) as t:
        assert t.smoothing_m == 25.0
        np.testing.assert_allclose(t.heights_m(lat, lon), plane(x, y), atol=5e-3)


def test_smoothing_reduces_roughness_and_keeps_voids(tmp_path):
    rng = np.random.default_rng(3)
    z = 900.0 + rng.normal(0.0, 5.0, (80, 80))
    z[40:42, 40:42] = -9999.0
    path = write_tile(tmp_path / "rough.tif", 0, 0, 80, 80, values=z)
    ii, jj = np.meshgrid(np.arange(5, 30), np.arange(5, 30))
    x, y = X0 + (jj.ravel() + 0.5) * CELL, Y0 - (ii.ravel() + 0.5) * CELL
    lat, lon = to_latlon(x, y)
    void_lat, void_lon = to_latlon(X0 + 40.5 * CELL, Y0 - 40.5 * CELL)
    near_lat, near_lon = to_latlon(X0 + 43.5 * CELL, Y0 - 40.5 * CELL)
    with Terrain.open(path) as raw, Terrain.open(path, smoothing_m=20.0) as smooth:
        assert np.std(smooth.heights_m(lat, lon)) < 0.35 * np.std(raw.heights_m(lat, lon))
        assert np.mean(smooth.heights_m(lat, lon)) == pytest.approx(900.0, abs=1.0)
        with pytest.raises(NoDataError):
            smooth.height_m(void_lat, void_lon)
        assert abs(smooth.height_m(near_lat, near_lon) - 900.0) < 5.0     # voids never pull heights to 0 or -9999


def test_conservative_height_bounds_the_bilinear_surface(quad_tiles):
    rng = np.random.default_rng(4)
    x, y = random_xy(rng, 200, margin=20)
    lat, lon = to_latlon(x, y)
    radius = 60.0
    grad = np.hypot(SLOPE_E, SLOPE_N)
    with Terrain.open(quad_tiles) as t:
        top = t.max_height_m(lat, lon, radius)
        centre = t.heights_m(lat, lon)
        assert np.all(top >= centre + grad * radius - 0.02)              # the plane rises grad*R within R
        assert np.all(top <= centre + grad * (radius + 2 * np.hypot(CELL, CELL)) + 0.02)
        frame = LocalFrame(float(lat[0]), float(lon[0]))
        ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        for r in (0.0, 30.0, radius):
            ring = t.heights_local_m(frame, r * np.cos(ang), r * np.sin(ang))
            assert np.all(ring <= top[0] + 1e-6)
        assert t.max_height_m(float(lat[0]), float(lon[0]), 0.0) >= centre[0]
        edge_lat, edge_lon = to_latlon(X0 + 30.0, Y0 - 1000.0)           # disc reaches past the DEM edge
        with pytest.raises(OutsideCoverageError):
            t.max_height_m(edge_lat, edge_lon, radius)
        with pytest.raises(ValueError):
            t.max_height_m(lat, lon, -1.0)


def test_mosaic_of_tiles_in_different_crs(tmp_path):
    utm = write_tile(tmp_path / "utm.tif", 0, 0, 60, 60, values=np.full((60, 60), 100.0))
    lat0, lon0 = to_latlon(X0 + 300.0, Y0 - 300.0)
    geo = tmp_path / "geo.tif"
    with rasterio.open(geo, "w", driver="GTiff", width=40, height=40, count=1, dtype="int16", crs="EPSG:4326",
                       transform=_north_up(float(lon0) + 0.05, float(lat0) + 0.01, 0.001, 0.001)) as dst:
        dst.write(np.full((40, 40), 200, np.int16), 1)
    with Terrain.open([utm, geo]) as t:
        h = t.heights_m([lat0, lat0 - 0.005], [lon0, lon0 + 0.07])
        assert h.tolist() == [pytest.approx(100.0), pytest.approx(200.0)]
        assert t.height_m(lat0 - 0.005, lon0 + 0.07) == pytest.approx(200.0)
        w, s, e, n = t.bounds_wgs84
        assert w < lon0 < lon0 + 0.07 < e


def test_open_arguments_are_checked(quad_tiles):
    with pytest.raises(ConfigurationError):
        Terrain.open([])
    with pytest.raises(ConfigurationError):
        Terrain.open(quad_tiles, smoothing_m=-1.0)
    with pytest.raises(ConfigurationError):
        Terrain.open(quad_tiles, cache_bytes=10)
    with pytest.raises(ConfigurationError, match="vertical datum"):
        Terrain.open(quad_tiles, vertical_datum="mean sea level-ish")
    with Terrain.open(quad_tiles, vertical_datum="orthometric") as t:
        assert t.vertical_datum is VerticalDatum.ORTHOMETRIC


# -- CLI ------------------------------------------------------------------------------------------

def test_cli_dem_info_prints_each_file(quad_tiles, capsys):
    assert main(["dem", "info", str(quad_tiles[0]), str(quad_tiles[1]), "--vertical-datum", "orthometric"]) == 0
    out = capsys.readouterr().out
    assert out.count("EPSG:25830") == 2 and "120 x 100 cells" in out and "10 x 10 metre" in out
    assert "orthometric" in out and "bounds WGS84" in out and "terrain: 2 files" in out


def test_cli_dem_info_builtin_and_errors(tmp_path, capsys):
    assert main(["dem", "info", "builtin"]) == 0
    out = capsys.readouterr().out
    assert "403 x 344 cells" in out and "orthometric" in out and "236.00 .. 1076.00 m" in out
    assert main(["dem", "info", "--builtin"]) == 0
    capsys.readouterr()
    asc = tmp_path / "grid.asc"
    asc.write_text("ncols 3\nnrows 3\nxllcorner 450000\nyllcorner 4100000\ncellsize 5\nNODATA_value -9999\n"
                   "1 2 3\n4 -9999 6\n7 8 9\n")
    assert main(["dem", "info", str(asc)]) == 2
    assert "grid.asc" in capsys.readouterr().err
    assert main(["dem", "info", str(asc), "--dem-crs", "EPSG:25830"]) == 0
    out = capsys.readouterr().out
    assert "stated by --dem-crs" in out and "11.1111 % of cells" in out and "unknown" in out


@pytest.mark.parametrize("crs, datum", [("EPSG:25830+5782", VerticalDatum.ORTHOMETRIC),   # ETRS89 UTM30 + Alicante
                                        ("EPSG:4326+5773", VerticalDatum.EGM96),
                                        ("EPSG:32611+3855", VerticalDatum.EGM2008),
                                        ("EPSG:4979", VerticalDatum.WGS84_ELLIPSOID),
                                        ("EPSG:25830", None)])
def test_vertical_datum_is_read_from_the_crs(crs, datum):
    from pyproj import CRS as ProjCRS

    from terrafollow.terrain.datum import datum_from_crs

    assert datum_from_crs(ProjCRS.from_user_input(crs)) is datum


def test_geotiff_with_a_compound_crs_states_its_datum(tmp_path):
    path = tmp_path / "compound.tif"
    with rasterio.open(path, "w", driver="GTiff", width=20, height=20, count=1, dtype="float32",
                       crs=rasterio.crs.CRS.from_user_input("EPSG:25830+5782"),
                       transform=_north_up(X0, Y0, CELL, CELL)) as dst:
        dst.write(np.full((20, 20), 650.0, np.float32), 1)
    with Terrain.open(path) as t:
        assert t.vertical_datum is VerticalDatum.ORTHOMETRIC
        assert t.info()[0].crs.startswith("EPSG:25830")
    with pytest.raises(VerticalDatumError, match="egm96"):
        Terrain.open(path, vertical_datum="egm96")


# -- damaged georeferencing (issue 13) --------------------------------------------------------------

def _tiff_tag_entries(data: bytes) -> dict[int, int]:
    """Tag id -> byte offset of its entry in a classic little-endian TIFF's first IFD."""
    assert data[:4] == b"II*\x00"
    ifd = int.from_bytes(data[4:8], "little")
    count = int.from_bytes(data[ifd:ifd + 2], "little")
    return {int.from_bytes(data[e:e + 2], "little"): e for e in range(ifd + 2, ifd + 2 + 12 * count, 12)}


def test_geotiff_with_damaged_georeferencing_tags_is_refused_at_open_naming_the_file(tmp_path):
    good = write_tile(tmp_path / "good.tif", 0, 0, 20, 30)
    data = bytearray(good.read_bytes())
    entries = _tiff_tag_entries(bytes(data))
    for tag in (33550, 33922):          # ModelPixelScale, ModelTiepoint: GDAL then has no geotransform
        data[entries[tag]:entries[tag] + 2] = (65000).to_bytes(2, "little")
    damaged = tmp_path / "damaged.tif"
    damaged.write_bytes(bytes(data))
    with pytest.warns(rasterio.errors.NotGeoreferencedWarning), rasterio.open(damaged) as ds:  # GDAL: identity transform, CRS intact
        assert ds.transform.is_identity and ds.crs is not None
    with pytest.raises(DEMOpenError, match=r"damaged\.tif: has no usable geotransform"):
        Terrain.open(damaged)
    with Terrain.open(good) as t:       # the undamaged file still opens
        assert t.bounds_wgs84[0] < t.bounds_wgs84[2]


@pytest.mark.parametrize("xsize, ysize, what", [
    (0.0, 10.0, "no usable geotransform"),           # GDAL stores a zero cell size as a lone tie point
    (float("nan"), 10.0, "not a usable grid"),
    (float("inf"), 10.0, "not a usable grid"),
    (1e-300, 10.0, "not a usable"),
])
def test_zero_or_non_finite_resolution_is_refused_at_open(tmp_path, xsize, ysize, what):
    path = tmp_path / "res.tif"
    with rasterio.open(path, "w", driver="GTiff", width=4, height=3, count=1, dtype="float32", crs=CRS,
                       transform=_north_up(X0, Y0, xsize, ysize)) as dst:
        dst.write(np.ones((3, 4), np.float32), 1)
    with pytest.raises(DEMOpenError, match=rf"res\.tif: .*{what}"):
        Terrain.open(path)


def test_geographic_raster_off_the_globe_is_refused(tmp_path):
    path = tmp_path / "polar.tif"
    with rasterio.open(path, "w", driver="GTiff", width=4, height=3, count=1, dtype="float32", crs="EPSG:4326",
                       transform=_north_up(-3.5, 1e6, 0.1, 0.1)) as dst:
        dst.write(np.ones((3, 4), np.float32), 1)
    with pytest.raises(DEMOpenError, match=r"polar\.tif: cell centres reach latitude"):
        Terrain.open(path)


def test_projected_coordinates_outside_the_projection_are_refused(tmp_path):
    """A northing of 52 million km (a digit too many in a header) maps to some lat/lon that maps back elsewhere."""
    path = tmp_path / "far.asc"
    path.write_text("ncols 3\nnrows 2\nxllcorner 319370\nyllcorner 52242888227\ncellsize 90\nNODATA_value -9999\n"
                    "1 2 3\n4 5 6\n")
    with pytest.raises(DEMOpenError, match=r"far\.asc: the raster's area .* has no place on the globe"):
        Terrain.open(path, crs=CRS)
    path.write_text(path.read_text().replace("52242888227", "4110000"))
    with Terrain.open(path, crs=CRS) as t:
        assert 37.0 < t.bounds_wgs84[1] < 37.2


def test_raster_on_another_celestial_body_is_a_crs_error_naming_the_file(tmp_path):
    """PROJ relates no Mars (or damaged, off-Earth-sized) ellipsoid to WGS84: refused, not a ProjError traceback."""
    path = tmp_path / "mars.tif"
    with rasterio.open(path, "w", driver="GTiff", width=4, height=3, count=1, dtype="float32",
                       crs="+proj=longlat +a=3396190 +b=3376200 +no_defs", transform=_north_up(10.0, 20.0, 0.01, 0.01)) as dst:
        dst.write(np.ones((3, 4), np.float32), 1)
    with pytest.raises(CRSError, match=r"mars\.tif: PROJ cannot relate the CRS .*3396190 m\) to WGS84"):
        Terrain.open(path)
