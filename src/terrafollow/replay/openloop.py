"""Open-loop fidelity: feed the vehicle model the setpoints a real autopilot received, at their times.

Over every window of ``window_s`` (stride half of it) the model starts from the recorded state at the
window's start and receives the recorded commands; its trajectory is compared with the autopilot's
own estimate at each recorded sample. The worst window's RMS drift is the figure: how far the model
strays in ``window_s`` from a known state, on a whole real flight rather than on a step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from terrafollow.replay.records import FlightRecord, RecordError
from terrafollow.vehicle import Multicopter, VehicleParams

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Drift:
    """Open-loop drift of the model against a record.

    ``window_s``: window length. ``horizontal_rms_m``/``altitude_rms_m`` (W,): RMS position error per
    window (horizontal: east and north together); ``velocity_rms_mps`` (W, 3): per axis east/north/up;
    ``window_start_s`` (W,). ``t_s`` (M,), ``error_m`` (M, 3) and ``velocity_error_mps`` (M, 3): the
    model minus the record over the whole flight flown once from its first setpoint (for figures).
    """

    window_s: float
    window_start_s: Array
    horizontal_rms_m: Array
    altitude_rms_m: Array
    velocity_rms_mps: Array
    t_s: Array
    error_m: Array
    velocity_error_mps: Array

    @property
    def worst_horizontal_m(self) -> float:
        return float(self.horizontal_rms_m.max())

    @property
    def worst_altitude_m(self) -> float:
        return float(self.altitude_rms_m.max())


def fly_segment(record: FlightRecord, params: VehicleParams, t0_s: float, t1_s: float) -> tuple[Array, Array, Array]:
    """The model from the recorded state at ``t0_s`` to ``t1_s`` under the recorded commands.

    Returns the record's sample times in (t0, t1] (M,), model position (M, 3) and velocity (M, 3).
    """
    pos0, vel0, acc0 = record.state_at(t0_s)
    veh = Multicopter(params, pos0[None, :], vel0[None, :], acc0[None, :])
    ci = int(np.searchsorted(record.cmd_t_s, t0_s, side="right"))
    if ci > 0:  # the command in force at t0
        veh.set_velocity_command(record.cmd_enu_mps[ci - 1][None, :], latency_s=0.0)
    times = record.state_t_s[(record.state_t_s > t0_s) & (record.state_t_s <= t1_s)]
    t = t0_s
    out_p, out_v = np.empty((times.size, 3)), np.empty((times.size, 3))
    for j, ts in enumerate(times):
        while ci < record.cmd_t_s.size and record.cmd_t_s[ci] <= ts:
            veh.advance(record.cmd_t_s[ci] - t)
            t = record.cmd_t_s[ci]
            veh.set_velocity_command(record.cmd_enu_mps[ci][None, :], latency_s=0.0)
            ci += 1
        veh.advance(ts - t)
        t = ts
        out_p[j], out_v[j] = veh.position_m[0], veh.velocity_mps[0]
    return times, out_p, out_v


def open_loop_drift(record: FlightRecord, params: VehicleParams, window_s: float = 20.0) -> Drift:
    """Drift of the model over sliding windows of ``window_s`` s across the commanded part of the flight."""
    start, end = float(record.cmd_t_s[0]), float(record.cmd_t_s[-1])
    if end - start < window_s:
        raise RecordError(f"{record.source}: only {end - start:.1f} s of commands, shorter than the "
                          f"{window_s:g} s window")
    starts = np.arange(start, end - window_s + 1e-9, window_s / 2)
    h, a, v = [], [], []
    for t0 in starts:
        times, p, vel = fly_segment(record, params, float(t0), float(t0 + window_s))
        rp = np.column_stack([np.interp(times, record.state_t_s, record.position_m[:, i]) for i in range(3)])
        rv = np.column_stack([np.interp(times, record.state_t_s, record.velocity_mps[:, i]) for i in range(3)])
        d = p - rp
        h.append(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))
        a.append(np.sqrt(np.mean(d[:, 2] ** 2)))
        v.append(np.sqrt(np.mean((vel - rv) ** 2, axis=0)))
    times, p, vel = fly_segment(record, params, start, end)
    rp = np.column_stack([np.interp(times, record.state_t_s, record.position_m[:, i]) for i in range(3)])
    rv = np.column_stack([np.interp(times, record.state_t_s, record.velocity_mps[:, i]) for i in range(3)])
    return Drift(window_s=window_s, window_start_s=starts - start, horizontal_rms_m=np.array(h),
                 altitude_rms_m=np.array(a), velocity_rms_mps=np.array(v), t_s=times - start, error_m=p - rp,
                 velocity_error_mps=vel - rv)
