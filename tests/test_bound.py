"""The optimal-control bound (CasADi/IPOPT) on cases with a known answer, and against a controller on real data."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import shared_file
from terrafollow.analysis.bound import BoundProblem, pareto_front, solve_bound
from terrafollow.cli.main import main
from terrafollow.control import Route

AGL_M = 40.0
ROUTE = Route(np.array([[0.0, 0.0], [1500.0, 0.0]]))


def ground_of(slope: float):
    """Flat to 400 m east, then ``slope`` up to 1200 m, flat after."""
    def ground(east_m, north_m):
        e = np.asarray(east_m, float)
        return slope * np.clip(e - 400.0, 0.0, 800.0), np.ones(e.shape, bool)
    return ground


def test_flat_ground_is_flown_at_full_speed_without_error():
    problem = BoundProblem.from_route(ROUTE, ground_of(0.0), AGL_M, step_m=10.0)
    best = solve_bound(problem, problem.min_time_s() * 1.0001)
    assert best.rms_m < 1e-3 and best.max_abs_m < 1e-2
    assert best.flight_time_s == pytest.approx(problem.min_time_s(), rel=1e-3)
    cruise = best.distance_m > 300
    np.testing.assert_allclose(best.speed_mps[cruise], problem.speed_cap_mps[cruise], rtol=1e-3)


def test_a_ramp_steeper_than_the_climb_limit_allows_is_climbed_at_v_up_over_slope():
    """80 % ramp, 5 m/s climb limit, ~10 m/s lean-limited speed: without error the vehicle can cross it at
    no more than 5 / 0.8 = 6.25 m/s on average; faster flights must trade AGL error for time."""
    sigma = 0.8
    problem = BoundProblem.from_route(ROUTE, ground_of(sigma), AGL_M, step_m=10.0)
    exact = solve_bound(problem, max_error_m=0.25)
    on_ramp = (exact.distance_m >= 550) & (exact.distance_m <= 1050)
    k0, k1 = np.flatnonzero(on_ramp)[[0, -1]]
    mean_speed = (exact.distance_m[k1] - exact.distance_m[k0]) / (exact.time_s[k1] - exact.time_s[k0])
    assert mean_speed == pytest.approx(problem.limits.v_up_mps / sigma, rel=0.03)
    assert np.max(exact.climb_mps) <= problem.limits.v_up_mps + 1e-6
    fastest = solve_bound(problem, problem.min_time_s() * 1.0001)
    assert fastest.flight_time_s < exact.flight_time_s - 10.0
    assert fastest.rms_m > 10.0  # at the lean-limited speed the ramp outruns the climb limit


def test_a_climb_raises_the_lean_limited_speed_and_a_descent_lowers_it():
    """A 10 % ramp, well within the climb limit at any speed: followed without error, it is climbed faster than
    level flight allows (the climb adds thrust at the same lean: v = lean + k 0.1 v, k the top speed's gain
    per m/s of climb) and descended slower, so no controller that uses the extra speed beats the bound's time."""
    for sigma in (0.1, -0.1):
        problem = BoundProblem.from_route(ROUTE, ground_of(sigma), AGL_M, step_m=10.0)
        exact = solve_bound(problem, max_error_m=0.25)
        on = (exact.distance_m >= 600) & (exact.distance_m <= 1000)
        lean, k = problem.lean_mps[on], problem.lean_per_climb[on]
        np.testing.assert_allclose(exact.speed_mps[on], lean / (1.0 - k * sigma), rtol=0.02)
        assert np.all(exact.speed_mps[on] > lean + 0.3) if sigma > 0 else np.all(exact.speed_mps[on] < lean - 0.3)
        assert problem.min_time_s() <= exact.flight_time_s * 1.001  # the shortest flight follows the climbs too


def test_pareto_front_trades_error_for_time():
    problem = BoundProblem.from_route(ROUTE, ground_of(0.8), AGL_M, step_m=10.0)
    front = pareto_front(problem, 4)
    times = [f.flight_time_s for f in front]
    rms = [f.rms_m for f in front]
    assert times == sorted(times)
    assert all(a >= b - 1e-3 for a, b in zip(rms, rms[1:]))
    end = front[-1]  # the end of the trade-off: within 0.25 m RMS at the samples
    dt = np.diff(end.time_s)
    at_samples = np.sqrt(np.sum(dt * (end.agl_error_m[1:] ** 2 + end.agl_error_m[:-1] ** 2) / 2) / end.flight_time_s)
    assert at_samples <= 0.25
    # measured along the flight it is worse: slowing for the ramp, the climb lags the kink between the samples
    assert end.rms_m > at_samples


