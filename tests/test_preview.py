"""The preview controller: its plan, its safe degradation, batching, and the figures issue 9 asks on real data.

Figures on real data compare it with the paper's controller (paper's gains, the CLI defaults: 8 m
look-ahead, 15 m/s) on every tuning route of ``tune auto --data`` (training and held out: the shared
missions, generated routes over their DEMs and Jacksboro), simulated with the vehicle profile that
reproduces the SITL recordings (``arducopter-sitl``, issue 8); targets from issue 9: AGL error std <= 0.5x the paper's,
p99 |error| <= 5 m, minimum AGL >= 75 % of the wanted height, flight time no longer than the paper's.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHARED_DATA, shared_file
from terrafollow.analysis.metrics import flight_metrics
from terrafollow.cli.main import main
from terrafollow.control import Controller, ControllerParams, Observation, Route, controller_params
from terrafollow.control.preview import PreviewParams
from terrafollow.errors import ConfigurationError
from terrafollow.sim.simulator import simulate
from terrafollow.vehicle import Multicopter, VehicleParams

AGL_M = 40.0


def ramp_ground(slope: float, start_m: float, end_m: float, void_from_m: float = np.inf):
    """Ground function: flat 100 m, rising ``slope`` between ``start_m`` and ``end_m`` east; no data from ``void_from_m``."""
    def ground(east_m, north_m):
        e = np.asarray(east_m, float)
        h = 100.0 + slope * np.clip(e - start_m, 0.0, end_m - start_m)
        valid = e < void_from_m
        return np.where(valid, h, np.nan), valid
    return ground


def test_both_controllers_are_built_the_same_way():
    route = Route(np.array([[0.0, 0.0], [500.0, 0.0]]))
    ground = ramp_ground(0.0, 0.0, 1.0)
    for name in ("paper", "preview"):
        params = controller_params(name, target_agl_m=AGL_M)
        ctrl = params.build(route, ground, 2)
        assert isinstance(ctrl, Controller) and params.name == name
        cmd = ctrl.step(Observation(np.zeros(2), np.zeros(2), np.full(2, 140.0)))
        assert cmd.v_up_mps.shape == (2,)
        assert params.hold_altitude().build(route, ground, 1).step(
            Observation(np.zeros(1), np.zeros(1), np.full(1, 140.0))).v_up_mps[0] == 0.0
    with pytest.raises(ConfigurationError, match="unknown controller"):
        controller_params("pid")


def test_plan_keeps_the_climb_within_its_limit_by_slowing_on_a_steep_ramp():
    """60 % ramp: at the lean-limited ~10 m/s it would need 6 m/s of climb; the plan slows to
    climb_fraction * max_v_ver / slope = 4.5 / 0.6 = 7.5 m/s on it and never plans below its floor."""
    params = PreviewParams(target_agl_m=AGL_M)
    route = Route(np.array([[0.0, 0.0], [1500.0, 0.0]]))
    plan = params.build(route, ramp_ground(0.6, 400.0, 900.0), 1).plan()
    v_climb = float(params.climb_fraction) * float(params.max_v_ver_mps)
    assert np.max(plan.climb_mps) <= v_climb * 1.001
    mid = (plan.distance_m > 500) & (plan.distance_m < 800)
    np.testing.assert_allclose(plan.speed_mps[mid], v_climb / 0.6, rtol=0.03)
    assert np.min(plan.height_m - plan.ground_m) >= float(params.floor_fraction) * AGL_M - 1e-6
    assert np.min(plan.clearance_m) >= -1e-6
    flat = plan.distance_m < 300
    assert np.max(plan.speed_mps[flat]) > 9.5  # full speed away from the ramp
    # complete on entering the acceptance radius, braking at the planned rate
    assert np.isfinite(plan.flight_time_s)
    # (to the optimiser's tolerance: its speed is the plan's)
    assert plan.speed_mps[-1] == pytest.approx(np.sqrt(2 * params.decel_hor_mps2 * params.acceptance_radius_m), rel=1e-4)


def test_the_speed_cap_is_the_top_speed_at_the_climb_the_plan_flies():
    """A climb adds thrust at the same lean, so more horizontal speed; a descent less (on the SITL model at
    ~150 m: 10.2 m/s level, ~11 m/s climbing at 2 m/s, ~9.3 descending at 2): a 20 % ramp up is planned faster
    than flat ground, the same ramp down slower, each at the vehicle's steady state for that climb."""
    from terrafollow.vehicle import vehicle_profile
    from terrafollow.vehicle.aero import climbing_top_speed_mps, max_level_speed_mps

    sitl = vehicle_profile("arducopter-sitl")
    params = PreviewParams(target_agl_m=AGL_M)
    route = Route(np.array([[0.0, 0.0], [2000.0, 0.0]]))
    for slope in (0.2, -0.2):
        plan = params.build(route, ramp_ground(slope, 500.0, 1500.0), 1, vehicle=sitl).plan()
        on = (plan.distance_m > 700) & (plan.distance_m < 1300)
        v, h = plan.speed_mps[on], plan.height_m[on]
        level = params.speed_fraction * np.asarray(max_level_speed_mps(sitl, h), float)
        assert np.all(v > level + 0.5) if slope > 0 else np.all(v < level - 0.5)
        k = int(np.flatnonzero(on)[v.size // 2])
        steady = params.speed_fraction * float(climbing_top_speed_mps(sitl, plan.height_m[k], slope * plan.speed_mps[k]))
        assert plan.speed_mps[k] == pytest.approx(steady, rel=0.01)


def test_a_corner_is_flown_on_an_arc_within_the_corner_error_at_the_speed_its_radius_allows():
    """90 degree turn, corner_error_m 3 m: the arc tangent to both legs passes 3 m inside the waypoint, radius
    R = e / (1 / cos 45 - 1) = 7.24 m, flown at sqrt(a R) = sqrt(2.5 x 7.24) = 4.3 m/s; the vehicle follows it."""
    from terrafollow.control.preview import rounded_route

    params = PreviewParams(target_agl_m=AGL_M)
    route = Route(np.array([[0.0, 0.0], [400.0, 0.0], [400.0, 400.0]]))
    flown = rounded_route(route, params.corner_error_m, params.approach_accel_mps2)
    pts = flown.route.waypoints_m
    radius = params.corner_error_m / (1 / np.cos(np.pi / 4) - 1)
    assert np.min(np.hypot(*(pts - [400.0, 0.0]).T)) == pytest.approx(params.corner_error_m, rel=0.02)
    np.testing.assert_allclose(np.hypot(*(pts[1:-1] - [400.0 - radius, radius]).T), radius, rtol=1e-9)
    assert set(flown.waypoint_of) == {0, 1, 2} and list(flown.waypoint_of) == sorted(flown.waypoint_of)
    on_arc = np.isfinite(flown.arc_cap_mps)
    np.testing.assert_allclose(flown.arc_cap_mps[on_arc], np.sqrt(params.approach_accel_mps2 * radius))
    plan = params.build(route, ramp_ground(0.0, 0.0, 1.0), 1).plan()
    assert np.min(plan.speed_mps[(plan.distance_m > 100) & (plan.distance_m < 700)]) == pytest.approx(
        np.sqrt(params.approach_accel_mps2 * radius), rel=0.02)
    track = fly_loop(params, ramp_ground(0.0, 0.0, 1.0), route, 90.0, 140.0)
    corner = np.hypot(track[:, 0] - 400.0, track[:, 1])
    assert 0.5 * params.corner_error_m < np.min(corner) < 2.0 * params.corner_error_m  # cut, neither missed nor overshot
    off_x, off_y = track[:, 0] - 400.0, track[:, 1]
    assert np.max(off_x) < 2.0 and np.min(off_y) > -2.0  # no overshoot past either leg


def test_on_a_slow_arc_the_plan_follows_the_vehicle_chord_by_chord():
    """A 6 deg turn rounded with the 3 m corner error is a 230 m arc (R = 3 / (1 / cos 3 deg - 1) = 2188 m) of 2 m
    chords, as long as the acceptance radius: each chord's end is reached 2 m early. Flown at 2 m/s up a 12 %
    ramp, the reference must stay the wanted height above the ground under the vehicle; were the distance along
    the route to stall at each chord's start until the vehicle got there, it would lag 1 s per chord (0.24 m)."""
    params = PreviewParams(target_agl_m=AGL_M, max_v_hor_mps=2.0)
    turn = np.radians(6.0)
    route = Route(np.array([[0.0, 0.0], [300.0, 0.0], [300.0 + 300.0 * np.cos(turn), 300.0 * np.sin(turn)]]))
    ground = ramp_ground(0.12, 0.0, 1000.0)
    ctrl = params.build(route, ground, 1)
    veh = Multicopter(VehicleParams(), np.array([[0.0, 0.0, 100.0 + AGL_M]]))
    gaps = []
    for _ in range(int(220.0 / params.period_s)):
        p = veh.position_m
        cmd = ctrl.step(Observation(p[:, 0], p[:, 1], p[:, 2]))
        veh.set_velocity_command(np.column_stack([cmd.v_east_mps, cmd.v_north_mps, cmd.v_up_mps]))
        veh.advance(params.period_s)
        if 200.0 < p[0, 0] < 400.0:   # on the arc
            gaps.append(cmd.reference_m[0] - (ground(p[:, 0], p[:, 1])[0][0] + AGL_M))
    assert len(gaps) > 400   # 200 m at 2 m/s
    assert np.max(np.abs(gaps)) < 0.05   # a stalled chord is 0.24 m


def fly_loop(params: PreviewParams, ground, route: Route, duration_s: float, start_alt_m: float):
    """Close the loop with the vehicle model on true state (no simulator): positions (T, 3)."""
    ctrl = params.build(route, ground, 1)
    veh = Multicopter(VehicleParams(), np.array([[0.0, 0.0, start_alt_m]]))
    track = []
    for _ in range(int(duration_s / params.period_s)):
        p = veh.position_m
        cmd = ctrl.step(Observation(p[:, 0], p[:, 1], p[:, 2]))
        veh.set_velocity_command(np.column_stack([cmd.v_east_mps, cmd.v_north_mps, cmd.v_up_mps]))
        veh.advance(params.period_s)
        track.append(veh.position_m[0].copy())
    return np.array(track)


def test_a_u_turn_is_flown_to_its_waypoint_and_back():
    """No arc fits a U-turn: the corner stays sharp, and the turn lead must not point the command back before
    the vehicle reaches it (it would stall short of the waypoint)."""
    params = PreviewParams(target_agl_m=AGL_M)
    route = Route(np.array([[0.0, 0.0], [300.0, 0.0], [0.0, 0.0]]))
    track = fly_loop(params, ramp_ground(0.0, 0.0, 1.0), route, 90.0, 140.0)
    assert np.max(track[:, 0]) > 300.0 - params.acceptance_radius_m
    assert np.hypot(*track[-1, :2]) < 2 * params.acceptance_radius_m


def test_missing_terrain_ahead_stops_the_vehicle_before_it_without_descending():
    """The DEM ends 700 m east while the ground falls 30 m just before: the plan brakes to a stop short
    of the void, and the vehicle never goes below the floor of the last valid ground."""
    params = PreviewParams(target_agl_m=AGL_M)
    route = Route(np.array([[0.0, 0.0], [1500.0, 0.0]]))
    ground = ramp_ground(-0.3, 550.0, 650.0, void_from_m=700.0)
    track = fly_loop(params, ground, route, 150.0, 140.0)
    assert track[-1, 0] < 700.0 - 2.0, "flew into the area without terrain"
    assert np.hypot(*(track[-1, :2] - track[-6, :2])) < 0.5, "did not stop"
    h, _ = ground(track[:, 0], track[:, 1])
    assert np.nanmin(track[:, 2] - h) >= 0.75 * AGL_M


def test_batch_of_vehicles_with_their_own_parameters_matches_single_vehicles():
    route = Route(np.array([[0.0, 0.0], [800.0, 0.0], [800.0, 600.0]]))
    ground = ramp_ground(0.3, 200.0, 500.0)
    kp, smoothing = np.array([0.5, 0.8, 1.2]), np.array([10.0, 20.0, 40.0])
    batch = PreviewParams(target_agl_m=AGL_M, kp=kp, smoothing_m=smoothing).build(route, ground, 3)
    single = [PreviewParams(target_agl_m=AGL_M, kp=k, smoothing_m=s).build(route, ground, 1)
              for k, s in zip(kp, smoothing)]
    rng = np.random.default_rng(1)
    for k in range(60):
        e = np.full(3, 8.0 * k) + rng.normal(0, 0.3, 3)
        alt = 140.0 + rng.normal(0, 1.0, 3)
        cb = batch.step(Observation(e, np.zeros(3), alt))
        for i, c in enumerate(single):
            ci = c.step(Observation(e[i:i + 1], np.zeros(1), alt[i:i + 1]))
            np.testing.assert_allclose([cb.v_east_mps[i], cb.v_up_mps[i], cb.reference_m[i]],
                                       [ci.v_east_mps[0], ci.v_up_mps[0], ci.reference_m[0]], rtol=1e-12, atol=1e-12)


def test_cli_refuses_the_other_controllers_options(capsys):
    assert main(["simulate", "--controller", "preview", "--kp", "1.0", "--no-figures"]) == 2
    assert "--kp is not an option of the preview controller" in capsys.readouterr().err


def _tuning_cases():
    if not SHARED_DATA.exists():
        return []
    from terrafollow.tuning.missions import standard_split

    train, held = standard_split(SHARED_DATA, per_dem=2, seed=2022, leg_m=500.0)
    return [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=PREVIEW_MISSES[c.name]))
            if c.name in PREVIEW_MISSES else c for c in (*held, *train)]


