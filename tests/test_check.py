"""Pre-flight check on a generated DEM with known features, and on the shared missions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from pyproj import Transformer
from rasterio.transform import from_origin

from conftest import shared_file
from terrafollow.cli.main import main
from terrafollow.control import ControllerParams
from terrafollow.errors import ConfigurationError
from terrafollow.mission import AltitudeFrame, Mission, Waypoint, load_mission
from terrafollow.safety import PreflightLimits, Severity, check_mission
from terrafollow.terrain import Terrain
from terrafollow.vehicle.aero import max_level_speed_mps
from terrafollow.vehicle.params import VehicleParams

# A 4 km x 3 km UTM 30N grid of 10 m cells south-west corner (500000, 4316000), near 39.0 N 3.0 W.
# Bands of northing (local metres), each crossed west -> east by a test route:
#   y 2500-3000: gentle 2 % ground, a 40 m x 40 m void (cell centres x 1985-2015, y 2735-2765)
#   y 1500-2500: an 80 m cliff up at x = 2000
#   y  500-1500: a 150 m cliff down at x = 2000
#   y    0- 500: a 100 % ramp, 60 m up between x 2000 and 2060
X0, Y0, CELL, NX, NY = 500_000.0, 4_316_000.0, 10.0, 400, 300
NODATA = -9999.0
TO_WGS84 = Transformer.from_crs("EPSG:32630", "EPSG:4326", always_xy=True)


def _heights() -> np.ndarray:
    x = (np.arange(NX) + 0.5) * CELL
    y = (NY - np.arange(NY) - 0.5) * CELL  # row 0 is north
    xx, yy = np.meshgrid(x, y)
    z = 200.0 + 0.02 * xx
    cliff_up = (yy >= 1500) & (yy < 2500) & (xx > 2000)
    z[cliff_up] += 80.0
    cliff_down = (yy >= 500) & (yy < 1500) & (xx > 2000)
    z[cliff_down] -= 150.0
    ramp = yy < 500
    z[ramp] += np.clip(xx[ramp] - 2000.0, 0.0, 60.0)
    z[(np.abs(xx - 2000) < 25) & (np.abs(yy - 2750) < 25)] = NODATA
    return z.astype(np.float32)


@pytest.fixture(scope="module")
def dem_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("dem") / "bands_utm30.tif"
    with rasterio.open(path, "w", driver="GTiff", width=NX, height=NY, count=1, dtype="float32", crs="EPSG:32630",
                       transform=from_origin(X0, Y0 + NY * CELL, CELL, CELL), nodata=NODATA) as ds:
        ds.write(_heights(), 1)
    return path


@pytest.fixture(scope="module")
def terrain(dem_path):
    with Terrain.open(dem_path) as t:
        yield t


def route(*xy_local: tuple[float, float], agl: float | None = 40.0) -> Mission:
    lon, lat = TO_WGS84.transform([X0 + x for x, _ in xy_local], [Y0 + y for _, y in xy_local])
    frame = AltitudeFrame.TERRAIN if agl is not None else AltitudeFrame.UNSPECIFIED
    wps = tuple(Waypoint(float(la), float(lo), agl, frame, None, f"test point {i}") for i, (la, lo) in enumerate(zip(lat, lon)))
    return Mission(path="generated", waypoints=wps)


SLOW = PreflightLimits(target_agl_m=40.0, speed_mps=8.0)  # below the lean-limited top speed


def test_gentle_route_is_safe_without_warnings(terrain):
    v = check_mission(terrain, route((500, 2600), (3500, 2600)), SLOW)
    assert v.ok and v.errors == () and v.warnings == ()
    assert {"coverage", "climb-rate", "clearance-bound", "ceiling-bound"} <= set(v.codes(Severity.INFO))
    # 2 % ground at 8 m/s demands 0.16 m/s
    climb = next(f for f in v.reasons if f.code == "climb-rate")
    assert dict(climb.figures)["max_demanded_mps"] == pytest.approx(0.16, abs=0.01)


def test_route_leaving_the_dem_is_refused_at_the_edge(terrain):
    v = check_mission(terrain, route((3500, 2600), (4100, 2600)), SLOW)
    assert not v.ok and v.errors[0].code == "outside-dem"
    # coverage ends half a cell inside the 4000 m edge (bilinear on cell centres): the first failing
    # point is the margin's leading corner or the route at most one sample step past it
    first = v.errors[0]
    assert 3995.0 - 13.0 - 5.0 <= 3500.0 + first.distance_m <= 3995.0 + 5.0
    assert "outside the DEM" in first.message and f"{first.lat_deg:.6f}" in first.message
    assert "terrain-checks-skipped" in v.codes()


def test_route_only_grazing_the_dem_edge_with_its_margin_is_refused(terrain):
    # route ends 5 m inside the last cell centre; the 13 m look-ahead/GNSS margin reaches outside
    v = check_mission(terrain, route((3500, 2600), (3990, 2600)), SLOW)
    assert not v.ok and v.codes(Severity.ERROR) == ("outside-dem",)
    assert "past the last waypoint" in v.errors[0].message or "from a waypoint" in v.errors[0].message


def test_route_crossing_a_void_is_refused_at_the_void(terrain):
    v = check_mission(terrain, route((500, 2750), (3500, 2750)), SLOW)
    assert not v.ok
    void = next(f for f in v.errors if f.code == "dem-void")
    # void cell centres at x 1985-2015: bilinear heights need them from x 1975 on; the first
    # failing sample is within one 5 m step of that
    assert 1975.0 <= 500.0 + void.distance_m <= 1975.0 + 5.0
    assert "void" in void.message


def test_agl_above_ceiling_is_refused(terrain):
    v = check_mission(terrain, route((500, 2600), (3500, 2600)), PreflightLimits(target_agl_m=130.0, speed_mps=8.0))
    assert not v.ok and v.codes(Severity.ERROR) == ("agl-above-ceiling",)
    assert "130" in v.errors[0].message and "120" in v.errors[0].message
    assert "mission-agl-differs" in v.codes(Severity.WARNING)


def test_cliff_that_cannot_be_stopped_for_is_refused(terrain):
    v = check_mission(terrain, route((500, 2000), (3500, 2000)), SLOW)
    assert not v.ok and "terrain-too-steep" in v.codes(Severity.ERROR)
    f = next(f for f in v.errors if f.code == "terrain-too-steep")
    # the cliff face is at x 1995-2005 (between cell centres)
    assert 1995.0 - 40.0 <= 500.0 + f.distance_m <= 2005.0
    assert dict(f.figures)["min_clearance_bound_m"] < 5.0
    assert "stop-rule-climb" in v.codes(Severity.WARNING)


def test_same_cliff_is_flyable_high_and_slow(terrain):
    # 100 m AGL at 2 m/s: stopping takes about 1.5 m, far less than the 100 m of clearance; stopped
    # at the foot the vehicle is ~180 m above the ground below but ~104 m from the cliff edge,
    # within the 120 m-from-the-nearest-surface rule
    v = check_mission(terrain, route((500, 2000), (3500, 2000)), PreflightLimits(target_agl_m=100.0, speed_mps=2.0))
    assert v.ok, v.lines()
    ceiling = dict(next(f for f in v.reasons if f.code == "ceiling-bound").figures)
    assert ceiling["max_agl_below_bound_m"] > 150.0 and ceiling["max_surface_distance_m"] < 120.0


def test_drop_deeper_than_the_agl_within_the_look_ahead_is_refused(terrain):
    # 150 m down at x 2000: 8 m before the edge the reference (floor + 40 m) is 110 m below the plateau
    v = check_mission(terrain, route((500, 1000), (3500, 1000)), SLOW)
    assert not v.ok and v.codes(Severity.ERROR) == ("reference-below-ground",)
    f = v.errors[0]
    assert dict(f.figures)["settled_clearance_m"] < -80.0  # the 10 m bilinear face spreads the 150 m step
    assert 1995.0 - 8.0 <= 500.0 + f.distance_m <= 2005.0
    assert "look-ahead" in f.message


def test_long_look_ahead_before_a_cliff_exceeds_the_ceiling(terrain):
    # 100 m AGL with an 80 m look-ahead: stopped at the foot of the 80 m cliff the vehicle holds
    # cliff top + 100 m, about 180 m above the ground below and ~125 m from the cliff edge
    limits = PreflightLimits(target_agl_m=100.0, speed_mps=2.0, look_ahead_m=80.0)
    v = check_mission(terrain, route((500, 2000), (3500, 2000)), limits)
    assert not v.ok and v.codes(Severity.ERROR) == ("ceiling-exceeded",)
    f = v.errors[0]
    assert 120.0 < dict(f.figures)["max_surface_distance_m"] < 140.0
    assert 1995.0 - 80.0 <= 500.0 + f.distance_m <= 2005.0


def test_steep_ramp_is_a_warning_with_its_share_of_the_route(terrain):
    v = check_mission(terrain, route((500, 250), (3500, 250)), SLOW)
    assert v.ok, v.lines()
    w = next(f for f in v.warnings if f.code == "stop-rule-climb")
    figures = dict(w.figures)
    # 100 % slope at 8 m/s demands 8 m/s > 0.9 x 5: the 60 m ramp (+ the slope window) is affected
    assert figures["max_demanded_mps"] == pytest.approx(8.0, rel=0.05)
    assert 50.0 <= figures["share_m"] <= 80.0
    length = dict(next(f for f in v.reasons if f.code == "profile").figures)["length_m"]
    assert figures["share_pct"] == pytest.approx(100 * figures["share_m"] / length, rel=1e-9)


def test_speed_above_top_speed_is_capped_with_a_warning(terrain):
    v = check_mission(terrain, route((500, 2600), (3500, 2600)), PreflightLimits(target_agl_m=40.0, speed_mps=15.0))
    assert v.ok
    w = next(f for f in v.warnings if f.code == "speed-capped")
    assert dict(w.figures)["top_speed_mps"] < 15.0


def test_limits_from_controller_params():
    limits = PreflightLimits.from_controller(ControllerParams(target_agl_m=30.0, look_ahead_m=4.0, max_v_ver_mps=3.0))
    assert (limits.target_agl_m, limits.look_ahead_m, limits.max_climb_mps, limits.max_descent_mps) == (30.0, 4.0, 3.0, 3.0)
    with pytest.raises(ConfigurationError, match="one controller"):
        PreflightLimits.from_controller(ControllerParams(kp=np.array([1.0, 2.0])))
    with pytest.raises(ConfigurationError, match="stop rule"):
        PreflightLimits(stop_fraction=1.0)


def _kml(path: Path, xy: list[tuple[float, float]]) -> Path:
    lon, lat = TO_WGS84.transform([X0 + x for x, _ in xy], [Y0 + y for _, y in xy])
    coords = " ".join(f"{lo:.7f},{la:.7f},40" for lo, la in zip(lon, lat))
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark><name>r</name><LineString>
<altitudeMode>relativeToGround</altitudeMode><coordinates>{coords}</coordinates></LineString></Placemark></Document></kml>
""")
    return path


