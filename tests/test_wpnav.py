"""AUTO-mode waypoint navigation (AC_WPNav model) and `simulate --auto` on a planned mission."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from terrafollow.cli.main import main
from terrafollow.sim.log import FlightLog
from terrafollow.vehicle import Multicopter, VehicleParams
from terrafollow.vehicle.wpnav import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    NavItem,
    WaypointNavigator,
    WPNavParams,
    kinematic_limit,
    response_lead_s,
)
from tests.conftest import shared_file


def test_kinematic_limit_caps_the_vertical_component():
    # level: the horizontal limit; vertical: the climb or descent limit
    assert kinematic_limit(np.array([1.0, 0, 0]), 10, 2.5, 1.5) == pytest.approx(10)
    assert kinematic_limit(np.array([0, 0, 1.0]), 10, 2.5, 1.5) == pytest.approx(2.5)
    assert kinematic_limit(np.array([0, 0, -1.0]), 10, 2.5, 1.5) == pytest.approx(1.5)
    # a 50 % climb at 10 m/s would need 5 m/s up: the track speed drops so that up = 2.5 m/s
    u = np.array([2.0, 0.0, 1.0]) / math.sqrt(5.0)
    v = kinematic_limit(u, 10, 2.5, 1.5)
    assert v * u[2] == pytest.approx(2.5) and v * u[0] == pytest.approx(5.0)


def _fly(items, start, p=WPNavParams(), vehicle=VehicleParams(gnss_noise_m=0, baro_noise_m=0), t_max=400.0):
    veh = Multicopter(vehicle, np.array([start], float))
    nav = WaypointNavigator(items, p, np.array(start, float), np.array([0.0, 0.0, 0.0]), lead_s=response_lead_s(vehicle))
    out, reached = [], []
    while veh.time_s < t_max:
        pos = veh.position_m[0]
        target = nav.update(veh.time_s, pos)
        reached += [(s, veh.time_s) for s in target.reached]
        out.append((veh.time_s, *pos, *veh.velocity_mps[0], *target.position_m))
        if target.complete:
            break
        veh.set_velocity_command(target.velocity_command(pos, p)[None, :])
        veh.advance(vehicle.physics_dt_s)
    return np.array(out), reached


def test_straight_leg_cruises_at_wpnav_speed_and_stops_within_the_radius():
    p = WPNavParams(speed_mps=8.0)
    track, reached = _fly([NavItem(1, NAV_WAYPOINT, (400.0, 0.0, 50.0))], (0.0, 0.0, 50.0), p)
    speed = np.hypot(track[:, 4], track[:, 5])
    # the velocity integrator (PSC_VELXY_I) learns the drag over the first ~100 m
    cruise = (track[:, 1] > 100) & (track[:, 1] < 350)
    np.testing.assert_allclose(speed[cruise], 8.0, atol=0.1)
    assert speed.max() < 8.0 * 1.15  # the velocity-driven model overshoots the end of the S-curve ramp a little
    assert reached and reached[0][0] == 1
    assert np.hypot(track[-1, 1] - 400.0, track[-1, 2]) <= p.radius_m
    # time: 400 m at 8 m/s plus the S-curve ramps (v/a + a/j each way, half of it lost) and the tracking lag
    ramp = 8.0 / 2.5 + 2.5 / 5.0
    assert 400 / 8.0 + ramp * 0.9 < reached[0][1] < 400 / 8.0 + ramp + 6.0


def test_fast_waypoint_is_passed_at_speed_and_the_steep_leg_is_slowed():
    items = [NavItem(1, NAV_WAYPOINT, (200.0, 0.0, 50.0)), NavItem(2, NAV_WAYPOINT, (400.0, 0.0, 50.0)),
             NavItem(3, NAV_WAYPOINT, (500.0, 0.0, 100.0))]
    track, reached = _fly(items, (0.0, 0.0, 50.0))
    assert [s for s, _ in reached] == [1, 2, 3]
    near_wp1 = np.abs(track[:, 1] - 200.0) < 5.0
    assert np.min(np.hypot(track[near_wp1, 4], track[near_wp1, 5])) > 9.0  # no stop at a straight-through waypoint
    steep = (track[:, 1] > 430.0) & (track[:, 1] < 490.0)
    assert np.max(track[steep, 6]) <= 2.5 * 1.1  # WPNAV_SPEED_UP
    # 50 % grade: 2.5 m/s up allows 5 m/s horizontally, not WPNAV_SPEED's 10; the velocity-driven model
    # swings +-0.7 m/s for ~2 s after the slow-down (the integrator unlearning the 10 m/s drag), then holds it
    settled = steep & (track[:, 1] > 455.0)
    assert np.max(np.hypot(track[settled, 4], track[settled, 5])) == pytest.approx(5.0, abs=0.25)
    assert np.max(np.hypot(track[steep, 4], track[steep, 5])) < 5.0 * 1.15


def test_takeoff_speed_change_and_land():
    items = [NavItem(1, NAV_TAKEOFF, None, 30.0), NavItem(2, DO_CHANGE_SPEED, speed_mps=4.0),
             NavItem(3, NAV_WAYPOINT, (200.0, 0.0, 30.0)), NavItem(4, NAV_LAND, None, 0.0)]
    track, reached = _fly(items, (0.0, 0.0, 0.0), t_max=600.0)
    assert [s for s, _ in reached] == [1, 3, 4]
    climb = track[:, 3] < 25.0
    assert np.max(track[climb & (track[:, 0] < 20), 6]) == pytest.approx(2.5, abs=0.2)
    cruise = (track[:, 1] > 50) & (track[:, 1] < 150)
    assert np.max(np.hypot(track[cruise, 4], track[cruise, 5])) == pytest.approx(4.0, abs=0.2)
    assert track[-1, 3] < 0.1 and abs(track[-1, 1] - 200.0) < 2.0
    # LAND_SPEED near the ground, WPNAV_SPEED_DN above LAND_ALT_LOW
    low = (track[:, 3] < 5.0) & (track[:, 3] > 1.0)
    assert np.min(track[low, 6]) == pytest.approx(-0.5, abs=0.15)


def test_simulate_auto_flies_a_planned_mission(tmp_path, capsys):
    dem = shared_file("dem", "N39W001.hgt")
    mission = shared_file("missions", "calicanto_rural.kml")
    plan = tmp_path / "c.plan"
    assert main(["plan", "--dem", str(dem), "--mission", str(mission), "--agl", "40", "--tolerance", "5",
                 "--out", str(plan)]) == 0
    out = tmp_path / "sim"
    assert main(["simulate", "--dem", str(dem), "--auto", str(plan), "--agl", "40", "--out", str(out),
                 "--no-figures"]) == 0
    log = FlightLog.read_csv(out / "log.csv")
    report = json.loads((out / "metrics.json").read_text())
    assert report["completed"] and report["mode"] == "auto"
    # the planned legs are within 5 m of 40 m AGL; AUTO tracks them within a few metres
    assert np.min(log.agl_m) > 40.0 - 5.0 - 3.0
    assert np.max(np.abs(log.alt_m - log.reference_m)) < 3.0
    assert main(["simulate", "--dem", str(dem), "--auto", str(plan), "--mission", str(mission)]) == 2
