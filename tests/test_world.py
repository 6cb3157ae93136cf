"""The world the vehicle flies over apart from the map the controller reads, on the Oak Ridge lidar pair
(bare-earth DTM and top-of-canopy DSM on one 1 m grid): the variants, the simulator, the log, the metrics."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import rasterio
from pyproj import Transformer
from scipy.ndimage import map_coordinates

from conftest import shared_file
from terrafollow.analysis.metrics import flight_metrics
from terrafollow.cli.main import main
from terrafollow.control import ControllerParams
from terrafollow.control.preview import PreviewParams
from terrafollow.mission import AltitudeFrame, Mission, Waypoint
from terrafollow.sim.log import COLUMN_NAMES, WORLD_COLUMNS, FlightLog
from terrafollow.sim.simulator import SimulationError, simulate, simulate_batch
from terrafollow.terrain import Terrain
from terrafollow.terrain import variants

AGL_M = 40.0
UTM = "EPSG:32616"
# a 1 km route inside the 2 x 2 km area (x 739000-741000, y 3981000-3983000), across a ridge: UTM metres
ROUTE_UTM = ((739500.0, 3981500.0), (740300.0, 3982100.0))


def _mission() -> Mission:
    to_wgs84 = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
    wps = []
    for i, (x, y) in enumerate(ROUTE_UTM):
        lon, lat = to_wgs84.transform(x, y)
        wps.append(Waypoint(float(lat), float(lon), AGL_M, AltitudeFrame.TERRAIN, None, f"wp{i}"))
    return Mission(path="oak-ridge-1km", waypoints=tuple(wps))


@pytest.fixture(scope="module")
def pair():
    """(DTM path, DSM path)."""
    return shared_file("dem", "ornl_dtm_1m.tif"), shared_file("dem", "ornl_dsm_1m.tif")


def _bilinear_utm(path, lat_deg, lon_deg) -> np.ndarray:
    """Heights of a 1 m GeoTIFF at WGS84 points, bilinear on cell centres, independently of terrafollow.terrain."""
    with rasterio.open(path) as ds:
        z = ds.read(1).astype(np.float64)
        inv = ~ds.transform
    x, y = Transformer.from_crs("EPSG:4326", UTM, always_xy=True).transform(lon_deg, lat_deg)
    col, row = inv @ (np.asarray(x), np.asarray(y))
    return map_coordinates(z, [row - 0.5, col - 0.5], order=1, mode="nearest")


def test_dsm_world_under_dtm_map_true_agl_is_map_agl_minus_canopy(pair):
    dtm_path, dsm_path = pair
    mission = _mission()
    with Terrain.open(dtm_path) as dtm, Terrain.open(dsm_path) as dsm:
        result = simulate(dtm, mission, ControllerParams(target_agl_m=AGL_M), world=dsm)
    log = result.log
    assert result.completed
    assert log.world_agl_m[0] == pytest.approx(AGL_M, abs=1e-4)  # the take-off is from the world's ground
    canopy = _bilinear_utm(dsm_path, log.lat_deg, log.lon_deg) - _bilinear_utm(dtm_path, log.lat_deg, log.lon_deg)
    # the true AGL above the canopy is the map's AGL less the canopy under the track (float32 rasters, bilinear)
    np.testing.assert_allclose(log.world_agl_m, log.agl_m - canopy, atol=2e-3)
    m = flight_metrics(log, AGL_M)
    assert m.world_agl_error_mean_m == pytest.approx(m.agl_error_mean_m - canopy.mean(), abs=2e-3)
    assert canopy.mean() > 10.0  # forest: the README's DSM - DTM mean is 16.9 m
    assert m.world_min_agl_m == pytest.approx(float(np.min(log.agl_m - canopy)), abs=2e-3)
    assert m.world_min_agl_m < m.min_agl_m - 10.0
    assert m.true_min_agl_m == m.world_min_agl_m


@pytest.mark.parametrize("params", [ControllerParams(target_agl_m=AGL_M), PreviewParams(target_agl_m=AGL_M)],
                         ids=["paper-compiled", "preview-python"])
def test_world_equal_to_map_gives_the_same_log(pair, params):
    dtm_path, _ = pair
    mission = _mission()
    with Terrain.open(dtm_path) as dtm, Terrain.open(dtm_path) as again:
        alone = simulate(dtm, mission, params).log
        over = simulate(dtm, mission, params, world=again).log
    for name in COLUMN_NAMES:
        np.testing.assert_array_equal(getattr(alone, name), getattr(over, name), err_msg=name)
    np.testing.assert_array_equal(alone.world_agl_m, alone.agl_m)


def test_coarse_map_true_error_grows(pair):
    """A 90 m block mean of the DTM as the map over the 1 m DTM as the world: the map hides the ground's detail,
    so the true error has the map's error and the 90 m cells' departure from the ground in it."""
    dtm_path, _ = pair
    mission = _mission()
    coarse = variants.block_mean(variants.read_raster(dtm_path), 90.0)
    with coarse.terrain() as map90, Terrain.open(dtm_path) as dtm:
        log = simulate(map90, mission, ControllerParams(target_agl_m=AGL_M), world=dtm).log
    m = flight_metrics(log, AGL_M)
    departure = log.world_ground_m - log.ground_m  # the 1 m ground minus the 90 m map under the track
    assert np.std(departure) > 2.0
    assert m.world_agl_error_std_m > 1.5 * m.agl_error_std_m
    # the true error is the map's error less the departure: its std is at least the departure's less the map's
    assert m.world_agl_error_std_m >= np.std(departure) - m.agl_error_std_m


@pytest.mark.parametrize("bias_m", [10.0, -10.0])
def test_biased_map_offsets_the_true_agl(pair, bias_m):
    """The map = the world + bias: the controller holds the wanted height above the map, so the vehicle flies
    ``bias_m`` higher above the real ground (the altitude sensing has no ground in it). Row by row against the
    unbiased flight it cannot be compared: the stop rule turns the float32 rounding of the biased raster and the
    air 10 m higher into other stop timings (rows up to 8 m apart), so the comparison is of the means."""
    dtm_path, _ = pair
    mission = _mission()
    params = ControllerParams(target_agl_m=AGL_M)
    with Terrain.open(dtm_path) as dtm, variants.biased(variants.read_raster(dtm_path), bias_m).terrain() as biased:
        plain = flight_metrics(simulate(dtm, mission, params).log, AGL_M)
        # started where the unbiased flight starts relative to the map: the wanted height above it
        run = simulate_batch(biased, mission, params, world=dtm, start_agl_m=AGL_M + bias_m)
    log = run.log(0)
    np.testing.assert_allclose(log.world_agl_m, log.agl_m + bias_m, atol=1e-4)  # float32 heights near 300 m
    m = flight_metrics(log, AGL_M)
    # measured off by -0.12 / +0.15 m (+10 / -10 m of bias) with the profile's first sensor figures, +0.06 / +0.31 m
    # with the measured ones (0.04 m altitude error, no lag), +0.06 / -0.26 m with no altitude noise: the two flights'
    # stop timings differ, and each flight's mean of its 1.9 m std error is that uncertain
    assert m.world_agl_error_mean_m == pytest.approx(plain.agl_error_mean_m + bias_m, abs=0.5)
    assert m.agl_error_mean_m == pytest.approx(plain.agl_error_mean_m, abs=0.5)
    assert run.summary.world_agl_error_mean_m[0] == pytest.approx(m.world_agl_error_mean_m, abs=1e-9)
    assert run.summary.world_min_agl_m[0] == pytest.approx(m.world_min_agl_m, abs=1e-9)


def test_world_not_covering_the_route_names_the_point(pair):
    dtm_path, _ = pair
    mission = _mission()
    # moved 1.5 km east: the route's west end is off it
    with Terrain.open(dtm_path) as dtm, variants.shifted(variants.read_raster(dtm_path), 1500.0, 0.0).terrain() as off:
        with pytest.raises(SimulationError, match=r"oak-ridge-1km: the route leaves the world .* 0 m along it \(lat 35\.9"):
            simulate(dtm, mission, ControllerParams(target_agl_m=AGL_M), world=off)


def test_variants_from_the_data(pair):
    dtm_path, _ = pair
    r = variants.read_raster(dtm_path)
    a = variants.block_mean(r, 30.0)
    assert a.heights_m.shape == (66, 66) and a.cell_m == (30.0, 30.0)
    assert a.heights_m[0, 0] == pytest.approx(float(r.heights_m[:30, :30].astype(np.float64).mean()), abs=1e-3)
    s = variants.shifted(r, 60.0, -20.0)
    with r.terrain() as t0, s.terrain() as t1:
        to_wgs84 = Transformer.from_crs(UTM, "EPSG:4326", always_xy=True)
        lon0, lat0 = to_wgs84.transform(740000.3, 3982000.7)
        lon1, lat1 = to_wgs84.transform(740060.3, 3981980.7)
        assert t1.height_m(lat1, lon1) == pytest.approx(t0.height_m(lat0, lon0), abs=1e-6)
    box = variants.with_box(r, -84.340, 35.950, -84.338, 35.952, -20.0)
    changed = box.heights_m != r.heights_m
    assert 30_000 < changed.sum() < 50_000  # about 180 m x 222 m of 1 m cells
    np.testing.assert_allclose(box.heights_m[changed], r.heights_m[changed] - 20.0, atol=1e-4)


def test_dem_derive_writes_a_geotiff(pair, tmp_path, capsys):
    dtm_path, _ = pair
    out = tmp_path / "dtm90b.tif"
    assert main(["dem", "derive", "--dem", str(dtm_path), "--average", "90", "--bias", "10", "--out", str(out)]) == 0
    assert "block mean 90 m; bias +10 m" in capsys.readouterr().out
    with rasterio.open(out) as ds, rasterio.open(dtm_path) as src:
        assert ds.res == (90.0, 90.0) and ds.crs == src.crs
        z = ds.read(1)
        assert z[0, 0] == pytest.approx(float(src.read(1)[:90, :90].astype(np.float64).mean()) + 10.0, abs=1e-3)
    assert main(["dem", "derive", "--dem", str(dtm_path), "--shift", "60", "--out", str(out)]) == 2


def test_a_log_without_the_world_columns_still_loads(tmp_path):
    """A fly log written before the world columns (or by a real flight) reads with NaN world columns."""
    n = 5
    cols = {name: np.arange(n, dtype=float) for name in COLUMN_NAMES if name not in WORLD_COLUMNS}
    path = tmp_path / "old.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*cols, "state"])
        for i in range(n):
            w.writerow([*(cols[k][i] for k in cols), "follow"])
    log = FlightLog.read_csv(path)
    assert not log.has_world and np.isnan(log.world_agl_m).all() and len(log.world_ground_m) == n
    cols["agl_m"] = np.full(n, 40.0)
    m = flight_metrics(FlightLog(**cols), AGL_M)
    assert np.isnan(m.world_min_agl_m) and m.true_min_agl_m == 40.0


def test_simulate_cli_over_a_world_prints_writes_and_draws_both_agls(pair, tmp_path, capsys):
    import json

    dtm_path, dsm_path = pair
    mission = _mission()
    route = tmp_path / "route.csv"
    route.write_text("lat,lon\n" + "".join(f"{w.lat_deg:.7f},{w.lon_deg:.7f}\n" for w in mission.waypoints))
    out = tmp_path / "run"
    code = main(["simulate", "--dem", str(dtm_path), "--world", str(dsm_path), "--mission", str(route), "--agl", "40",
                 "--out", str(out), "--no-figures"])
    printed = capsys.readouterr().out
    meta = json.loads((out / "metrics.json").read_text())
    assert code == 0 and meta["world"]["paths"] == [str(dsm_path.resolve())]
    m = meta["metrics"]
    assert m["world_agl_error_mean_m"] < m["agl_error_mean_m"] - 10.0  # the canopy under the track
    assert f"{m['world_min_agl_m']:.1f} m" in printed.split("true minimum AGL (world)")[1].splitlines()[0]
    log = FlightLog.read_csv(out / "log.csv")
    assert log.has_world and flight_metrics(log, AGL_M).world_min_agl_m == pytest.approx(m["world_min_agl_m"], abs=1e-6)
    page = (out / "report.html").read_text()
    assert "true AGL error (world)" in page and "ground (world, flown over)" in page