def test_cli_exit_codes(dem_path, tmp_path, capsys):
    ok = _kml(tmp_path / "ok.kml", [(500, 2600), (3500, 2600)])
    out_of_dem = _kml(tmp_path / "out.kml", [(3500, 2600), (4100, 2600)])
    assert main(["check", "--dem", str(dem_path), "--mission", str(ok), "--agl", "40", "--speed", "8"]) == 0
    assert "VERDICT: safe to fly" in capsys.readouterr().out
    assert main(["check", "--dem", str(dem_path), "--mission", str(out_of_dem), "--agl", "40"]) == 1
    out = capsys.readouterr().out
    assert "ERROR   outside-dem" in out and "REFUSED" in out
    assert main(["check", "--dem", str(dem_path), "--mission", str(ok), "--agl", "130", "--speed", "8"]) == 1
    assert "ERROR   agl-above-ceiling" in capsys.readouterr().out
    assert main(["check", "--dem", str(dem_path), "--mission", str(ok), "--agl", "-5"]) == 2
    assert main(["check", "--dem", str(tmp_path / "missing.tif"), "--mission", str(ok)]) == 2


SHARED = [("N39W001.hgt", "calicanto_rural"), ("N37W004.hgt", "mulhacen_mountain"),
          ("srtm_bigtujunga30m_utm11.tif", "bigtujunga_steep")]


