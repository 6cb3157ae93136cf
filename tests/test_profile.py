"""Ground profile along a route: geodesic sampling, CSV/PNG output, the Calicanto route on real SRTM."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from pyproj import Geod

from conftest import shared_file
from terrafollow.analysis.profile import ground_profile, profile_figure, sample_route
from terrafollow.cli.main import main
from terrafollow.errors import ConfigurationError
from terrafollow.mission import load_mission
from terrafollow.terrain import Terrain

GEOD = Geod(ellps="WGS84")


def test_sampling_is_geodesic_and_never_coarser_than_the_step():
    lat = np.array([39.4437, 39.41458, 39.40])
    lon = np.array([-0.5589, -0.55811, -0.53])
    s = sample_route(lat, lon, 10.0)
    _, _, legs = GEOD.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    assert s.distance_m[-1] == pytest.approx(legs.sum(), abs=1e-6)
    np.testing.assert_allclose(s.waypoint_distance_m, [0.0, legs[0], legs.sum()], atol=1e-6)
    # consecutive samples: spacing <= step, and their geodesic distance equals the distance difference
    _, _, gaps = GEOD.inv(s.lon_deg[:-1], s.lat_deg[:-1], s.lon_deg[1:], s.lat_deg[1:])
    assert gaps.max() <= 10.0 + 1e-6
    np.testing.assert_allclose(gaps, np.diff(s.distance_m), atol=1e-3)
    # waypoints are samples, legs are numbered by their start waypoint
    assert (s.lat_deg[0], s.lat_deg[-1]) == (lat[0], lat[-1])
    assert set(np.unique(s.leg_index)) == {0, 1}


def test_bad_step_is_refused():
    with pytest.raises(ConfigurationError, match="step"):
        sample_route([39.0, 39.1], [0.0, 0.0], 0.0)


@pytest.mark.shared_data
def test_calicanto_route_profile_matches_the_paper(tmp_path):
    """Paper scenario A: a 3238 m route over ground between about 100 and 200 m (SRTM, EGM96)."""
    mission = load_mission(shared_file("missions", "calicanto_rural.kml"))
    with Terrain.open(shared_file("dem", "N39W001.hgt")) as t:
        p = ground_profile(t, mission, step_m=10.0)
    assert p.valid.all()
    # within 0.2 % of the paper's 3238 m (its own distance formula)
    assert p.length_m == pytest.approx(3238.0, rel=2e-3)
    assert 90.0 < np.min(p.ground_m) < 110.0 and 190.0 < np.max(p.ground_m) < 210.0
    assert p.vertical_datum == "egm96"
    path = p.write_csv(tmp_path / "profile.csv")
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == p.distance_m.size and rows[0].keys() >= {"distance_m", "lat_deg", "lon_deg", "ground_m_egm96"}
    assert float(rows[-1]["distance_m"]) == pytest.approx(p.length_m, abs=0.01)
    fig = profile_figure(p, target_agl_m=40.0)
    ax = fig.axes[0]
    assert "distance along route (m)" == ax.get_xlabel() and "egm96" in ax.get_ylabel()


@pytest.mark.shared_data
def test_profile_cli_writes_csv_and_png(tmp_path, capsys):
    code = main(["profile", "--dem", str(shared_file("dem", "N39W001.hgt")),
                 "--mission", str(shared_file("missions", "calicanto_rural.kml")),
                 "--step-m", "20", "--agl", "40", "--out", str(tmp_path)])
    assert code == 0
    assert (tmp_path / "profile.csv").stat().st_size > 0
    assert (tmp_path / "profile.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "route 3233.7 m" in capsys.readouterr().out


def test_points_off_the_dem_are_flagged_never_zero(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from terrafollow.mission import AltitudeFrame, Mission, Waypoint

    path = tmp_path / "small.tif"
    z = np.full((50, 50), 500.0, np.float32)  # 0.001 deg cells over lon -1.0..-0.95, lat 39.0..39.05
    with rasterio.open(path, "w", driver="GTiff", width=50, height=50, count=1, dtype="float32", crs="EPSG:4326",
                       transform=from_origin(-1.0, 39.05, 0.001, 0.001), nodata=-9999.0) as ds:
        ds.write(z, 1)
    wps = (Waypoint(39.02, -0.99, None, AltitudeFrame.UNSPECIFIED, None, "a"),
           Waypoint(39.02, -0.93, None, AltitudeFrame.UNSPECIFIED, None, "b"))
    with Terrain.open(path) as t:
        p = ground_profile(t, Mission(path="m", waypoints=wps), step_m=50.0)
    # coverage ends at the last cell centre, lon -0.9505
    inside = p.lon_deg <= -0.9505
    assert np.array_equal(p.valid, inside)
    assert np.all(p.ground_m[inside] == 500.0) and np.all(np.isnan(p.ground_m[~inside]))
    rows = list(csv.DictReader(p.write_csv(tmp_path / "p.csv").open()))
    assert all(r["ground_m_unknown"] == "" and r["valid"] == "0" for r, ok in zip(rows, inside) if not ok)
    profile_figure(p, 40.0)  # draws with the gap marked
