"""The paper's controller: eq. 4 PD, eq. 5 horizontal velocity, the 90 % stop, look-ahead, sequencing."""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.control import (
    ControllerParams,
    Observation,
    Route,
    TerrainFollowingController,
    VerticalPD,
)
from terrafollow.errors import ConfigurationError


def flat(height_m: float = 100.0):
    def ground(east, north):
        east = np.asarray(east, float)
        return np.full(east.shape, height_m), np.ones(east.shape, bool)
    return ground


def slope(grade: float, base_m: float = 100.0):
    """Ground rising ``grade`` metres per metre eastwards."""
    def ground(east, north):
        east = np.asarray(east, float)
        return base_m + grade * east, np.ones(east.shape, bool)
    return ground


def obs(east, north, alt):
    return Observation(np.atleast_1d(np.asarray(east, float)), np.atleast_1d(np.asarray(north, float)),
                       np.atleast_1d(np.asarray(alt, float)))


def test_pd_matches_eq4_on_hand_computed_sequence():
    # v[t] = Kp e[t] + Kd (e[t] - e[t-1]) / 0.2, clamped to +-5 m/s
    pd = VerticalPD(kp=1.5, kd=1.9, period_s=0.2, max_v_ver_mps=5.0)
    errors = [1.0, 1.2, 1.1, 0.9, 0.9]
    expected = [
        1.5 * 1.0,                               # first step: no derivative kick
        1.5 * 1.2 + 1.9 * (1.2 - 1.0) / 0.2,     # 1.8 + 1.9 = 3.7
        1.5 * 1.1 + 1.9 * (1.1 - 1.2) / 0.2,     # 1.65 - 0.95 = 0.7
        1.5 * 0.9 + 1.9 * (0.9 - 1.1) / 0.2,     # 1.35 - 1.9 = -0.55
        1.5 * 0.9,
    ]
    got = [float(pd.step(np.array([e]))[0]) for e in errors]
    assert got == pytest.approx(expected, abs=1e-12)
    # the derivative uses Ts in seconds: a 1 m jump in 0.2 s with Kd 1.9 adds 9.5 m/s (clamped)
    pd.reset()
    pd.step(np.array([0.0]))
    assert float(pd.step(np.array([1.0]))[0]) == pytest.approx(5.0)
    assert float(VerticalPD(kp=0, kd=0.1).step(np.array([0.0]))[0]) == 0.0


def test_pd_clamps_and_broadcasts_gain_grid():
    kp = np.array([0.0, 1.0, 10.0])
    pd = VerticalPD(kp=kp, kd=0.0, max_v_ver_mps=5.0)
    v = pd.step(np.array([2.0, 2.0, -2.0]))
    assert v == pytest.approx([0.0, 2.0, -5.0])


def test_pd_rejects_bad_parameters():
    with pytest.raises(ConfigurationError):
        VerticalPD(period_s=0.0)
    with pytest.raises(ConfigurationError):
        VerticalPD(kp=-1.0)


def test_error_is_reference_minus_altitude_at_lookahead():
    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    params = ControllerParams(target_agl_m=40.0, kp=1.0, kd=0.0, look_ahead_m=10.0)
    ctrl = TerrainFollowingController(params, route, slope(0.1))
    ctrl.step(obs(0.0, 0.0, 140.0))  # at the first waypoint: target becomes the second
    cmd = ctrl.step(obs(100.0, 0.0, 150.0))
    # look-ahead point at east 110 m: ground 111 m, reference 151 m, error 1 m
    assert cmd.lookahead_east_m[0] == pytest.approx(110.0)
    assert cmd.reference_m[0] == pytest.approx(151.0)
    assert cmd.error_m[0] == pytest.approx(1.0)
    assert cmd.v_up_mps[0] == pytest.approx(1.0)
    # eq. 5: horizontal velocity toward the target at max_v_hor
    assert cmd.v_east_mps[0] == pytest.approx(15.0)
    assert cmd.v_north_mps[0] == pytest.approx(0.0)


def test_lookahead_does_not_pass_the_target_but_continues_on_next_leg():
    route = Route(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]))
    params = ControllerParams(look_ahead_m=20.0, kd=0.0)
    ctrl = TerrainFollowingController(params, route, flat())
    ctrl.step(obs(0.0, 0.0, 140.0))  # reaches waypoint 0, targets waypoint 1
    cmd = ctrl.step(obs(90.0, 0.0, 140.0))
    # 10 m to the corner, then 10 m north along the next leg (the authors' code went to east 110)
    assert (cmd.lookahead_east_m[0], cmd.lookahead_north_m[0]) == pytest.approx((100.0, 10.0))
    # near the end it stops at the final waypoint
    ctrl2 = TerrainFollowingController(params, route, flat())
    ctrl2.step(obs(0.0, 0.0, 140.0))
    ctrl2.step(obs(100.0, 0.0, 140.0))
    cmd = ctrl2.step(obs(100.0, 95.0, 140.0))
    assert (cmd.lookahead_east_m[0], cmd.lookahead_north_m[0]) == pytest.approx((100.0, 100.0))


def test_lookahead_walks_several_short_legs():
    route = Route(np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [10.0, 5.0], [10.0, 50.0]]))
    ctrl = TerrainFollowingController(ControllerParams(look_ahead_m=18.0), route, flat())
    cmd = ctrl.step(obs(0.0, 0.0, 140.0))  # target becomes waypoint 1
    assert cmd.waypoint_index[0] == 1
    assert (cmd.lookahead_east_m[0], cmd.lookahead_north_m[0]) == pytest.approx((10.0, 8.0))