# Issue 9's targets the preview controller misses on the vehicle model that reproduces SITL (issue 8), as strict
# xfails naming their figures: each fails the suite as soon as the route meets its target, so this list is kept
# true. None since the speed cap follows the climb-dependent top speed and corners are flown on arcs.
PREVIEW_MISSES: dict[str, str] = {}


@pytest.mark.shared_data
@pytest.mark.parametrize("case", _tuning_cases() or [pytest.param(None, marks=pytest.mark.skip("needs ../shared"))],
                         ids=lambda c: getattr(c, "name", "none"))
def test_preview_beats_the_paper_controller_on_every_tuning_route(case):
    from terrafollow.tuning.missions import open_terrain
    from terrafollow.vehicle import vehicle_profile

    terrain, mission, sitl = open_terrain(case.dem), case.load(), vehicle_profile("arducopter-sitl")
    paper = simulate(terrain, mission, ControllerParams(target_agl_m=AGL_M), sitl)
    preview = simulate(terrain, mission, PreviewParams(target_agl_m=AGL_M), sitl)
    assert paper.completed and preview.completed
    mp, mv = flight_metrics(paper.log, AGL_M), flight_metrics(preview.log, AGL_M)
    assert mv.agl_error_std_m <= 0.5 * mp.agl_error_std_m, (mv.agl_error_std_m, mp.agl_error_std_m)
    assert mv.agl_error_abs_p99_m <= 5.0
    assert mv.min_agl_m >= 0.75 * AGL_M
    # no longer than the paper's, to the control period the flight time is counted in (on flat train-calicanto-1,
    # one 82 degree turn, both take 106.4 s)
    assert mv.flight_time_s <= mp.flight_time_s + PreviewParams().period_s + 1e-9, (mv.flight_time_s, mp.flight_time_s)


