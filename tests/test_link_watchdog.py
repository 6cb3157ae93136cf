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