def test_horizontal_stop_engages_above_90_percent_of_max_vertical():
    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    params = ControllerParams(target_agl_m=40.0, kp=1.0, kd=0.0, look_ahead_m=0.0, max_v_ver_mps=5.0)
    # errors of 4.4 m and 4.6 m give 4.4 and 4.6 m/s: below and above 90 % of 5 m/s
    alts = np.array([100.0 + 40.0 - 4.4, 100.0 + 40.0 - 4.6, 100.0 + 40.0 + 4.6])
    ctrl = TerrainFollowingController(params, route, flat(100.0), n=3)
    ctrl.step(obs([0.0] * 3, [0.0] * 3, alts))
    cmd = ctrl.step(obs([500.0] * 3, [0.0] * 3, alts))
    assert cmd.v_up_mps == pytest.approx([4.4, 4.6, -4.6])
    assert list(cmd.horizontal_stop) == [False, True, True]
    assert cmd.v_east_mps == pytest.approx([15.0, 0.0, 0.0])


def test_waypoint_sequencing_and_completion():
    route = Route(np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]]))
    ctrl = TerrainFollowingController(ControllerParams(acceptance_radius_m=2.0), route, flat())
    assert ctrl.step(obs(0.0, 0.0, 140.0)).waypoint_index[0] == 1
    assert ctrl.step(obs(97.0, 0.0, 140.0)).waypoint_index[0] == 1
    # passing the perpendicular plane through waypoint 1 counts as reaching it
    assert ctrl.step(obs(101.0, 3.0, 140.0)).waypoint_index[0] == 2
    cmd = ctrl.step(obs(100.0, 49.0, 140.0))
    assert cmd.complete[0]
    assert (cmd.v_east_mps[0], cmd.v_north_mps[0]) == (0.0, 0.0)


def test_final_approach_speed_allows_stopping_at_the_last_waypoint():
    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    params = ControllerParams(approach_accel_mps2=1.5)
    ctrl = TerrainFollowingController(params, route, flat())
    ctrl.step(obs(0.0, 0.0, 140.0))
    cmd = ctrl.step(obs(1000.0 - 12.0, 0.0, 140.0))
    assert cmd.v_east_mps[0] == pytest.approx(np.sqrt(2 * 1.5 * 12.0))


def test_leg_steering_corrects_cross_track():
    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    params = ControllerParams(steering="leg", cross_track_gain_per_s=0.5, max_v_hor_mps=10.0)
    ctrl = TerrainFollowingController(params, route, flat())
    ctrl.step(obs(0.0, 0.0, 140.0))
    cmd = ctrl.step(obs(200.0, 4.0, 140.0))  # 4 m left of the leg
    assert cmd.cross_track_m[0] == pytest.approx(4.0)
    assert cmd.v_north_mps[0] == pytest.approx(-2.0)
    assert np.hypot(cmd.v_east_mps[0], cmd.v_north_mps[0]) == pytest.approx(10.0)


def test_missing_terrain_never_descends():
    def holes(east, north):
        east = np.asarray(east, float)
        return np.full(east.shape, np.nan), np.zeros(east.shape, bool)

    route = Route(np.array([[0.0, 0.0], [1000.0, 0.0]]))
    ctrl = TerrainFollowingController(ControllerParams(), route, holes)
    cmd = ctrl.step(obs(10.0, 0.0, 500.0))
    assert not cmd.terrain_valid[0]
    assert cmd.v_up_mps[0] == 0.0 and cmd.v_east_mps[0] == 0.0


def test_params_validation():
    with pytest.raises(ConfigurationError):
        ControllerParams(kp=-1.0)
    with pytest.raises(ConfigurationError):
        ControllerParams(stop_fraction=0.0)
    with pytest.raises(ConfigurationError):
        ControllerParams(steering="teleport")


def test_turns_are_taken_at_the_corner_speed():
    # a 90 degree turn: v_c^2 = a e / (1 - cos 90) = 1.5 * 3 = 4.5 m^2/s^2; 10 m before it the
    # speed allows braking to v_c: sqrt(4.5 + 2 * 1.5 * 10) = 5.87 m/s
    route = Route(np.array([[0.0, 0.0], [500.0, 0.0], [500.0, 500.0]]))
    params = ControllerParams(approach_accel_mps2=1.5, corner_error_m=3.0, kd=0.0)
    ctrl = TerrainFollowingController(params, route, flat())
    ctrl.step(obs(0.0, 0.0, 140.0))
    cmd = ctrl.step(obs(490.0, 0.0, 140.0))
    assert cmd.v_east_mps[0] == pytest.approx(np.sqrt(4.5 + 30.0))
    # a 6 degree turn barely slows: v_c = sqrt(4.5 / (1 - cos 6 deg)) = 28.7 m/s, above 15 m/s
    bend = np.radians(6.0)
    gentle = Route(np.array([[0.0, 0.0], [500.0, 0.0], [500.0 + 500 * np.cos(bend), 500 * np.sin(bend)]]))
    ctrl = TerrainFollowingController(params, gentle, flat())
    ctrl.step(obs(0.0, 0.0, 140.0))
    assert ctrl.step(obs(495.0, 0.0, 140.0)).v_east_mps[0] == pytest.approx(15.0)


def test_per_vehicle_parameters_must_match_the_vehicle_count():
    route = Route(np.array([[0.0, 0.0], [100.0, 0.0]]))
    with pytest.raises(ConfigurationError, match="kp has 3 values for 2 vehicles"):
        TerrainFollowingController(ControllerParams(kp=np.array([1.0, 1.5, 2.0])), route, flat(), n=2)