@pytest.mark.shared_data
@pytest.mark.parametrize("name, dems, kml", [
    ("bigtujunga", ("srtm_bigtujunga30m_utm11.tif",), "bigtujunga_steep.kml"),
])
def test_check_reports_the_plan_that_the_simulator_then_flies(name, dems, kml, capsys, tmp_path):
    """The same options give the same flight: check's plan is what simulate flies (both configured as fly
    commands it: the speed capped at 0.9x the lean-limited speed at the start). Big Tujunga, the steepest
    route (its UTM grid too); Mulhacén's check and SITL flight: scripts/sitl_ground_truth.py."""
    dem = [str(shared_file("dem", d)) for d in dems]
    mission = str(shared_file("missions", kml))
    options = ["--controller", "preview", "--dem", *dem, "--mission", mission, "--agl", "40"]
    code = main(["check", *options])
    out = capsys.readouterr().out
    assert code == 0 and "VERDICT: safe to fly" in out
    assert "preview-speed-profile" in out and "worst clearance" in out and "commanding" in out
    predicted = float(out.split("planned flight time ")[1].split(" s")[0])
    assert main(["simulate", *options, "--out", str(tmp_path), "--no-report", "--no-figures"]) == 0
    import json

    flown = json.loads((tmp_path / "metrics.json").read_text())
    assert flown["controller"]["max_v_hor_mps"] < 15.0  # the cap check applied, in what simulate flew
    assert abs(flown["metrics"]["flight_time_s"] - predicted) <= 0.02 * predicted


