"""ArduCopter SITL over the Oak Ridge forest with a bare-earth map: the DSM as SITL's world (terrain files at
TERRAIN_SPACING 5, ``terrafollow.sitl.sitl_world``), the DTM as ``fly``'s map, SITL's rangefinder (RNGFND1_TYPE 100)
and ``--surface canopy``; the truth DataFlash SIM against the world SITL flies over (docs/maps.md, "On SITL over
the forest"; scripts/sitl_forest.py flies the whole table).

Without the rangefinder the vehicle would hold 40 m over the DTM: above the canopy 40 m less the canopy's height,
computed here from the data along the route (a few metres at the tallest). With it the canopy is measured and held.
"""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Transformer

from conftest import shared_file
from terrafollow.sitl import find_sitl

pytestmark = [pytest.mark.sitl, pytest.mark.shared_data,
              pytest.mark.skipif(find_sitl() is None, reason="needs ArduCopter SITL in ../shared/sitl (absent here)")]

SPACING_M = 5
AGL_M = 40.0
ROUTE_UTM = ((739500.0, 3981500.0), (739900.0, 3981800.0))   # the first 500 m of scripts/sitl_forest.py's route
RANGEFINDER = {"RNGFND1_TYPE": 100, "RNGFND1_ORIENT": 25, "RNGFND1_MAX": 120.0, "RNGFND1_MIN": 0.2}


def test_sitl_dtm_map_over_the_dsm_world_with_the_rangefinder_holds_the_canopy(tmp_path):
    from terrafollow.analysis.feasibility import feasible_tracking
    from terrafollow.analysis.metrics import flight_metrics
    from terrafollow.mission import load_mission
    from terrafollow.replay.closedloop import mission_leg, read_flight_log
    from terrafollow.replay.truth import fly_truth
    from terrafollow.sitl import fly_on_sitl, home_at_route_start, sitl_world
    from terrafollow.terrain import Terrain

    dtm, dsm = shared_file("dem", "ornl_dtm_1m.tif"), shared_file("dem", "ornl_dsm_1m.tif")
    to_wgs84 = Transformer.from_crs("EPSG:32616", "EPSG:4326", always_xy=True)
    mission = tmp_path / "route.csv"
    points = [to_wgs84.transform(x, y) for x, y in ROUTE_UTM]
    mission.write_text("lat,lon\n" + "".join(f"{lat:.8f},{lon:.8f}\n" for lon, lat in points))
    terrain_dir, world = sitl_world(dsm, SPACING_M, mission, tmp_path, vertical_datum="orthometric")
    with Terrain.open([str(world)], vertical_datum="orthometric") as w, Terrain.open([str(dtm)]) as m:
        home = home_at_route_start(w, load_mission(mission))
        t = np.linspace(0.0, 1.0, 500)
        lat = points[0][1] + t * (points[1][1] - points[0][1])
        lon = points[0][0] + t * (points[1][0] - points[0][0])
        canopy_m = w.heights_m(lat, lon) - m.heights_m(lat, lon)
        map_only_min_m = float(np.min(AGL_M - canopy_m))            # 40 m over the DTM, above the world
        map_only_p99_m = float(np.percentile(canopy_m, 99))         # its error: the canopy's height
        surface_m = w.heights_m(lat, lon)
    flight = fly_on_sitl([dtm], mission, tmp_path / "fly",
                         ["--agl", f"{AGL_M:g}", "--controller", "preview", "--vertical-datum", "orthometric",
                          "--altitude-source", "amsl", "--surface", "canopy", "--rangefinder", "--rangefinder-beam",
                          "nadir", "--no-report", "--force"],
                         speedup=10.0, home=home, terrain_dir=terrain_dir, timeout_s=240,
                         params={"TERRAIN_SPACING": SPACING_M, "TERRAIN_ENABLE": 1, **RANGEFINDER})
    assert flight.exit_code == 0, flight.output[-3000:]
    assert "rangefinder: ok" in flight.output
    with Terrain.open([str(world)], vertical_datum="orthometric") as w:
        truth = fly_truth(flight.log, flight.dataflash, flight.tlog, w).rows(mission_leg(flight.log))
    true = flight_metrics(truth.log(read_flight_log(flight.log)), AGL_M)
    assert map_only_min_m < 15.0           # the map alone: 40 m over bare earth is this little over the crowns
    # the mean of the canopy is measured and held: within the 5 m RMS texture's share, 3 m (measured +1.8 m)
    assert abs(true.agl_error_mean_m) < 3.0
    # the tallest crowns: seen only when under the vehicle; at 1 m/s^2 of vertical acceleration the floor above the
    # crowns' envelope is reached 4-5 s later (measured 28.6 m on the 1 km route, above 25 m here)
    assert true.min_agl_m > map_only_min_m + 10.0 and true.min_agl_m > 25.0
    # the relief of the canopy: no flyable height beats the feasibility bound at the speed flown, and the fused
    # flight is well inside the map-only error (the canopy's own height)
    speed_mps = true.horizontal_distance_m / true.flight_time_s
    s_m = np.linspace(0.0, true.horizontal_distance_m, surface_m.size)
    bound = feasible_tracking(s_m, surface_m, speed_mps=speed_mps, target_agl_m=AGL_M, floor_agl_m=34.0,
                              climb_mps=4.5, accel_mps2=1.0, jerk_mps3=5.0, speed_up_mps=2.5, speed_dn_mps=1.5)
    assert bound.p99_abs_error_m - 1.0 < true.agl_error_abs_p99_m < 0.7 * map_only_p99_m
    assert flight.wall_s < 90.0
    # on this 53 deg course ArduPilot's spherical metres (geodesy.ardupilot_metre_scale) turn a setpoint of true
    # metres 0.12 deg off it, which the steering gain holds 0.11 m to the side: fly sends ArduPilot's metres
    assert abs(float(np.median(read_flight_log(flight.log).cross_track_m))) < 0.03
