"""Identify the whole vehicle model from a real flight: shaping, lags, latency and sensor noise.

The setpoints the autopilot received (``terrafollow.replay.FlightRecord``: a DataFlash log, or a
.tlog alone) are replayed open loop over short windows, each started from the recorded state, and the
parameters that shape the response are fitted by bounded least squares (SciPy) on the velocity
residual, east, north and up:

- vertical: WPNAV_ACCEL_Z, PSC_JERK_Z, MOT_THST_HOVER (how much of a change the acceleration loop
  answers at once);
- horizontal: WPNAV_ACCEL, PSC_JERK_XY, ATC_INPUT_TC.

Measured, not fitted: the command latency (the record's mean latency where it knows it, else half
the telemetry interval plus the link) and the sensor noise (the RMS of the position residual's fast
part, under 2 s: what the model cannot have produced; an upper bound, since model error is in it). The
estimate's slower wander about the truth, which is most of it, no log shows: on SITL with real parts' sensors
this gives 0.009 m of altitude and 0.035 m of position noise against the truth's 0.05 and 1.3 m
(docs/vehicle-model.md, "Real sensors, measured").
The altitude estimate's delay and lag behind the true state are kept from the starting profile: a
log holds the autopilot's estimate, never the truth it trails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from terrafollow.errors import TerrafollowError
from terrafollow.replay.openloop import fly_segment
from terrafollow.replay.records import LINK_MIN_S, FlightRecord
from terrafollow.tuning.identify import FLIGHT_BOUNDS
from terrafollow.vehicle import VehicleParams

@dataclass(frozen=True)
class FlightFit:
    """Outcome of :func:`identify_flight`: the identified profile and how well it replays.

    ``fitted``: the fitted parameters; ``measured``: latency (s) and sensor noise (m) taken from the
    record; ``rms_before_mps``/``rms_after_mps`` (3,): velocity residual RMS east/north/up of the
    starting and of the identified model over the windows used; ``windows``: how many.
    """

    vehicle: VehicleParams
    fitted: dict[str, float]
    measured: dict[str, float]
    rms_before_mps: np.ndarray
    rms_after_mps: np.ndarray
    windows: int


def _windows(record: FlightRecord, window_s: float, count: int) -> np.ndarray:
    start, end = float(record.cmd_t_s[0]), float(record.cmd_t_s[-1])
    if end - start < window_s:
        raise TerrafollowError(f"{record.source}: {end - start:.0f} s of setpoints, too short to identify from")
    return np.linspace(start, end - window_s, min(count, max(1, int((end - start) / window_s))))


def _residuals(record: FlightRecord, vehicle: VehicleParams, starts: np.ndarray, window_s: float) -> np.ndarray:
    out = []
    for t0 in starts:
        times, _, vel = fly_segment(record, vehicle, float(t0), float(t0 + window_s))
        ref = np.column_stack([np.interp(times, record.state_t_s, record.velocity_mps[:, i]) for i in range(3)])
        out.append(vel - ref)
    return np.concatenate(out)


def _noise_m(record: FlightRecord, vehicle: VehicleParams, starts: np.ndarray, window_s: float) -> tuple[float, float]:
    """RMS of the part of the position residual faster than 2 s: (horizontal per axis, altitude)."""
    fast_h, fast_z = [], []
    for t0 in starts:
        times, pos, _ = fly_segment(record, vehicle, float(t0), float(t0 + window_s))
        ref = np.column_stack([np.interp(times, record.state_t_s, record.position_m[:, i]) for i in range(3)])
        r = pos - ref
        width = max(3, int(round(2.0 / max(float(np.median(np.diff(times))), 1e-3))))
        if r.shape[0] <= 2 * width:
            continue
        kernel = np.ones(width) / width
        for i, sink in ((0, fast_h), (1, fast_h), (2, fast_z)):
            smooth = np.convolve(r[:, i], kernel, mode="same")
            sink.append((r[:, i] - smooth)[width:-width])
    rms = lambda parts: float(np.sqrt(np.mean(np.concatenate(parts) ** 2))) if parts else 0.0  # noqa: E731
    return rms(fast_h), rms(fast_z)


def identify_flight(record: FlightRecord, base: VehicleParams, names: tuple[str, ...] = tuple(FLIGHT_BOUNDS),
                    window_s: float = 10.0, windows: int = 16) -> FlightFit:
    """Fit ``names`` (keys of :data:`FLIGHT_BOUNDS`) to ``record``, starting from ``base``."""
    unknown = [n for n in names if n not in FLIGHT_BOUNDS]
    if unknown:
        raise TerrafollowError(f"cannot identify {unknown} from a flight; choose from {sorted(FLIGHT_BOUNDS)}")
    latency = float(np.nanmean(record.latency_s)) if np.isfinite(record.latency_s).any() else (
        LINK_MIN_S + 0.5 * record.telemetry_interval_s if math.isfinite(record.telemetry_interval_s)
        else base.command_latency_s)
    base = replace(base, command_latency_s=latency)
    starts = _windows(record, window_s, windows)
    lo = np.array([FLIGHT_BOUNDS[n][0] for n in names])
    hi = np.array([FLIGHT_BOUNDS[n][1] for n in names])
    x0 = np.clip([getattr(base, n) for n in names], lo, hi)

    def vehicle(x: np.ndarray) -> VehicleParams:
        return replace(base, **{n: float(v) for n, v in zip(names, x)})

    before = _residuals(record, base, starts, window_s)
    fit = least_squares(lambda x: _residuals(record, vehicle(x), starts, window_s).ravel(), x0, bounds=(lo, hi),
                        x_scale=np.maximum(np.abs(x0), 0.05), diff_step=0.02, max_nfev=40)
    best = vehicle(fit.x)
    after = fit.fun.reshape(-1, 3)
    noise_h, noise_z = _noise_m(record, best, starts, window_s)
    best = replace(best, gnss_noise_m=noise_h, baro_noise_m=noise_z)
    return FlightFit(vehicle=best, fitted={n: float(v) for n, v in zip(names, fit.x)},
                     measured={"command_latency_s": latency, "gnss_noise_m": noise_h, "baro_noise_m": noise_z},
                     rms_before_mps=np.sqrt(np.mean(before ** 2, axis=0)), rms_after_mps=np.sqrt(np.mean(after ** 2, axis=0)),
                     windows=int(starts.size))