def test_check_refuses_a_route_that_leaves_the_dem(tmp_path, capsys):
    from terrafollow.scenario import builtin_mission
    from terrafollow.terrain import builtin_terrain

    m = builtin_mission()
    with builtin_terrain() as t:
        west, south, east, north = t.bounds_wgs84
    lat, lon = m.lat_deg[0], m.lon_deg[0]
    path = tmp_path / "out.csv"
    path.write_text(f"lat,lon\n{lat},{lon}\n{lat},{east + 0.01}\n")
    assert main(["check", "--controller", "preview", "--mission", str(path)]) == 1
    out = capsys.readouterr().out
    assert "REFUSED" in out and "outside" in out


def test_height_plan_is_the_wanted_height_where_the_limits_allow_and_within_them_elsewhere():
    """A V-shaped valley (30 % down, 30 % up) at 10 m/s: 3 m/s of climb, within the limit, but the kinks ask an
    unbounded acceleration. The QP plan is the wanted height away from the kinks (and the hover start), keeps the
    climb, acceleration and jerk limits on its time grid, and never goes below a floor raised above the wanted."""
    from terrafollow.control.height_plan import optimal_height_m
    from terrafollow.control.preview import _arrival_s
    from terrafollow.control.speed_profile import accel_passes

    s = np.arange(0.0, 1500.0, 5.0)
    wanted = 140.0 - 0.3 * np.clip(s - 500.0, 0.0, 250.0) + 0.3 * np.clip(s - 750.0, 0.0, 250.0)
    bump = np.clip(1.0 - np.abs(s - 1225.0) / 75.0, 0.0, 1.0)
    floor = wanted - 8.0 + 10.0 * (3.0 * bump ** 2 - 2.0 * bump ** 3)   # 2 m above the wanted height at 1225 m
    speed = np.sqrt(accel_passes(np.full(s.size, 100.0), s, 2.5, 2.5, 0.0))
    time = _arrival_s(s, speed)
    h = optimal_height_m(s, wanted, floor, time, 4.5, 1.0, 5.0)
    assert np.all(h >= floor - 1e-9)
    away = np.ones(s.size, bool)
    for kink in (500.0, 750.0, 1000.0, 1225.0):
        away &= np.abs(s - kink) > 100.0
    away &= s > 100.0
    np.testing.assert_allclose(h[away], wanted[away], atol=0.01)
    assert h[s == 1225.0][0] - wanted[s == 1225.0][0] >= 2.0 - 1e-9
    # the limits, in time at the samples (0.5 s apart at 10 m/s)
    w = np.gradient(h, time)
    a = np.gradient(w, time)
    assert np.max(np.abs(w)) <= 4.5 * 1.01
    assert np.max(np.abs(a)) <= 1.0 * 1.05
    assert np.max(np.abs(np.gradient(a, time))) <= 5.0 * 1.05


