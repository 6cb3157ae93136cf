"""Step response of the paper's PD loop on the vehicle model, against ArduCopter 4.7 SITL.

SITL: altitude PD loop at 200 ms, setpoint 40 -> 50 m, velocity-only SET_POSITION_TARGET_GLOBAL_INT,
noise-free barometer: the model is flown with the ``arducopter-sitl`` profile (SITL's sensors).

Rows met within 15 % are asserted at 15 %. Where the model misses (docs/vehicle-model.md):
- overshoot: SITL 9.0 % (Kp 1.5 / Kd 1.9) and 51.8 % (Kp 1.0 / Kd 0), model ~1.6 % and ~26 %. The
  old model met them with a 0.4 s altitude lag (0.1 s delay + 0.3 s low-pass) that the four
  whole-flight SITL recordings contradict: the EKF altitude there equals the true altitude with no
  lag, and with that sensing the model reproduces the recorded flights' error, stop time and flight
  time. Asserted: overshoot grows as Kd falls and Kp rises, as SITL's does.
- settling: SITL 9.35 s and 14.75 s, model ~7.2 s and ~10.4 s (-23 %, -29 %): asserted within 35 %.
- the limit cycle at 50 m (Kp 1.5 / Kd 1.9): SITL 0.32 m peak to peak every 1.9 s, model 0.14 m every
  1.6 s. SITL's frame model drags on the body z axis too (momentum drag, linear in the climb rate):
  it damps the loop. Without it the model's cycle would be 0.36 m every 1.97 s, but then the whole
  Calicanto recording's p99 error and stop time come out 24 % and 16 % high, against -4 % and 0 %
  with it: the recordings decide. Asserted: a cycle of 0.1-0.37 m, period within 20 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from terrafollow.sim.step import StepResponse, step_metrics, step_response
from terrafollow.vehicle import PROFILES

SITL = PROFILES["arducopter-sitl"]


def within(model, sitl, tol=0.15):
    return model == pytest.approx(sitl, rel=tol)


@pytest.fixture(scope="module")
def sitl_rows():
    r = step_response([1.5, 1.0, 0.5], [1.9, 0.0, 0.0], start_m=40.0, end_m=50.0, duration_s=60.0, vehicle=SITL)
    return r, r.metrics()


def limit_cycle(r, j, after_s=30.0):
    keep = r.t_s > after_s
    y = r.alt_m[keep, j] - r.alt_m[keep, j].mean()
    up = np.where((y[:-1] < 0) & (y[1:] >= 0))[0]
    return y.max() - y.min(), float(np.diff(r.t_s[keep][up]).mean())


def test_paper_gains_40_to_50(sitl_rows):
    r, m = sitl_rows
    assert within(m.rise_time_s[0], 3.16)
    assert 0.0 < m.overshoot_pct[0] < 9.0                  # SITL 9.0 %: see the module docstring
    assert within(m.settling_time_s[0], 9.35, 0.35)
    p2p, period = limit_cycle(r, 0)
    assert 0.1 < p2p < 0.32 * 1.15                        # see the module docstring
    assert within(period, 1.9, 0.2)
    assert r.v_up_mps[:, 0].max() < 3.8 * 1.15           # SITL: climb never exceeded 3.0-3.8 m/s


def test_kp1_40_to_50(sitl_rows):
    _, m = sitl_rows
    assert within(m.rise_time_s[1], 2.84)
    assert m.overshoot_pct[0] < m.overshoot_pct[1] < 51.8  # SITL 51.8 %: see the module docstring
    assert within(m.settling_time_s[1], 14.75, 0.35)


def test_kp05_40_to_50(sitl_rows):
    _, m = sitl_rows
    assert within(m.rise_time_s[2], 3.60)
    assert m.overshoot_pct[2] < 2.0                        # SITL 0 %; paper: no overshoot at Kp 0.5
    assert within(m.settling_time_s[2], 7.54, 0.25)


def test_10_to_20_same_as_40_to_50(sitl_rows):
    """The loop is altitude-invariant (air density barely matters): rise and overshoot agree."""
    _, m40 = sitl_rows
    m10 = step_response([1.5, 1.0, 0.5], [1.9, 0.0, 0.0], duration_s=30.0, vehicle=SITL).metrics()
    np.testing.assert_allclose(m10.rise_time_s, m40.rise_time_s, rtol=0.02)
    np.testing.assert_allclose(m10.overshoot_pct, m40.overshoot_pct, atol=1.0)


def test_derivative_gain_reduces_overshoot():
    """Paper Fig. 5b: raising Kd at Kp 1.5 lowers the overshoot."""
    m = step_response(1.5, [0.0, 0.5, 1.0, 1.9]).metrics()
    assert np.all(np.diff(m.overshoot_pct) < 0)


def test_batched_grid_shapes_and_zero_gain():
    kp, kd = np.meshgrid(np.arange(0.0, 2.01, 0.1), np.arange(0.0, 2.01, 0.1))
    r = step_response(kp.ravel(), kd.ravel())
    assert r.alt_m.shape == (151, 441) and r.v_up_mps.shape == (151, 441) and r.t_s.shape == (151,)
    m = r.metrics()
    zero = (r.kp == 0) & (r.kd == 0)
    assert np.isinf(m.rise_time_s[zero]).all() and np.isinf(m.settling_time_s[zero]).all()
    assert m.steady_state_error_m[zero] == pytest.approx(10.0)
    single = step_response(1.5, 1.9).metrics()
    idx = int(np.flatnonzero(np.isclose(r.kp, 1.5) & np.isclose(r.kd, 1.9))[0])
    assert m.rise_time_s[idx] == pytest.approx(single.rise_time_s[0], rel=1e-9)


def test_metrics_of_a_known_response():
    t = np.arange(0.0, 20.01, 0.2)
    y = 1.0 - np.exp(-t)                                   # first order, tau = 1 s
    r = StepResponse(t_s=t, alt_m=(10.0 + 10.0 * y)[:, None], v_up_mps=np.zeros((len(t), 1)),
                     kp=np.ones(1), kd=np.zeros(1), start_m=10.0, end_m=20.0)
    m = step_metrics(r)
    assert m.rise_time_s[0] == pytest.approx(np.log(9.0), abs=0.02)       # 2.197 s
    assert m.overshoot_pct[0] == 0.0
    assert m.settling_time_s[0] == pytest.approx(-np.log(0.02), abs=0.2)  # 3.91 s
    assert m.steady_state_error_m[0] == pytest.approx(0.0, abs=1e-6)


def test_descending_step():
    m = step_response(0.5, 0.0, start_m=20.0, end_m=10.0).metrics()
    assert np.isfinite(m.rise_time_s[0]) and m.overshoot_pct[0] < 2.0
