"""Whole simulated flights: the controller, the vehicle model and the terrain composed."""

from __future__ import annotations


import numpy as np
import pytest
from conftest import shared_file

from terrafollow.analysis.experiments import adjustment_experiment, look_ahead_experiment
from terrafollow.analysis.metrics import flight_metrics, ground_contacts
from terrafollow.control import ControllerParams
from terrafollow.mission import load_mission
from terrafollow.scenario import builtin_mission
from terrafollow.sim.simulator import SimulationError, simulate, simulate_batch
from terrafollow.terrain import Terrain, builtin_terrain
from terrafollow.vehicle import VehicleParams, max_level_speed_mps

QUIET = VehicleParams(gnss_noise_m=0.0, baro_noise_m=0.0)


@pytest.fixture(scope="module")
def jacksboro():
    with builtin_terrain() as terrain:
        yield terrain


@pytest.fixture(scope="module")
def builtin_flight(jacksboro):
    return simulate(jacksboro, builtin_mission(), ControllerParams(target_agl_m=40.0))


def test_builtin_flight_completes_and_holds_agl(builtin_flight):
    log = builtin_flight.log
    m = flight_metrics(log, 40.0)
    assert builtin_flight.completed
    # ends at the last waypoint (within the acceptance radius plus the stop rule's drift)
    mission = builtin_mission()
    assert np.hypot(*builtin_flight.frame.to_local(mission.lat_deg[-1], mission.lon_deg[-1])
                    - np.array([log.east_m[-1], log.north_m[-1]])) < 5.0
    # a 90 m DEM climbing 400 m over 4.9 km: the paper's rural error is +-5 m (3 sigma); allow a
    # std under 5 m and never below half the wanted height
    assert abs(m.agl_error_mean_m) < 3.0
    assert m.agl_error_std_m < 5.0
    assert m.min_agl_m > 20.0
    assert m.time_above_ceiling_s == 0.0
    # horizontal distance is the route length (+- the start/stop manoeuvres)
    assert m.horizontal_distance_m == pytest.approx(mission.length_m, rel=0.02)
    # 15 m/s is commanded but the 30 deg lean limit caps level flight near 10.4 m/s at 600-1000 m
    # AMSL; climbing raises thrust and so the lean-limited speed (SITL: 13.9 vs 11.6 m/s, x1.2)
    speed = np.hypot(log.v_east_mps, log.v_north_mps)
    cruise = (log.horizontal_stop < 0.5) & (log.t_s > 20)
    top = float(max_level_speed_mps(VehicleParams(), np.median(log.alt_m)))
    assert 0.9 * top <= np.median(speed[cruise]) <= 1.2 * top
    assert speed.max() <= 1.25 * top
    assert np.abs(log.v_cmd_up_mps).max() <= 5.0 + 1e-9


def test_summary_agrees_with_log_metrics(jacksboro, builtin_flight):
    s = builtin_flight.summary
    m = flight_metrics(builtin_flight.log, 40.0)
    assert s.agl_error_mean_m[0] == pytest.approx(m.agl_error_mean_m, abs=0.05)
    assert s.agl_error_std_m[0] == pytest.approx(m.agl_error_std_m, rel=0.02)
    assert s.error_std_m[0] == pytest.approx(m.controller_error_std_m, rel=0.02)
    assert s.horizontal_distance_m[0] == pytest.approx(m.horizontal_distance_m, rel=0.01)
    assert s.vertical_distance_m[0] == pytest.approx(m.vertical_distance_m, rel=0.03)
    assert s.flight_time_s[0] == pytest.approx(m.flight_time_s, abs=0.21)
    assert s.energy_j[0] == pytest.approx(m.energy_j, rel=0.01)


def test_without_adjustment_holds_takeoff_altitude_and_hits_the_ridge(jacksboro):
    mission = builtin_mission()
    flight = simulate(jacksboro, mission, ControllerParams(target_agl_m=40.0), QUIET, adjust=False)
    alt = flight.log.alt_m
    start = jacksboro.height_m(mission.lat_deg[0], mission.lon_deg[0]) + 40.0
    assert np.abs(alt - start).max() < 0.5
    contacts = ground_contacts(flight.log)
    assert contacts, "the route climbs 400 m: a plain autopilot must go through the ridge"
    assert contacts[0].depth_m > 100.0


