"""The progress watchdog's measure of progress: along the route, and climbing during a horizontal stop."""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.control import Route
from terrafollow.link.watchdog import PROGRESS_STEP_M, ProgressWatchdog, along_route_m, progress_bound_s


def test_along_route_distance_grows_through_a_corner():
    route = Route(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]]))
    assert along_route_m(route, 0, -30.0, 40.0) == pytest.approx(-50.0)   # flying to the first waypoint
    assert along_route_m(route, 1, 40.0, 3.0) == pytest.approx(40.0)      # cross-track offset ignored
    assert along_route_m(route, 1, 104.0, 0.0) == pytest.approx(100.0)    # overshoot clipped to the leg
    assert along_route_m(route, 2, 101.0, 20.0) == pytest.approx(120.0)


def test_a_long_climb_in_horizontal_stop_is_progress_a_hover_is_not():
    bound = progress_bound_s(10.0, 2.5, 1.0)
    assert bound == pytest.approx(3.0 * PROGRESS_STEP_M / 10.0 + 4.0 + 1.0)
    dog = ProgressWatchdog(Route(np.array([[0.0, 0.0], [500.0, 0.0]])), bound)
    t = np.arange(0.0, 40.0, 0.2)
    # climbing a cliff at 4 m/s for 40 s with the horizontal motion stopped: never stalled
    assert max(dog.update(ti, 5.0, 300.0 + 4.0 * ti, True) for ti in t) < 1.0
    # then hovering in place, still in horizontal stop: stalled for as long as it hovers
    stalled = [dog.update(40.0 + ti, 5.0, 460.0, True) for ti in t]
    assert stalled[-1] == pytest.approx(t[-1] + 0.2, abs=0.3)


def _fly_past(dog: ProgressWatchdog, speed_mps: float, tilt_deg: float, duration_s: float):
    """Ticks of 0.2 s along a straight route at ``speed_mps`` leaning ``tilt_deg``: the first stop, or None."""
    from terrafollow.link.session import Telemetry
    from terrafollow.link.supervision import Sample

    for t in np.arange(0.0, duration_s, 0.2):
        tel = Telemetry(tilt_deg=tilt_deg, attitude_t=t - 0.3, position_t=t)
        stop = dog.stalled(Sample(tel, t, 100.0 + speed_mps * t, 0.0, 200.0, 150.0, 0.0), 1, False)
        if stop is not None:
            return t, stop
    return None


def test_at_the_lean_limit_the_watchdog_waits_for_the_headway_check_asks_and_names_the_wind():
    """A gust front beyond the plan: leaning at ANGLE_MAX (30 deg) and crawling at 0.6 m/s (> MIN_HEADWAY_MPS 0.5)
    the flight goes on where the 8 s bound would stop it; blown back at the limit it stops after the headway bound
    (10 m at 0.5 m/s + the 1 s hold) saying why; a vehicle upright and still (stuck) stops at the 8 s bound."""
    from terrafollow.link.watchdog import headway_bound_s

    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    bound, lean_bound = progress_bound_s(10.0, 2.5, 1.0), headway_bound_s(1.0)
    assert lean_bound == pytest.approx(21.0)
    assert _fly_past(ProgressWatchdog(route, bound, 30.0, lean_bound), 0.6, 29.9, 120.0) is None
    t, stop = _fly_past(ProgressWatchdog(route, bound, 30.0, lean_bound), -1.0, 30.0, 120.0)
    assert t == pytest.approx(lean_bound, abs=0.3)
    assert "no headway at the lean limit" in stop.reason and "-1.0 m/s" in stop.reason, stop.reason
    t, stop = _fly_past(ProgressWatchdog(route, bound, 30.0, lean_bound), 0.0, 3.0, 120.0)
    assert t == pytest.approx(bound, abs=0.3) and stop.reason.startswith("no progress")
    # without ANGLE_MAX (AUTO, or --progress-timeout) the lean changes nothing: the crawl is stopped at the bound
    t, _ = _fly_past(ProgressWatchdog(route, bound), 0.6, 30.0, 120.0)
    assert t == pytest.approx(bound, abs=0.3)
