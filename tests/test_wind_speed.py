"""The controllers know the wind: the reachable ground speed along a track (control.wind_speed), the speed
configure_flight commands in it, check --wind's refusal and times, and simulate against check in a wind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrafollow.cli.main import main
from terrafollow.control import ControllerParams
from terrafollow.control.configuration import configure_flight
from terrafollow.control.preview import PreviewParams
from terrafollow.control.wind_speed import (
    MIN_HEADWAY_MPS,
    WIND_SPEED_MARGIN,
    LeanLimit,
    changed,
    leg_speeds,
    triangle_ground_speed_mps,
    wind_components_mps,
)
from terrafollow.vehicle import vehicle_profile
from terrafollow.vehicle.aero import max_level_speed_mps
from terrafollow.vehicle.wind import Wind

VEHICLE = vehicle_profile("arducopter-sitl")
ALT_M = 300.0


def test_wind_triangle_is_geometry():
    # airspeed 10: 6 m/s head-on leaves 4; a 4 m/s tailwind with 8 across: 4 + sqrt(100 - 64) = 10
    assert triangle_ground_speed_mps(10.0, -6.0, 0.0) == pytest.approx(4.0)
    assert triangle_ground_speed_mps(10.0, 4.0, 8.0) == pytest.approx(10.0)
    assert triangle_ground_speed_mps(10.0, 3.0, -4.0) == pytest.approx(3.0 + math.sqrt(84.0))
    # the crosswind takes the airspeed's component across: 8 across and 6 ahead leave nothing
    assert triangle_ground_speed_mps(10.0, -6.0, 8.0) == pytest.approx(0.0, abs=1e-12)
    assert triangle_ground_speed_mps(10.0, 5.0, 10.5) == 0.0   # no airspeed holds the track


def test_wind_components_along_and_across_the_track():
    north_wind = Wind(10.0, 0.0)      # blows south
    tail, cross = wind_components_mps(north_wind, [0.0, 180.0, 90.0, 270.0])
    np.testing.assert_allclose(tail, [-10.0, 10.0, 0.0, 0.0], atol=1e-12)
    # flying east its left is north, where the wind comes from: across > 0 (left to right)
    np.testing.assert_allclose(cross, [0.0, 0.0, 10.0, -10.0], atol=1e-12)
    tail, cross = wind_components_mps(Wind(5.0, 45.0), 0.0)
    assert (float(tail), float(cross)) == pytest.approx((-5.0 / math.sqrt(2), -5.0 / math.sqrt(2)))


def test_reach_is_the_still_air_airspeed_minus_the_headwind_and_the_crab_pays_the_crosswind():
    va = float(max_level_speed_mps(VEHICLE, ALT_M))           # the lean-limited top airspeed (the drag law)
    legs = leg_speeds(VEHICLE, Wind(4.0, 0.0), [0.0, 180.0, 90.0], [ALT_M] * 3, speed_mps=0.9 * va)
    head, tail, side = legs
    assert head.reach_mps == pytest.approx(va - 4.0, abs=1e-3)
    assert tail.reach_mps == pytest.approx(va + 4.0, abs=1e-3)
    # across, the body crabs: per-axis drag at a crab angle is below the isotropic triangle's, never above the airspeed
    assert triangle_ground_speed_mps(va, 0.0, 4.0) - 1e-6 <= side.reach_mps <= va
    assert head.speed_mps == pytest.approx(WIND_SPEED_MARGIN * (va - 4.0))
    assert tail.speed_mps == pytest.approx(0.9 * va)          # the tailwind leg keeps the still-air command
    assert (head.tailwind_mps, tail.tailwind_mps) == pytest.approx((-4.0, 4.0))


def test_a_headwind_at_the_top_airspeed_leaves_no_headway():
    va = float(max_level_speed_mps(VEHICLE, ALT_M))
    (leg,) = leg_speeds(VEHICLE, Wind(va + 1.0, 90.0), [90.0], [ALT_M], speed_mps=10.0)
    assert leg.reach_mps <= MIN_HEADWAY_MPS and not leg.headway


def test_lean_limit_tables_follow_the_exact_balance():
    wind = Wind(7.0, 200.0)
    lean = LeanLimit(VEHICLE, wind)
    rng = np.random.default_rng(1)
    alt, course = rng.uniform(0.0, 3500.0, 40), rng.uniform(0.0, 360.0, 40)
    exact = np.asarray(max_level_speed_mps(VEHICLE, alt, wind, course), float)
    # the 500 m x 5 deg grid's bilinear: within 2 % (the ground speed curves with the course in a 7 m/s wind)
    np.testing.assert_allclose(lean.ground_speed_mps(alt, 0.0, course), exact, rtol=0.02, atol=0.05)
    # still air: the lean-limited top speed, the same at every course
    calm = LeanLimit(VEHICLE, None)
    assert calm.ground_speed_mps(ALT_M, 0.0, 10.0) == pytest.approx(float(max_level_speed_mps(VEHICLE, ALT_M)),
                                                                     rel=2e-3)
    # a descent takes airspeed (less thrust at the same lean) and so ground speed, a climb adds it
    assert lean.ground_speed_mps(ALT_M, -3.0, 20.0) < lean.ground_speed_mps(ALT_M, 0.0, 20.0) \
        < lean.ground_speed_mps(ALT_M, 3.0, 20.0)


def test_replan_thresholds():
    assert not changed(Wind(5.0, 10.0), Wind(5.9, 25.0))       # 0.9 m/s, 15 deg
    assert changed(Wind(5.0, 10.0), Wind(6.1, 10.0))
    assert changed(Wind(5.0, 350.0), Wind(5.0, 15.0))          # 25 deg across north
    assert not changed(Wind(2.0, 0.0), Wind(2.5, 90.0))        # below 3 m/s the direction does not count
    assert changed(None, Wind(1.5, 0.0)) and not changed(None, Wind(0.8, 0.0))


def test_turbulence_slows_the_reach_as_it_slowed_sitl():
    # docs/vehicle-model.md "Against SITL": at the lean in a 5 m/s headwind on the slope route (108-198 m),
    # SIM_WIND_TURB 2 took SITL's mean ground speed from 5.22 to 5.09 m/s (-2.5 %): the gusts' mean drag
    steady = float(max_level_speed_mps(VEHICLE, 150.0, Wind(5.0, 0.0), 0.0))
    gusty = float(max_level_speed_mps(VEHICLE, 150.0, Wind(5.0, 0.0, 2.0), 0.0))
    assert gusty / steady == pytest.approx(5.09 / 5.22, abs=0.005)
    lean = LeanLimit(VEHICLE, Wind(5.0, 0.0, 2.0))
    assert float(lean.ground_speed_mps(150.0, 0.0, 0.0)) == pytest.approx(gusty, rel=0.01)
    assert LeanLimit(VEHICLE, Wind(0.0, 0.0, 2.0)).wind is not None   # turbulence alone slows it too


def test_configure_flight_gives_the_preview_the_wind_and_the_paper_the_slowest_leg():
    wind = Wind(5.0, 0.0)
    va = float(max_level_speed_mps(VEHICLE, ALT_M))
    kw = dict(wind=wind, leg_courses_deg=(0.0, 180.0), leg_alts_amsl_m=(ALT_M, ALT_M))
    paper = configure_flight(ControllerParams(max_v_hor_mps=15.0), VEHICLE, ALT_M, **kw)
    assert paper.params.max_v_hor_mps == pytest.approx(WIND_SPEED_MARGIN * (va - 5.0), rel=1e-3)
    assert [leg.leg for leg in paper.legs] == [0, 1] and paper.wind == wind
    gusty = configure_flight(ControllerParams(max_v_hor_mps=15.0), VEHICLE, ALT_M,
                             **{**kw, "wind": Wind(5.0, 0.0, 1.5)})
    assert gusty.params.max_v_hor_mps < paper.params.max_v_hor_mps   # the gusts' mean drag is planned for
    preview = configure_flight(PreviewParams(max_v_hor_mps=15.0), VEHICLE, ALT_M, **kw)
    assert preview.params.wind == wind
    assert preview.params.max_v_hor_mps == pytest.approx(0.9 * va, rel=1e-3)   # it plans per sample itself
    again = configure_flight(paper.params, VEHICLE, ALT_M, **kw)
    assert again.params == paper.params                        # applying it twice gives the same
    assert configure_flight(ControllerParams(), VEHICLE, ALT_M, wind=Wind(0.0, 0.0)).wind is None


def _north_leg(tmp_path, length_m: float = 900.0):
    """A CSV mission of one leg due north on the built-in DEM."""
    lat0, lon0 = 36.50792, -84.20958
    lat1 = lat0 + length_m / 111_000.0
    path = tmp_path / "north.csv"
    path.write_text(f"lat,lon,agl_m\n{lat0},{lon0},40\n{lat1},{lon0},40\n")
    return path


def test_check_refuses_a_wind_without_headway_naming_the_leg(tmp_path, capsys):
    mission = _north_leg(tmp_path)
    va = float(max_level_speed_mps(VEHICLE, 400.0))
    code = main(["check", "--mission", str(mission), "--dem", "builtin", "--agl", "40", "--vehicle", "arducopter-sitl",
                 "--wind", f"{va + 0.2:.2f},0"])
    out = capsys.readouterr().out
    assert code == 1
    assert "ERROR   wind-no-headway: leg 0 (WP0->WP1" in out and "VERDICT: REFUSED" in out
    # the same wind from behind is flyable
    assert main(["check", "--mission", str(mission), "--dem", "builtin", "--agl", "40", "--vehicle", "arducopter-sitl",
                 "--wind", f"{va + 0.2:.2f},180"]) == 0


def test_check_wind_time_of_the_paper_controller_is_the_leg_at_the_headwind_speed(tmp_path, capsys):
    from terrafollow.control.configuration import leg_geometry
    from terrafollow.geodesy import distance_m
    from terrafollow.mission import load_mission
    from terrafollow.terrain import builtin_terrain

    mission_path = _north_leg(tmp_path)
    assert main(["check", "--mission", str(mission_path), "--dem", "builtin", "--agl", "40", "--vehicle",
                 "arducopter-sitl", "--look-ahead", "8", "--wind", "4,0"]) in (0, 1)
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "wind-flight-time" in x)
    time_s = float(line.split("at least ")[1].split(" s")[0])
    mission = load_mission(mission_path)
    with builtin_terrain() as terrain:
        _, (alt,) = leg_geometry(terrain, mission, 40.0)
    va = float(max_level_speed_mps(VEHICLE, alt))
    length = float(distance_m(mission.lat_deg[0], mission.lon_deg[0], mission.lat_deg[1], mission.lon_deg[1]))
    # due north into 4 m/s from the north: 0.9 (Va - 4) over the ground
    assert time_s == pytest.approx(length / (WIND_SPEED_MARGIN * (va - 4.0)), rel=0.01)


@pytest.mark.parametrize("wind", ["5,0", "5,180"])
def test_simulate_flies_the_time_check_plans_in_the_wind(tmp_path, capsys, wind):
    """The preview's plan made for the wind and the model flying in it: the flight time within 3 %, the issue's
    bound for SITL (the vehicle flies below the lean, at the plan's speed)."""
    import json

    mission = _north_leg(tmp_path, 1500.0)
    common = ["--mission", str(mission), "--dem", "builtin", "--agl", "40", "--vehicle", "arducopter-sitl",
              "--controller", "preview", "--wind", wind]
    assert main(["check", *common]) == 0
    out = capsys.readouterr().out
    planned = float(out.split("planned flight time ")[1].split(" s")[0])
    assert main(["simulate", *common, "--steering", "leg", "--no-figures", "--no-report",
                 "--out", str(tmp_path / "sim")]) == 0
    flown = json.loads((tmp_path / "sim" / "metrics.json").read_text())["metrics"]["flight_time_s"]
    assert flown == pytest.approx(planned, rel=0.03), (flown, planned)