def test_batch_of_identical_vehicles_equals_single_flight(jacksboro):
    mission = builtin_mission()
    params = ControllerParams(target_agl_m=40.0)
    single = simulate(jacksboro, mission, params, QUIET)
    batch = simulate_batch(jacksboro, mission, params, QUIET, n=3)
    for i in range(3):
        log = batch.log(i)
        assert len(log) == len(single.log)
        np.testing.assert_allclose(log.alt_m, single.log.alt_m, atol=1e-9)
        np.testing.assert_allclose(log.east_m, single.log.east_m, atol=1e-9)


def test_batch_gains_are_per_vehicle(jacksboro):
    mission = builtin_mission()
    params = ControllerParams(target_agl_m=40.0, kp=np.array([0.3, 1.5]), kd=np.array([0.0, 1.9]))
    s = simulate_batch(jacksboro, mission, params, QUIET, n=2, record=False).summary
    # a sluggish Kp 0.3 lags the terrain far more than the paper's gains
    assert s.agl_error_std_m[0] > 1.5 * s.agl_error_std_m[1]
    assert s.completed.all()


def test_horizontal_stop_slows_but_does_not_stop_a_fast_vehicle(jacksboro):
    """The paper's stop rule, held for a few periods, barely slows a vehicle at 10 m/s (braking ~2.9 m/s2)."""
    flight = simulate(jacksboro, builtin_mission(), ControllerParams(target_agl_m=40.0, look_ahead_m=0.0), QUIET)
    log = flight.log
    stop = log.horizontal_stop > 0.5
    assert stop.any(), "the ridge climb must trigger the 90 % rule"
    speed = np.hypot(log.v_east_mps, log.v_north_mps)
    onsets = np.flatnonzero(np.diff(stop.astype(int)) == 1) + 1
    drops = [speed[i] - speed[min(i + 2, len(speed) - 1)] for i in onsets if speed[i] > 5.0]
    assert drops and max(drops) < 0.4 * 2 * 2.9 + 0.5


def test_leaving_the_dem_is_an_error_naming_the_point(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    path = tmp_path / "small.tif"
    z = np.full((50, 50), 200.0, dtype="float32")
    with rasterio.open(path, "w", driver="GTiff", height=50, width=50, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(10.0, 45.01, 0.0002, 0.0002)) as ds:
        ds.write(z, 1)
    route = tmp_path / "out.csv"
    route.write_text("lat,lon\n45.005,10.003\n45.005,10.05\n")
    with Terrain.open(path) as terrain, pytest.raises(SimulationError, match=r"lat 45\.00"):
        simulate(terrain, load_mission(route), ControllerParams(target_agl_m=30.0), QUIET)


@pytest.mark.shared_data
@pytest.mark.parametrize("dem, kml, length_m", [
    ("N39W001.hgt", "calicanto_rural.kml", 3238.0),
    ("N37W004.hgt", "mulhacen_mountain.kml", 6193.0),
])
def test_paper_scenarios_fly_safely(dem, kml, length_m):
    with Terrain.open(shared_file("dem", dem)) as terrain:
        mission = load_mission(shared_file("missions", kml))
        flight = simulate(terrain, mission, ControllerParams(target_agl_m=40.0))
    m = flight_metrics(flight.log, 40.0)
    assert flight.completed
    assert m.horizontal_distance_m == pytest.approx(length_m, rel=0.02)
    assert m.min_agl_m > 10.0
    assert m.time_above_ceiling_s == 0.0


@pytest.mark.shared_data
def test_mulhacen_tables_have_the_papers_shape():
    with Terrain.open(shared_file("dem", "N37W004.hgt")) as terrain:
        mission = load_mission(shared_file("missions", "mulhacen_mountain.kml"))
        rows = look_ahead_experiment(terrain, mission, [0, 4, 8], ControllerParams(target_agl_m=40.0))
        adj = adjustment_experiment(terrain, mission, ControllerParams(target_agl_m=40.0))
    assert [r.look_ahead_m for r in rows] == [0, 4, 8]
    assert all(r.completed for r in rows)
    by = {r.quantity: r for r in adj.rows}
    # without adjustment the vertical distance is ~0; with it the vehicle climbs and descends
    # well over a kilometre (paper: 2100 m on its 2 m DEM), costing time and energy
    assert by["Vertical distance"].without < 20.0
    assert by["Vertical distance"].with_ > 1000.0
    # a percentage of the centimetres the altitude-holding flight climbs and sinks means nothing
    assert np.isnan(by["Vertical distance"].difference_pct)
    assert by["Flight time"].difference_pct > 5.0
    assert by["Energy consumed"].difference_pct > 5.0
