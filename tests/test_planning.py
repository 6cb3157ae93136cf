"""terrafollow plan: terrain-adjusted AUTO missions on the shared real DEMs, their files and their refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terrafollow.analysis.profile import sample_route
from terrafollow.cli.main import main
from terrafollow.mission import AltitudeFrame, EndAction, Mission, Waypoint, load_mission
from terrafollow.planning import PlanError, PlanParams, plan_mission, write_planned
from terrafollow.safety.preflight import PAPER_ERROR_BOUND_M, conservative_ground
from terrafollow.terrain import Terrain
from terrafollow.vehicle import VehicleParams
from tests.conftest import shared_file

MISSIONS = {
    "calicanto_rural.kml": ("N39W001.hgt",),
    "mulhacen_mountain.kml": ("N37W004.hgt", "N36W004.hgt"),
    "bigtujunga_steep.kml": ("srtm_bigtujunga30m_utm11.tif",),
}
EXTENSIONS = (".plan", ".waypoints", ".kml", ".csv")


def _open(mission_name: str) -> tuple[Terrain, Mission]:
    dems = [shared_file("dem", n) for n in MISSIONS[mission_name]]
    return Terrain.open(dems), load_mission(shared_file("missions", mission_name))


def _absolute_altitudes(m: Mission, home_alt_m: float) -> np.ndarray:
    out = []
    for w in m.waypoints:
        assert w.alt_frame in (AltitudeFrame.RELATIVE, AltitudeFrame.AMSL), w
        out.append(w.alt_m + (home_alt_m if w.alt_frame is AltitudeFrame.RELATIVE else 0.0))
    return np.array(out)


def _resample(terrain: Terrain, m: Mission, alt_m: np.ndarray, step_m: float):
    """AGL and clearance above check's conservative ground along the straight legs, every ``step_m``."""
    s = sample_route(m.lat_deg, m.lon_deg, step_m)
    ground = np.asarray(terrain.heights_m(s.lat_deg, s.lon_deg), float)
    z = np.interp(s.distance_m, s.waypoint_distance_m, alt_m)
    return z - ground, z - conservative_ground(terrain, s, ground, 3.0)


@pytest.mark.parametrize("mission_name", sorted(MISSIONS))
@pytest.mark.parametrize("tolerance", [2.0, 5.0, 10.0])
def test_planned_legs_resampled_every_2m_stay_in_the_band_and_above_clearance(mission_name, tolerance, tmp_path):
    terrain, mission = _open(mission_name)
    with terrain:
        planned = plan_mission(terrain, mission, PlanParams(agl_m=40.0, tolerance_m=tolerance))
        back = load_mission(write_planned(planned, tmp_path / "p.plan"))
        alt = _absolute_altitudes(back, planned.home[2])
        for step in (2.0, 0.7):  # the test's own sampling, also off the planner's sample points
            agl, clearance = _resample(terrain, back, alt, step)
            assert np.max(np.abs(agl - 40.0)) <= tolerance + 1e-6
            assert np.min(clearance) >= PAPER_ERROR_BOUND_M
    # fewer waypoints for a wider band; the corners of the source route are kept
    assert planned.n_waypoints >= len(mission.waypoints)
    for w in mission.waypoints:
        assert np.min(np.hypot(planned.waypoint_lat_deg - w.lat_deg, planned.waypoint_lon_deg - w.lon_deg)) < 1e-9


def test_wider_tolerance_needs_fewer_waypoints():
    terrain, mission = _open("mulhacen_mountain.kml")
    with terrain:
        counts = [plan_mission(terrain, mission, PlanParams(tolerance_m=t)).n_waypoints for t in (2.0, 5.0, 10.0)]
    assert counts[0] > counts[1] > counts[2]


def test_steep_legs_are_slowed_to_the_vertical_limits_with_do_change_speed():
    terrain, mission = _open("mulhacen_mountain.kml")
    vehicle = VehicleParams()
    with terrain:
        planned = plan_mission(terrain, mission, PlanParams(tolerance_m=5.0, speed_mps=10.0), vehicle)
    d = np.diff(planned.waypoint_distance_m)
    grade = np.diff(planned.waypoint_alt_m) / d
    vertical = grade * planned.leg_speed_mps
    assert np.all(vertical <= vehicle.wpnav_speed_up_mps + 1e-9)
    assert np.all(-vertical <= vehicle.wpnav_speed_dn_mps + 1e-9)
    assert np.min(planned.leg_speed_mps) < 10.0  # Mulhacen's slopes are steeper than 25 % in places
    # the speed the autopilot flies each leg at, replaying the items in order
    speed, flown = None, []
    for item in planned.items:
        if item.command == 178:
            speed = item.params[1]
        elif item.command == 16:
            flown.append(speed)
    np.testing.assert_allclose(flown[1:], planned.leg_speed_mps)