def test_the_error_is_measured_against_the_ground_between_the_samples():
    """Ridges 1 m high (A sin^2) every 10 m, their crests half-way between 10 m samples: at the samples the
    ground is flat. Following them at ~10 m/s would take about 2 pi^2 A / (1 s)^2 ~ 20 m/s^2 of vertical
    acceleration (1 allowed), so the optimum flies level. Its objective takes each interval by Simpson's rule
    (the ends and the middle, a crest: mean 2A/3), so it flies at 2A/3 above the samples' ground; measured
    against the DEM every metre that is A sqrt(3/8 - 2/3 + 4/9) = 0.39 A RMS and at least 2A/3 at worst, where a
    measurement at the samples alone would see a level flight over level ground."""
    amplitude = 1.0

    def ridges(east_m, north_m):
        e = np.asarray(east_m, float)
        return amplitude * np.sin(np.pi * e / 10.0) ** 2, np.ones(e.shape, bool)

    problem = BoundProblem.from_route(ROUTE, ridges, AGL_M, step_m=10.0)
    best = solve_bound(problem, problem.min_time_s() * 1.0001)
    assert np.max(np.abs(problem.ground_m)) < 1e-9  # the samples see flat ground
    cruise = (best.distance_m > 300) & (best.distance_m < 1400)  # the last samples are free to end anywhere
    np.testing.assert_allclose(best.agl_error_m[cruise], 2 * amplitude / 3, atol=0.02)
    assert best.rms_m == pytest.approx(amplitude * np.sqrt(3 / 8 - 2 / 3 + 4 / 9), rel=0.05)
    assert best.max_abs_m >= 2 * amplitude / 3 - 0.01


def test_the_overspeed_gain_never_raises_the_acceleration_limit_where_the_climb_changes_sign():
    """A V-shaped valley (60 % down, then up) at the fastest flight: the descent turns into a climb. ArduCopter
    raises its vertical limits only above WPNAV_SPEED_UP/DN; crossing the hover, the limits are the base ones all
    along the interval, whichever climb rates its ends have."""
    def valley(east_m, north_m):
        e = np.asarray(east_m, float)
        return 0.6 * np.abs(e - 750.0), np.ones(e.shape, bool)

    problem = BoundProblem.from_route(ROUTE, valley, AGL_M, step_m=10.0)
    best = solve_bound(problem, problem.min_time_s() * 1.0001)
    lim = problem.limits
    w, a = best.climb_mps, best.accel_up_mps2
    cross = 1 + np.flatnonzero(w[1:-1] * w[2:] <= 0)  # the start (a hover) aside
    assert cross.size > 0 and np.max(np.abs(w)) > 2 * lim.speed_up_mps  # fast both ways around the crossing
    tol = 1e-4
    assert np.all(np.abs(a[cross]) <= lim.accel_z_mps2 + tol) and np.all(np.abs(a[cross + 1]) <= lim.accel_z_mps2 + tol)
    dt = np.diff(best.time_s)
    assert np.all(np.abs(np.diff(a))[cross] <= lim.jerk_z_mps3 * dt[cross] + tol)


@pytest.mark.shared_data
def test_no_controller_beats_the_bound_at_its_flight_time():
    from terrafollow.analysis.comparison import compare_controllers
    from terrafollow.control import ControllerParams
    from terrafollow.control.preview import PreviewParams
    from terrafollow.mission import load_mission
    from terrafollow.terrain import Terrain

    with Terrain.open(shared_file("dem", "N39W001.hgt")) as terrain:
        mission = load_mission(shared_file("missions", "calicanto_rural.kml"))
        c = compare_controllers(terrain, mission, {"paper": ControllerParams(), "preview": PreviewParams()},
                                bound_at="preview", bound_step_m=10.0)
    bound, preview = c.flight("bound"), c.flight("preview")
    assert bound.figures["flight_time_s"] <= preview.figures["flight_time_s"] * 1.001
    assert bound.figures["agl_error_rms_m"] <= preview.figures["agl_error_rms_m"]


def test_cli_writes_the_front(tmp_path):
    out = tmp_path / "bound"
    assert main(["experiment", "bound", "--points", "3", "--step-m", "10", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "front.csv").open()))
    assert len(rows) == 3 and (out / "front.png").stat().st_size > 0
    times = [float(r["flight_time_s"]) for r in rows]
    assert times == sorted(times)
