"""``plan --frame terrain``: terrain-frame (10) waypoints for ArduPilot's own terrain following, densified only
where its grid would cut a ridge; the written files read back as frame-10 waypoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from terrafollow.analysis.profile import sample_route
from terrafollow.cli.main import main
from terrafollow.geodesy import LocalFrame
from terrafollow.mission import AltitudeFrame, Mission, Waypoint, load_mission
from terrafollow.planning import PlanError, PlanParams, plan_mission, write_planned
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.terrain.ap_grid import dem_sampler, flown_height_m, grid_position

RIDGE_HEIGHT_M = 40.0
RIDGE_SIGMA_M = 12.0      # a ridge ~40 m wide: far narrower than the 100 m grid spacing
ORIGIN = (500000.0, 4100000.0)  # UTM 30N, ~37 N
CELL_M = 5.0
SIZE = 800                # 4 km square


def _crest_north_m() -> float:
    """~2 km north of the south edge, half-way between two rows of ArduPilot's 100 m grid at the route."""
    from pyproj import Transformer

    lon, lat = Transformer.from_crs("EPSG:32630", "EPSG:4326", always_xy=True).transform(ORIGIN[0] + 2000.0,
                                                                                          ORIGIN[1] + 2000.0)
    frac = float(grid_position([lat], [lon], 100).frac_x[0])
    return 2000.0 + (0.5 - frac) * 100.0


CREST_M = _crest_north_m()


@pytest.fixture(scope="module")
def ridge_dem(tmp_path_factory):
    """Flat ground at 600 m (south half) and one narrow east-west ridge at 2 km north of the south edge."""
    path = tmp_path_factory.mktemp("ridge") / "ridge.tif"
    north = (np.arange(SIZE)[::-1] + 0.5) * CELL_M          # metres north of the south edge, row order
    z = 600.0 + RIDGE_HEIGHT_M * np.exp(-0.5 * ((north - CREST_M) / RIDGE_SIGMA_M) ** 2)
    with rasterio.open(path, "w", driver="GTiff", width=SIZE, height=SIZE, count=1, dtype="float32", crs="EPSG:32630",
                       transform=from_origin(ORIGIN[0], ORIGIN[1] + SIZE * CELL_M, CELL_M, CELL_M)) as ds:
        ds.write(np.repeat(z[:, None], SIZE, axis=1).astype("float32")[None])
    with Terrain.open(path, vertical_datum="egm96") as t:
        yield t


def _route(terrain, south_m: float, north_m: float) -> Mission:
    from pyproj import Transformer

    to_geo = Transformer.from_crs("EPSG:32630", "EPSG:4326", always_xy=True)
    pts = [to_geo.transform(ORIGIN[0] + 2000.0, ORIGIN[1] + y) for y in (south_m, north_m)]
    return Mission("r", tuple(Waypoint(lat, lon, None, AltitudeFrame.UNSPECIFIED, None, f"wp{i}")
                              for i, (lon, lat) in enumerate(pts)))


def _flown_agl(terrain, planned) -> np.ndarray:
    """AGL the autopilot flies along the plan (its grid + the interpolated terrain-frame altitude), every 2 m."""
    alt = [it.alt_m for it in planned.items if it.command == 16]
    s = sample_route(planned.waypoint_lat_deg, planned.waypoint_lon_deg, 2.0)
    a = np.interp(s.distance_m, s.waypoint_distance_m, alt)
    z, ok = flown_height_m(dem_sampler(terrain), s.lat_deg, s.lon_deg, a, planned.params.terrain_spacing_m, planned.home)
    assert ok.all()
    return z - np.asarray(terrain.heights_m(s.lat_deg, s.lon_deg), float)


def test_a_ridge_between_grid_points_gets_waypoints_flat_ground_none(ridge_dem):
    p = PlanParams(agl_m=40.0, tolerance_m=5.0, frame="terrain", terrain_spacing_m=100)
    flat = plan_mission(ridge_dem, _route(ridge_dem, 300.0, 1700.0), p)
    assert flat.n_waypoints == 2 and all(it.frame == 10 for it in flat.items if it.command == 16)
    assert np.abs(_flown_agl(ridge_dem, flat) - 40.0).max() < 0.6   # whole-metre grid heights only
    crossing = plan_mission(ridge_dem, _route(ridge_dem, 1000.0, 3000.0), p)
    # the source route alone, flown on the 100 m grid, would cut the ridge far below the wanted height
    bare_params = PlanParams(agl_m=40.0, tolerance_m=50.0, frame="terrain", min_clearance_m=0.0)
    bare = plan_mission(ridge_dem, _route(ridge_dem, 1000.0, 3000.0), bare_params)
    assert bare.n_waypoints == 2 and _flown_agl(ridge_dem, bare).min() < 40.0 - 0.5 * RIDGE_HEIGHT_M
    with pytest.raises(PlanError, match="below the 5 m minimum"):   # with the default clearance it is refused
        plan_mission(ridge_dem, _route(ridge_dem, 1000.0, 3000.0), PlanParams(agl_m=40.0, tolerance_m=50.0,
                                                                               frame="terrain"))
    added = crossing.n_waypoints - 2
    assert 1 <= added <= 6
    frame = LocalFrame(float(crossing.waypoint_lat_deg[0]), float(crossing.waypoint_lon_deg[0]))
    _, north = frame.to_local(crossing.waypoint_lat_deg[1:-1], crossing.waypoint_lon_deg[1:-1])
    assert np.all(np.abs(north + 1000.0 - CREST_M) < 100.0)   # all of them within a grid cell of the crest
    agl = _flown_agl(ridge_dem, crossing)
    assert agl.min() >= 40.0 - 5.0 - 0.5 and crossing.check.min_clearance_m > 30.0