@pytest.mark.shared_data
@pytest.mark.parametrize("dem,mission", SHARED)
def test_shared_missions_are_flyable_at_40m(dem, mission):
    with Terrain.open(shared_file("dem", dem)) as t:
        v = check_mission(t, load_mission(shared_file("missions", f"{mission}.kml")), PreflightLimits(target_agl_m=40.0))
    assert v.ok, v.lines()
    # the paper's 15 m/s is above this airframe's lean-limited top speed (about 10-11 m/s)
    assert "speed-capped" in v.codes(Severity.WARNING)
    stops = {"stop-rule-climb", "stop-rule-descent"} & set(v.codes(Severity.WARNING))
    if mission == "calicanto_rural":
        assert not stops  # gentle ridge: at most 35 % slopes, 3.6 m/s at 10 m/s
    else:
        assert stops == {"stop-rule-climb", "stop-rule-descent"}  # mountain and canyon slopes above 45 %


@pytest.mark.shared_data
def test_preflight_bounds_bracket_a_simulated_calicanto_flight():
    """The check's worst-case clearance and highest AGL bound hold for the simulated flight."""
    from terrafollow.sim.simulator import simulate

    mission = load_mission(shared_file("missions", "calicanto_rural.kml"))
    with Terrain.open(shared_file("dem", "N39W001.hgt")) as t:
        v = check_mission(t, mission, PreflightLimits(target_agl_m=40.0))
        log = simulate(t, mission, ControllerParams(target_agl_m=40.0)).log
    clearance = dict(next(f for f in v.reasons if f.code == "clearance-bound").figures)
    ceiling = dict(next(f for f in v.reasons if f.code == "ceiling-bound").figures)
    assert np.min(log.agl_m) >= clearance["min_clearance_bound_m"]
    # the high-side bound is kept with the 5 m tracking margin (paper: 99.7 % of errors below 5 m)
    assert np.max(log.agl_m) <= ceiling["max_agl_below_bound_m"] + 5.0


