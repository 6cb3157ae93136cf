"""Multicopter interface: batching, sensing, validation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from terrafollow.errors import ConfigurationError
from terrafollow.vehicle import Multicopter, VehicleParams, max_level_speed_mps


def test_batch_matches_single_vehicles():
    """N vehicles stepped together (NumPy path) fly exactly as each alone (scalar path)."""
    prm = VehicleParams()
    start = np.array([[0.0, 0.0, 100.0], [10.0, -5.0, 2500.0], [3.0, 4.0, 50.0]])
    cmds = np.array([[5.0, 0.0, 2.0], [-3.0, 12.0, -4.0], [0.0, 0.0, 0.0]])
    batch = Multicopter(prm, start)
    singles = [Multicopter(prm, start[i:i + 1]) for i in range(3)]
    for k in range(60):
        c = cmds * (1.0 if k < 40 else -0.5)
        batch.set_velocity_command(c)
        batch.advance(0.2)
        for i, s in enumerate(singles):
            s.set_velocity_command(c[i:i + 1])
            s.advance(0.2)
    for i, s in enumerate(singles):
        np.testing.assert_allclose(batch.position_m[i], s.position_m[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.velocity_mps[i], s.velocity_mps[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(batch.energy_j[i], s.energy_j[0], rtol=1e-9)
        np.testing.assert_allclose(batch.sense().alt_m[i], s.sense().alt_m[0], rtol=1e-12)
    assert batch.position_m.shape == (3, 3) and batch.power_w.shape == (3,) and batch.accel_mps2.shape == (3, 3)
    assert batch.time_s == pytest.approx(12.0)


def test_sensed_altitude_lags_and_is_noisy_only_with_rng():
    prm = replace(VehicleParams(), sensing_lag_s=0.1)   # the default profile's lag is 0 (measured on SITL): give one
    veh = Multicopter(prm, [[0.0, 0.0, 100.0]])
    for _ in range(40):
        veh.set_velocity_command(np.array([[0.0, 0.0, 3.0]]))
        veh.advance(0.2)
    true_alt = veh.position_m[0, 2]
    clean = veh.sense()
    # steady climb at 3 m/s: the estimate lags by (delay + lag) * v, the discrete filter by half a step less
    lag_s = prm.sensing_delay_s + prm.sensing_lag_s - prm.physics_dt_s / 2
    assert true_alt - clean.alt_m[0] == pytest.approx(3.0 * lag_s, rel=0.02)
    np.testing.assert_array_equal(clean.position_m, veh.position_m)
    rng = np.random.default_rng(1)
    samples = [veh.sense(rng) for _ in range(2000)]              # same instant: same altitude error
    alt_noise = np.array([s.alt_m[0] for s in samples]) - clean.alt_m[0]
    east_noise = np.array([s.position_m[0, 0] for s in samples]) - veh.position_m[0, 0]
    assert np.ptp(alt_noise) == 0.0
    assert np.ptp(east_noise) == 0.0                             # GNSS error wanders too (gnss_noise_tc_s)
    veh2 = Multicopter(prm, [[0.0, 0.0, 100.0]])
    wander = []
    for _ in range(5000):                                        # 1000 s: 200 correlation times
        veh2.advance(0.2)
        wander.append(veh2.sense(rng).position_m[0, 0])
    assert np.std(wander) == pytest.approx(prm.gnss_noise_m, rel=0.15)


def test_altitude_noise_is_correlated_in_time():
    prm = VehicleParams()
    veh = Multicopter(prm, np.zeros((200, 3)))
    rng = np.random.default_rng(2)
    errors = []
    for _ in range(100):
        errors.append(veh.sense(rng).alt_m - veh.sense().alt_m)
        veh.advance(0.2)
    e = np.array(errors)                                           # (T, N)
    assert e.std() == pytest.approx(prm.baro_noise_m, rel=0.1)
    lag1 = np.mean(e[1:] * e[:-1]) / np.mean(e * e)
    assert lag1 == pytest.approx(np.exp(-0.2 / prm.baro_noise_tc_s), abs=0.05)


def test_command_latency():
    prm = VehicleParams(command_latency_s=0.1)
    veh = Multicopter(prm, [[0.0, 0.0, 100.0]])
    veh.set_velocity_command(np.array([[0.0, 0.0, 5.0]]))
    veh.advance(0.1)
    assert veh.velocity_mps[0, 2] == 0.0
    veh.advance(0.1)
    assert veh.velocity_mps[0, 2] > 0.0


def test_hover_stays_put_without_commands():
    veh = Multicopter(VehicleParams(), [[1.0, 2.0, 300.0]])
    veh.advance(20.0)
    np.testing.assert_allclose(veh.position_m, [[1.0, 2.0, 300.0]], atol=1e-9)


def test_max_level_speed_scales_with_inverse_sqrt_density():
    prm = VehicleParams()
    v0, v3 = max_level_speed_mps(prm, [0.0, 3000.0])
    assert v3 / v0 == pytest.approx(np.sqrt(1.225 / 0.9093), rel=2e-3)
    steeper = replace(prm, angle_max_deg=45.0)
    assert max_level_speed_mps(steeper, 0.0) > v0


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 2)), np.array([[0.0, np.nan, 1.0]])])
def test_bad_positions_rejected(bad):
    with pytest.raises(ConfigurationError):
        Multicopter(VehicleParams(), bad)


def test_bad_commands_and_durations_rejected():
    veh = Multicopter(VehicleParams(), np.zeros((2, 3)))
    with pytest.raises(ConfigurationError, match="shape"):
        veh.set_velocity_command(np.zeros((1, 3)))
    with pytest.raises(ConfigurationError, match="vehicle 1"):
        veh.set_velocity_command(np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]))
    with pytest.raises(ConfigurationError):
        veh.advance(-1.0)


@pytest.mark.parametrize("field, value", [("mass_kg", 0.0), ("angle_max_deg", 90.0), ("physics_dt_s", 0.5),
                                          ("figure_of_merit", 1.2), ("wpnav_accel_z_mps2", float("nan")),
                                          ("sensing_delay_s", -0.1), ("baro_noise_tc_s", 0.0)])
def test_bad_params_rejected(field, value):
    with pytest.raises(ConfigurationError, match=field):
        replace(VehicleParams(), **{field: value})


def test_uneven_advance_steps_give_the_same_sensed_altitude():
    """The sensing delay is kept in time, not in steps: odd ``advance`` durations do not shift it."""
    prm = VehicleParams()
    a = Multicopter(prm, [[0.0, 0.0, 100.0]])
    b = Multicopter(prm, [[0.0, 0.0, 100.0]])
    for _ in range(20):
        a.set_velocity_command(np.array([[0.0, 0.0, 3.0]]))
        b.set_velocity_command(np.array([[0.0, 0.0, 3.0]]))
        a.advance(0.2)
        for d in (0.07, 0.03, 0.1):
            b.advance(d)
    assert b.time_s == pytest.approx(a.time_s)
    assert b.sense().alt_m[0] == pytest.approx(a.sense().alt_m[0], abs=0.05)


def test_top_speed_does_not_depend_on_heading():
    """Drag acts on the horizontal airspeed vector: flying diagonally is not faster than due north."""
    prm = VehicleParams()
    speeds = []
    for heading_deg in (0.0, 37.0, 45.0):
        h = np.radians(heading_deg)
        veh = Multicopter(prm, [[0.0, 0.0, 900.0]])
        for _ in range(150):
            veh.set_velocity_command(np.array([[15.0 * np.sin(h), 15.0 * np.cos(h), 0.0]]))
            veh.advance(0.2)
        speeds.append(np.hypot(*veh.velocity_mps[0, :2]))
    np.testing.assert_allclose(speeds, float(max_level_speed_mps(prm, 900.0)), rtol=0.01)