def test_flat_ground_keeps_only_the_source_waypoints(tmp_path):
    import rasterio
    from rasterio.transform import from_origin  # noqa: PLC0415

    path = tmp_path / "flat.tif"
    with rasterio.open(path, "w", driver="GTiff", width=200, height=200, count=1, dtype="float32", crs="EPSG:32630",
                       transform=from_origin(500000.0, 4400000.0, 10.0, 10.0)) as ds:
        ds.write(np.full((1, 200, 200), 812.0, np.float32))
    with Terrain.open(path) as terrain:
        w, s, e, n = terrain.bounds_wgs84
        lat = [s + 0.3 * (n - s), s + 0.7 * (n - s), s + 0.7 * (n - s)]
        lon = [w + 0.3 * (e - w), w + 0.3 * (e - w), w + 0.7 * (e - w)]
        m = Mission("route", tuple(Waypoint(la, lo, None, AltitudeFrame.UNSPECIFIED, None, f"wp{i}")
                                   for i, (la, lo) in enumerate(zip(lat, lon))))
        planned = plan_mission(terrain, m, PlanParams(tolerance_m=2.0))
    assert planned.n_waypoints == 3
    np.testing.assert_allclose(planned.waypoint_alt_m, 852.0)
    assert planned.check.worst_deviation_m < 1e-6


@pytest.mark.parametrize("ext", EXTENSIONS)
@pytest.mark.parametrize("frame", ["relative", "amsl"])
def test_written_files_read_back_to_the_planned_waypoints(ext, frame, tmp_path):
    terrain, mission = _open("calicanto_rural.kml")
    with terrain:
        planned = plan_mission(terrain, mission, PlanParams(tolerance_m=5.0, frame=frame))
    back = load_mission(write_planned(planned, tmp_path / f"p{ext}"))
    assert len(back.waypoints) == planned.n_waypoints
    np.testing.assert_allclose(back.lat_deg, planned.waypoint_lat_deg, atol=1e-9)
    np.testing.assert_allclose(back.lon_deg, planned.waypoint_lon_deg, atol=1e-9)
    home_alt = planned.home[2]
    if ext == ".kml":
        assert all(w.alt_frame is AltitudeFrame.AMSL for w in back.waypoints)
        np.testing.assert_allclose(back.alt_m, planned.waypoint_alt_m, atol=1e-3)
    else:
        np.testing.assert_allclose(_absolute_altitudes(back, home_alt), planned.waypoint_alt_m, atol=1e-3)
        expected = AltitudeFrame.RELATIVE if frame == "relative" else AltitudeFrame.AMSL
        assert all(w.alt_frame is expected for w in back.waypoints)
    speeds = [w.speed_mps for w in back.waypoints]
    if ext != ".kml":
        np.testing.assert_allclose(speeds[1:], planned.leg_speed_mps)
    if ext in (".plan", ".waypoints"):
        assert back.takeoff_alt_m == pytest.approx(planned.waypoint_alt_m[0] - home_alt, abs=0.01)
        assert back.home is not None and back.home.alt_m == pytest.approx(home_alt)


def test_source_take_off_speed_and_end_items_are_kept(tmp_path):
    terrain, mission = _open("calicanto_rural.kml")
    src = tmp_path / "src.waypoints"
    wps = mission.waypoints
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{wps[0].lat_deg}\t{wps[0].lon_deg}\t0\t1",
             "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t25\t1", "2\t0\t2\t178\t1\t7.5\t-1\t0\t0\t0\t0\t1"]
    lines += [f"{3 + i}\t0\t10\t16\t0\t0\t0\t0\t{w.lat_deg}\t{w.lon_deg}\t40\t1" for i, w in enumerate(wps)]
    lines.append(f"{3 + len(wps)}\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1")
    src.write_text("\n".join(lines) + "\n")
    source = load_mission(src)
    with terrain:
        planned = plan_mission(terrain, source, PlanParams(tolerance_m=5.0))
    back = load_mission(write_planned(planned, tmp_path / "out.plan"))
    assert back.takeoff_alt_m == 25.0
    assert back.end_action is EndAction.RETURN_TO_LAUNCH
    assert planned.speed_mps == 7.5 and back.default_speed_mps == 7.5
    assert max(w.speed_mps for w in back.waypoints) == 7.5