def test_the_plan_slows_where_the_terrain_is_hard_to_follow_and_keeps_closer_to_it_in_the_same_time(monkeypatch):
    """A V-shaped valley (30 % down, 30 % up) at the lean-limited ~10 m/s: the climb swings from -3 to +3 m/s at its
    foot, which WPNAV_ACCEL_Z's 1 m/s^2 needs 6 s and ~60 m for, so a height planned at the speed caps' profile (the
    QP fallback) cuts the valley by over a metre. Optimising speed with height, the plan slows at the foot and keeps
    closer to the wanted height in no more time: it makes the time up where the ground is easy. Here that is only
    the flat run-ups, at the lean limit already, so the gain is small (1.44 -> 1.21 m at most); on Mulhacén, where
    the caps' profile slows for slopes it could fly faster, the plan's error falls from 0.114 to 0.066 m RMS."""
    from terrafollow.control.preview import PreviewController

    def valley(east_m, north_m):
        e = np.asarray(east_m, float)
        h = 200.0 - 0.3 * np.clip(e - 500.0, 0.0, 150.0) + 0.3 * np.clip(e - 650.0, 0.0, 150.0)
        return h, np.ones(e.shape, bool)

    route = Route(np.array([[0.0, 0.0], [1200.0, 0.0]]))

    def deviation(plan):  # time-weighted RMS and max of the plan's height off the wanted one, m
        off = plan.height_m - plan.ground_m - AGL_M
        dt = np.diff(plan.time_s)
        return float(np.sqrt(np.sum(0.5 * (off[1:] ** 2 + off[:-1] ** 2) * dt) / np.sum(dt))), float(np.max(np.abs(off)))

    optimal = PreviewParams(target_agl_m=AGL_M).build(route, valley, 1)
    monkeypatch.setattr(PreviewController, "_optimal_flight", lambda self, *args: None)
    fallback = PreviewParams(target_agl_m=AGL_M).build(route, valley, 1)
    assert optimal.plan_method == ("optimal",) and fallback.plan_method == ("qp",)
    best, qp = optimal.plan(), fallback.plan()
    (rms0, max0), (rms1, max1) = deviation(qp), deviation(best)
    assert max0 > 1.0 and max1 < 0.9 * max0 and rms1 < 0.9 * rms0, (rms0, rms1, max0, max1)
    foot = np.abs(best.distance_m - 650.0) < 20.0
    assert np.all(best.speed_mps[foot] < qp.speed_mps[foot])
    assert best.flight_time_s <= qp.flight_time_s * 1.01, (best.flight_time_s, qp.flight_time_s)
    climb = np.gradient(best.height_m, best.time_s)
    assert np.max(np.abs(climb)) <= 0.9 * 5.0 * 1.01   # climb_fraction of the 5 m/s clamp