def test_frame_10_files_read_back(tmp_path):
    terrain = builtin_terrain()
    src = tmp_path / "src.waypoints"
    src.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t36.55\t-84.246\t300\t1\n"
                   "1\t0\t3\t16\t0\t0\t0\t0\t36.55\t-84.246\t40\t1\n2\t0\t3\t16\t0\t0\t0\t0\t36.57\t-84.246\t40\t1\n")
    planned = plan_mission(terrain, load_mission(src), PlanParams(agl_m=40.0, frame="terrain"))
    alt = [it.alt_m for it in planned.items if it.command == 16]
    assert planned.n_waypoints > 2 and max(alt) > 40.0       # Jacksboro's ridges need some
    for ext in (".plan", ".waypoints", ".csv"):
        back = load_mission(write_planned(planned, tmp_path / f"p{ext}"))
        assert [w.alt_frame for w in back.waypoints] == [AltitudeFrame.TERRAIN] * planned.n_waypoints
        np.testing.assert_allclose(back.alt_m, alt, atol=1e-4)
        np.testing.assert_allclose(back.lat_deg, planned.waypoint_lat_deg, atol=1e-9)
    doc = json.loads((tmp_path / "p.plan").read_text())["mission"]
    wps = [i for i in doc["items"] if i["command"] == 16]
    assert doc["globalPlanAltitudeMode"] == 4 and all(i["frame"] == 10 and i["AltitudeMode"] == 4 for i in wps)
    assert all(line.split("\t")[2] == "10" for line in (tmp_path / "p.waypoints").read_text().splitlines()[2:]
               if line.split("\t")[3] == "16")


def test_cli_names_the_autopilot_settings_and_refuses_a_route_whose_grid_leaves_the_dem(ridge_dem, tmp_path, capsys):
    dem = ridge_dem.paths[0]
    src = tmp_path / "r.csv"
    m = _route(ridge_dem, 300.0, 1700.0)
    src.write_text("lat,lon\n" + "\n".join(f"{w.lat_deg!r},{w.lon_deg!r}" for w in m.waypoints) + "\n")
    out = tmp_path / "r.waypoints"
    base = ["plan", "--dem", str(dem), "--vertical-datum", "egm96", "--mission", str(src), "--agl", "40",
            "--frame", "terrain", "--no-report"]
    assert main(base + ["--terrain-spacing", "30", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "TERRAIN_ENABLE=1" in text and "TERRAIN_SPACING=30" in text and "terrafollow fly --auto" in text
    # 20 m from the DEM's west edge: the route is on the DEM, the 100 m grid points west of it are not
    edge = Mission("e", tuple(Waypoint(w.lat_deg, w.lon_deg - (2000.0 - 20.0) / 89000.0, None, AltitudeFrame.UNSPECIFIED,
                                       None, f"wp{i}") for i, w in enumerate(m.waypoints)))
    with pytest.raises(PlanError, match=r"lat 3\d\.\d{6}, lon -\d\.\d{6}.*ArduPilot's grid points"):
        plan_mission(ridge_dem, edge, PlanParams(frame="terrain"))


def test_simulate_auto_flies_the_grid_within_the_ridge_threshold(ridge_dem, tmp_path):
    """``simulate --auto`` of a frame-10 plan flies ArduPilot's grid, not the DEM. Bound below the wanted AGL:
    the plan's ridge threshold (5 m) + the grid's whole-metre rounding (0.5 m) + AUTO's vertical tracking on
    a climbing leg (position P 1/s at <= WPNAV_SPEED_UP 2.5 m/s, the feed-forward taking most: 1.5 m)."""
    from terrafollow.sim.auto import simulate_auto

    for tolerance, bound_below in ((5.0, 5.0 + 0.5 + 1.5), (50.0, None)):
        planned = plan_mission(ridge_dem, _route(ridge_dem, 1500.0, 2600.0),
                               PlanParams(agl_m=40.0, tolerance_m=tolerance, frame="terrain", min_clearance_m=0.0))
        result = simulate_auto(ridge_dem, load_mission(write_planned(planned, tmp_path / f"r{tolerance:g}.plan")), 40.0)
        assert result.completed
        log = result.log
        on = log.waypoint_index >= 1
        agl = log.agl_m[on]
        flat = np.abs(log.north_m[on] + 1500.0 - CREST_M) > 150.0
        assert np.abs(agl[flat] - 40.0).max() < 0.5 + 0.5       # rounding + tracking on level legs
        if bound_below is None:   # the source route alone: the grid cuts the ridge, as on the autopilot
            assert agl.min() < 40.0 - 0.5 * RIDGE_HEIGHT_M
        else:
            assert agl.min() >= 40.0 - bound_below and agl.max() <= 40.0 + bound_below
