"""A gust front in the vehicle model: the steady wind changing at a time (``Wind.front``), as SIM_WIND_SPD set in
flight on SITL. The wind series steps at the front and keeps its turbulence; the compiled kernel and the NumPy
reference read the same samples (1e-9); a simulated flight into a headwind front slows to the ground speed the
drag law leaves at the lean limit and holds its height; ``simulate --gust-front`` takes it, bad input names it."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_file
from terrafollow.cli.main import main
from terrafollow.errors import ConfigurationError
from terrafollow.sim.log import FlightLog
from terrafollow.vehicle import Multicopter, vehicle_profile
from terrafollow.vehicle.aero import climbing_top_speed_mps
from terrafollow.vehicle.multicopter import ReferenceMulticopter
from terrafollow.vehicle.wind import GustFront, Wind, WindSeries, front_from_text
from test_wind import _open_loop

SITL = vehicle_profile("arducopter-sitl")


def test_the_front_steps_the_steady_wind_and_the_turbulence_goes_on_as_it_was() -> None:
    front = GustFront(at_s=3.0, speed_mps=12.0, from_deg=90.0)
    calm, gusty = Wind(2.0, 0.0, 0.7, seed=4), Wind(2.0, 0.0, 0.7, seed=4, front=front)
    a, b = WindSeries(calm, 0.01), WindSeries(gusty, 0.01)
    t = np.arange(a.cover(8.0).shape[0]) * 0.01
    b.cover(8.0)
    k = int(np.argmax(t >= 3.0))  # the first sample starting at the front
    np.testing.assert_array_equal(b.samples[:k], a.samples[:k])
    np.testing.assert_allclose(b.samples[k:] - a.samples[k:], np.broadcast_to([-12.0, 2.0, 0.0], (len(t) - k, 3)),
                               atol=1e-12)
    assert t[k] == pytest.approx(3.0)
    speed, from_deg = gusty.steady_at([2.99, 3.0, 9.0])
    np.testing.assert_array_equal(speed, [2.0, 12.0, 12.0])
    np.testing.assert_array_equal(from_deg, [0.0, 90.0, 90.0])


@pytest.mark.parametrize("n", [1, 4])
def test_compiled_agrees_with_reference_through_a_gust_front(n: int) -> None:
    wind = Wind(3.0, 45.0, 0.5, seed=2, front=GustFront(17.3, 13.0, 200.0))
    compiled, reference = _open_loop(Multicopter, wind, n), _open_loop(ReferenceMulticopter, wind, n)
    np.testing.assert_allclose(compiled[..., :6], reference[..., :6], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(compiled[..., 6], reference[..., 6], rtol=1e-10)
    steady = _open_loop(Multicopter, Wind(3.0, 45.0, 0.5, seed=2), n)
    assert np.abs(compiled[:80] - steady[:80]).max() == 0.0  # the same flight until the front (17.3 s: period 86)
    assert np.abs(compiled - steady).max() > 10.0


def test_a_headwind_front_slows_the_flight_to_the_drag_laws_reach_and_the_height_holds(tmp_path) -> None:
    """Calicanto's slope (north, 944 m) with the preview controller, still air planned, and 30 s into it a 9 m/s
    wind from the north: from 10 s after the front the vehicle flies at the ground speed the lean limit leaves
    at the altitude, climb and course it flies (``climbing_top_speed_mps``, the drag law: ~1 m/s of the 9.9 m/s
    still-air top speed) within 5 % (the preview commands more: the lean saturates), and the true height never
    leaves the wanted 40 m by more than the 2 m the lean's coupling to the climb costs. 100 s of flight (the
    whole route takes 600 s at that crawl): exit 1, not completed."""
    dem = shared_file("dem", "N39W001.hgt")
    mission = shared_file("sitl", "calicanto_slope_paper_L8", "calicanto_slope.kml")
    out = tmp_path / "sim"
    code = main(["simulate", "--dem", str(dem), "--mission", str(mission), "--agl", "40", "--controller", "preview",
                 "--gust-front", "30,9,0", "--max-time", "100", "--no-figures", "--no-report", "--out", str(out)])
    assert code == 1
    log = FlightLog.read_csv(out / "log.csv")
    np.testing.assert_array_equal(log.wind_speed_mps, np.where(log.t_s >= 30.0, 9.0, 0.0))
    ground = np.hypot(log.v_east_mps, log.v_north_mps)
    assert np.median(ground[(log.t_s > 15.0) & (log.t_s < 30.0)]) > 8.0   # the still-air command, 8.9 m/s
    after = log.t_s > 40.0
    course = np.degrees(np.arctan2(log.v_east_mps[after], log.v_north_mps[after])) % 360.0
    reach = np.array([climbing_top_speed_mps(vehicle_profile("arducopter"), a, c, Wind(9.0, 0.0), d)[()]
                      for a, c, d in zip(log.alt_m[after], log.v_up_mps[after], course)])
    assert 0.5 < np.median(reach) < 1.5
    assert np.median(ground[after] / reach) == pytest.approx(1.0, abs=0.05)
    assert np.abs(log.agl_m[log.t_s > 10.0] - 40.0).max() < 2.0


def test_gust_front_option_is_checked_and_named(tmp_path) -> None:
    assert front_from_text("12.5,10,270") == GustFront(12.5, 10.0, 270.0)
    for bad in ("-1,5,0", "10,-1,0", "10,5,360", "nan,5,0", "10,5", "a,b,c", "1,2,3,4"):
        with pytest.raises(ConfigurationError, match="--gust-front"):
            front_from_text(bad)
        assert main(["simulate", f"--gust-front={bad}", "--out", str(tmp_path / "x")]) == 2