def test_at_the_lean_limit_the_speed_command_keeps_to_the_lean_limited_speed(monkeypatch):
    """Over hills (6 m, 200 m wavelength: climbs of +-1.8 m/s at 10 m/s) the plan's speed is the lean-limited one, which
    the climb moves by ~0.5 m/s per m/s (a climb adds thrust at the same lean). Commanding 5 % above it (the plan's
    speed_fraction) saturates the lean: the ground speed then follows the thrust, the climb the plan asks (slope x
    speed) wanders with the vertical command, and the vehicle tracks the plan worse. Within 1 % of it
    (LEAN_COMMAND_MARGIN) the autopilot flies the speed it is sent: the vehicle still flies at the lean-limited speed
    (median within 0.5 %), in the same flight time (one control period), and its error from the plan halves
    (SITL vehicle: 0.063 -> 0.030 m RMS)."""
    import terrafollow.control.preview as preview
    from terrafollow.vehicle import vehicle_profile

    vehicle = vehicle_profile("arducopter-sitl")
    params = PreviewParams(target_agl_m=AGL_M, step_m=1.0)
    route = Route(np.array([[0.0, 0.0], [1500.0, 0.0]]))

    def ground(east_m, north_m):
        e = np.asarray(east_m, float)
        h = 300.0 + 6.0 * np.sin(2 * np.pi * e / 200.0) * (e > 100.0)
        return h, np.ones(h.shape, bool)

    def fly(margin: float):
        monkeypatch.setattr(preview, "LEAN_COMMAND_MARGIN", margin)
        ctrl = params.build(route, ground, 1, vehicle=vehicle)
        veh = Multicopter(vehicle, np.array([[0.0, 0.0, 300.0 + AGL_M]]))
        rows = []
        for k in range(2000):
            p, v = veh.position_m, veh.velocity_mps
            cmd = ctrl.step(Observation(p[:, 0], p[:, 1], p[:, 2]))
            rows.append((k * params.period_s, p[0, 0], p[0, 2], cmd.reference_m[0], np.hypot(*v[0, :2]), v[0, 2]))
            if cmd.complete[0]:
                break
            veh.set_velocity_command(np.column_stack([cmd.v_east_mps, cmd.v_north_mps, cmd.v_up_mps]))
            veh.advance(params.period_s)
        r = np.array(rows)
        hills = (r[:, 1] > 200.0) & (r[:, 1] < 1300.0)
        error = r[hills, 2] - r[hills, 3]
        speed_share = r[hills, 4] / preview.top_speed_mps(vehicle, r[hills, 2], r[hills, 5])
        return r[-1, 0], float(np.sqrt(np.mean(error ** 2))), float(np.median(speed_share))

    margin = preview.LEAN_COMMAND_MARGIN
    time_sat, rms_sat, _ = fly(0.05)
    time_s, rms, speed_share = fly(margin)
    assert speed_share > 0.995
    assert time_s <= time_sat + params.period_s
    assert rms < 0.6 * rms_sat
