"""Altitude step response of the paper's PD loop on the simulated multicopter, batched over gains.

Used for the gain search (paper Section 3.2, Figures 4-6): the vehicle hovers at ``start_m``, the
altitude setpoint jumps to ``end_m`` at t = 0 and ``terrafollow.control.pd.VerticalPD`` commands
the vertical velocity every ``period_s`` from the sensed (delayed) altitude, as on the real stack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from terrafollow.control.pd import VerticalPD
from terrafollow.errors import ConfigurationError
from terrafollow.vehicle import Multicopter, VehicleParams

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StepMetrics:
    """Classic step metrics, each (N,).

    ``rise_time_s``: 10 % -> 90 % of the step (inf if 90 % is never reached);
    ``overshoot_pct``: peak beyond the setpoint in % of the step (0 if none);
    ``settling_time_s``: time after which the altitude stays within the band (inf if it never does);
    ``steady_state_error_m``: setpoint - mean altitude over the last 10 % of the run.
    """

    rise_time_s: Array
    overshoot_pct: Array
    settling_time_s: Array
    steady_state_error_m: Array


@dataclass(frozen=True)
class StepResponse:
    """Sampled response: ``t_s`` (T,) at the command instants, ``alt_m`` and ``v_up_mps`` (T, N), true.

    ``alt_m`` is the true altitude (m, same datum as ``start_m``), ``v_up_mps`` the true climb rate.
    ``kp``, ``kd`` (N,) are the gains of each column.
    """

    t_s: Array
    alt_m: Array
    v_up_mps: Array
    kp: Array
    kd: Array
    start_m: float
    end_m: float

    def metrics(self, band_fraction: float = 0.02) -> StepMetrics:
        """``step_metrics(self, band_fraction)``."""
        return step_metrics(self, band_fraction=band_fraction)


def _first_crossing_s(t: Array, x: Array, level: float) -> Array:
    """First time (N,) each column of x (T, N) reaches ``level`` (linear interpolation), inf if never."""
    above = x >= level
    hit = above.any(axis=0)
    i = np.argmax(above, axis=0)
    cols = np.arange(x.shape[1])
    i0 = np.maximum(i - 1, 0)
    x0, x1 = x[i0, cols], x[i, cols]
    t0, t1 = t[i0], t[i]
    frac = np.where(x1 > x0, (level - x0) / np.where(x1 > x0, x1 - x0, 1.0), 0.0)
    out = np.where(i == 0, t[0], t0 + np.clip(frac, 0.0, 1.0) * (t1 - t0))
    return np.where(hit, out, np.inf)


def step_metrics(response: StepResponse, *, band_fraction: float = 0.02) -> StepMetrics:
    """Rise (10-90 %), overshoot (%), settling (``band_fraction`` of the step) and steady-state error."""
    step = response.end_m - response.start_m
    n = response.alt_m.shape[1]
    if step == 0:
        nan = np.full(n, np.nan)
        return StepMetrics(nan, nan, nan, response.end_m - response.alt_m[-max(1, len(response.t_s) // 10):].mean(axis=0))
    t = response.t_s
    y = (response.alt_m - response.start_m) / step          # normalized, 0 -> 1
    t90 = _first_crossing_s(t, y, 0.9)
    t10 = _first_crossing_s(t, y, 0.1)
    rise = np.where(np.isinf(t90), np.inf, t90 - np.where(np.isinf(t10), 0.0, t10))
    overshoot = np.maximum(y.max(axis=0) - 1.0, 0.0) * 100.0
    outside = np.abs(y - 1.0) > band_fraction
    last_out = len(t) - 1 - np.argmax(outside[::-1], axis=0)
    settle = np.where(~outside.any(axis=0), t[0], np.where(outside[-1], np.inf, t[np.minimum(last_out + 1, len(t) - 1)]))
    tail = response.alt_m[-max(1, len(t) // 10):]
    return StepMetrics(rise_time_s=rise, overshoot_pct=overshoot, settling_time_s=settle,
                       steady_state_error_m=response.end_m - tail.mean(axis=0))


def step_response(kp: ArrayLike, kd: ArrayLike, *, start_m: float = 10.0, end_m: float = 20.0,
                  duration_s: float = 30.0, vehicle: VehicleParams = VehicleParams(), period_s: float = 0.2,
                  max_v_ver_mps: float = 5.0) -> StepResponse:
    """Simulate the setpoint step ``start_m`` -> ``end_m`` for gains ``kp``, ``kd`` broadcast to (N,).

    Before t = 0 the controller was holding ``start_m`` (previous error 0), so the derivative term
    sees the jump, as in flight. Each period: sense the altitude (no noise, ``sensing_delay_s``
    old), PD, send the vertical velocity, advance ``period_s``. Heights in any one datum (m);
    the air density is taken at ``start_m`` as AMSL.
    """
    kp_arr, kd_arr = np.broadcast_arrays(np.atleast_1d(np.asarray(kp, dtype=float)),
                                         np.atleast_1d(np.asarray(kd, dtype=float)))
    if kp_arr.ndim != 1:
        raise ConfigurationError(f"step_response gains must broadcast to (N,), got shape {kp_arr.shape}")
    if not duration_s > 0 or not period_s > 0:
        raise ConfigurationError(f"step_response needs duration_s > 0 and period_s > 0, got {duration_s}, {period_s}")
    n = kp_arr.shape[0]
    pd = VerticalPD(kp_arr, kd_arr, period_s=period_s, max_v_ver_mps=max_v_ver_mps)
    pd.step(np.zeros(n))
    veh = Multicopter(vehicle, np.column_stack([np.zeros(n), np.zeros(n), np.full(n, float(start_m))]))
    n_steps = int(round(duration_s / period_s))
    alt = np.empty((n_steps + 1, n))
    v_up = np.empty((n_steps + 1, n))
    cmd = np.zeros((n, 3))
    for k in range(n_steps + 1):
        alt[k] = veh.position_m[:, 2]
        v_up[k] = veh.velocity_mps[:, 2]
        if k == n_steps:
            break
        cmd[:, 2] = pd.step(end_m - veh.sense().alt_m)
        veh.set_velocity_command(cmd)
        veh.advance(period_s)
    return StepResponse(t_s=np.arange(n_steps + 1) * period_s, alt_m=alt, v_up_mps=v_up, kp=kp_arr.copy(),
                        kd=kd_arr.copy(), start_m=float(start_m), end_m=float(end_m))