@pytest.mark.shared_data
def test_real_srtm_void_near_granada_is_refused():
    """N37W004 has void cells at 37.30417 N, 3.5492-3.5475 W: a route across them is refused there."""
    wps = tuple(Waypoint(37.30417, lon, 40.0, AltitudeFrame.TERRAIN, None, f"wp{i}")
                for i, lon in enumerate((-3.56, -3.54)))
    with Terrain.open(shared_file("dem", "N37W004.hgt")) as t:
        v = check_mission(t, Mission(path="granada", waypoints=wps), PreflightLimits(target_agl_m=40.0))
    void = next(f for f in v.errors if f.code == "dem-void")
    # bilinear needs the void cell from one 3" cell (~74 m of longitude here) west of its centre
    assert -3.5492 - 0.00084 - 1e-4 <= void.lon_deg <= -3.5492


def _fly_then_stop(command, alt_m, run_s=25.0, stop_s=10.0):
    """The vehicle model commanded ``command`` (3,) for ``run_s`` then zero: (speed at the stop, m/s; distance
    flown after it, m)."""
    from terrafollow.vehicle import Multicopter

    veh = Multicopter(VehicleParams(), [[0.0, 0.0, alt_m]])
    while veh.time_s < run_s - 1e-9:
        veh.set_velocity_command(np.array([command], float))
        veh.advance(0.2)
    v0, y0 = float(np.hypot(*veh.velocity_mps[0, :2])), float(veh.position_m[0, 1])
    while veh.time_s < run_s + stop_s - 1e-9:
        veh.set_velocity_command(np.zeros((1, 3)))
        veh.advance(0.2)
    return v0, float(veh.position_m[0, 1]) - y0


@pytest.mark.parametrize("alt_m", [150.0, 3000.0])
def test_stopping_distance_matches_the_vehicle_model(alt_m):
    """The stopping bound's braking (control period + latency + attitude and velocity-loop lags, then
    WPNAV_ACCEL jerk-limited) against the model braking from its top speed: within 5 %."""
    from terrafollow.safety.preflight import _reaction

    v0, flown = _fly_then_stop([0.0, 15.0, 0.0], alt_m)
    stop = float(_reaction(v0, 5.0, PreflightLimits(), VehicleParams()).x_m[-1])
    assert stop == pytest.approx(flown, rel=0.05)


@pytest.mark.parametrize("alt_m", [150.0, 3000.0])
def test_climbing_top_speed_is_the_vehicle_models(alt_m):
    """Climbing at the stop threshold (4.5 m/s) the vehicle flies faster than level (the climb's thrust
    pushes harder at the lean limit); the check's climb side uses that speed."""
    from terrafollow.vehicle.aero import climbing_top_speed_mps
    from terrafollow.vehicle import Multicopter

    veh = Multicopter(VehicleParams(), [[0.0, 0.0, alt_m]])
    while veh.time_s < 30.0 - 1e-9:
        veh.set_velocity_command(np.array([[0.0, 15.0, 4.5]]))
        veh.advance(0.2)
    flown = float(veh.velocity_mps[0, 1])
    # the model climbed 130 m meanwhile into thinner air: its speed is the one 65 m up, on average
    predicted = climbing_top_speed_mps(VehicleParams(), alt_m + 65.0, 4.5)
    assert predicted == pytest.approx(flown, rel=0.02)
    assert predicted > 1.15 * float(max_level_speed_mps(VehicleParams(), alt_m))