def test_plan_file_follows_qgc_schema(tmp_path):
    terrain, mission = _open("calicanto_rural.kml")
    with terrain:
        planned = plan_mission(terrain, mission, PlanParams(tolerance_m=5.0))
    doc = json.loads(write_planned(planned, tmp_path / "p.plan").read_text())
    assert {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"} <= set(doc)
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert {"cruiseSpeed", "hoverSpeed", "firmwareType", "vehicleType", "plannedHomePosition", "items", "version"} <= set(m)
    assert m["version"] == 2 and m["firmwareType"] == 3 and len(m["plannedHomePosition"]) == 3
    assert doc["geoFence"]["version"] == 2 and doc["rallyPoints"]["version"] == 2
    for seq, item in enumerate(m["items"], start=1):
        assert item["type"] == "SimpleItem" and item["doJumpId"] == seq and item["autoContinue"] is True
        assert isinstance(item["command"], int) and isinstance(item["frame"], int) and len(item["params"]) == 7
        if item["command"] in (16, 22):
            assert {"AMSLAltAboveTerrain", "Altitude", "AltitudeMode"} <= set(item)
            assert item["AltitudeMode"] == 1 and item["frame"] == 3 and item["Altitude"] == item["params"][6]
    assert m["items"][0]["command"] == 22


def test_refusals_write_nothing(tmp_path, capsys):
    dem = shared_file("dem", "N37W004.hgt")
    other = shared_file("dem", "N39W001.hgt")
    mission = shared_file("missions", "mulhacen_mountain.kml")
    out = tmp_path / "p.plan"
    # tolerance below the DEM's uncertainty
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--tolerance", "1", "--out", str(out)]) == 2
    assert "below the DEM's own uncertainty" in capsys.readouterr().err
    # stated product accuracy raises the uncertainty
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--tolerance", "5", "--dem-accuracy", "6",
                 "--out", str(out)]) == 2
    assert "stated accuracy 6 m" in capsys.readouterr().err
    # a mission off the DEM
    assert main(["plan", "--dem", str(other), "--mission", str(mission), "--out", str(out)]) == 2
    assert "leaves the DEM" in capsys.readouterr().err
    # more items than the autopilot stores
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--tolerance", "2", "--max-items", "50",
                 "--out", str(out)]) == 2
    assert "autopilot stores 50" in capsys.readouterr().err
    assert not out.exists()
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--out", str(tmp_path / "p.gpx")]) == 2
    assert not (tmp_path / "p.gpx").exists()


def test_agl_too_low_for_clearance_is_refused():
    terrain, mission = _open("calicanto_rural.kml")
    with terrain, pytest.raises(PlanError, match="clearance floor"):
        plan_mission(terrain, mission, PlanParams(agl_m=20.0, tolerance_m=2.0, min_clearance_m=25.0))


def test_cli_prints_the_figures(tmp_path, capsys):
    dem = shared_file("dem", "N39W001.hgt")
    mission = shared_file("missions", "calicanto_rural.kml")
    out = tmp_path / "c.waypoints"
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--agl", "40", "--tolerance", "5",
                 "--out", str(out), "--predict"]) == 0
    text = capsys.readouterr().out
    assert "planned:" in text and "worst AGL deviation" in text and "minimum clearance" in text
    assert "predicted in AUTO" in text
    assert out.read_text().startswith("QGC WPL 110")
    # and the report of the plan flown in simulated AUTO beside it, unless --no-report
    report = tmp_path / "c.waypoints.html"
    assert "plotly" in report.read_text()[:3_000_000] and "flown in AUTO" in report.read_text()
    report.unlink()
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--agl", "40", "--tolerance", "5",
                 "--out", str(out), "--no-report"]) == 0
    assert not report.exists()
