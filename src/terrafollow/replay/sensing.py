"""The autopilot's position and altitude as ``fly`` read them, against a SITL flight's truth: the sensor figures.

``VehicleParams`` models what a companion computer reads as the truth plus errors: the altitude
``sensing_delay_s`` old, low-passed with ``sensing_lag_s``, plus a Gauss-Markov error of ``baro_noise_m``
with correlation time ``baro_noise_tc_s``; the position plus one of ``gnss_noise_m`` per horizontal axis
with ``gnss_noise_tc_s``. :func:`sensing_error` measures those figures on a SITL flight: each row of the
``fly`` log (GLOBAL_POSITION_INT at its ``boot_s``) against DataFlash ``SIM`` at the same autopilot time
(:func:`terrafollow.replay.truth.fly_truth`). A real vehicle's log has no truth: these figures come from SITL
with its sensors set to a real part's level (docs/vehicle-model.md, "Real sensors, measured").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrafollow.replay.records import Array, RecordError, read_messages
from terrafollow.replay.truth import TrueFlight
from terrafollow.sim.log import FlightLog

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class SensingError:
    """Estimate minus truth over a flight's rows.

    alt_lag_s: the L of ``error = a - L climb`` (least squares on the EKF's climb rate): how far the altitude
        estimate trails a climb, s; alt_std_m / alt_tc_s: the altitude error with that part taken out, its
        standard deviation and correlation time (autocorrelation 1/e), m and s; horizontal_std_m /
        horizontal_tc_s: the position error per horizontal axis (east and north pooled, each axis's mean
        taken out) and its correlation time; horizontal_rms_m: the same with the means left in (against a map,
        a constant offset counts); rows: how many rows the figures are from.
    """

    alt_lag_s: float
    alt_std_m: float
    alt_tc_s: float
    horizontal_std_m: float
    horizontal_tc_s: float
    horizontal_rms_m: float
    rows: int


def correlation_time_s(t_s: Array, x: Array) -> float:
    """Where the autocorrelation of ``x`` (mean taken out, resampled at the median row interval) first falls
    to 1/e, linearly interpolated, s; NaN where it does not within half the record. With the record's own mean
    taken out, a correlation time near the record's length comes out short: a few times shorter is needed."""
    t_s, x = np.asarray(t_s, float), np.asarray(x, float)
    ok = np.isfinite(t_s) & np.isfinite(x)
    t_s, x = t_s[ok], x[ok]
    keep = np.concatenate([[True], np.diff(t_s) > 0])   # a row repeating the previous telemetry adds nothing
    t_s, x = t_s[keep], x[keep]
    if t_s.size < 8:
        return math.nan
    step = float(np.median(np.diff(t_s)))
    grid = np.arange(t_s[0], t_s[-1], step)
    y = np.interp(grid, t_s, x)
    y = y - y.mean()
    n = y.size
    spectrum = np.fft.rfft(y, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum))[:n]
    acf = acf / np.arange(n, 0, -1)   # unbiased: each lag's mean over the pairs it has
    acf = acf / acf[0]
    below = np.nonzero(acf[: n // 2] < math.exp(-1.0))[0]
    if not below.size:
        return math.nan
    k = int(below[0])
    frac = (acf[k - 1] - math.exp(-1.0)) / (acf[k - 1] - acf[k])
    return float((k - 1 + frac) * step)


def _east_north_m(lat_deg: Array, dlat_deg: Array, dlon_deg: Array) -> tuple[Array, Array]:
    """Small latitude/longitude differences as metres east and north (WGS84 radii of curvature)."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    meridian = WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    normal = WGS84_A_M / np.sqrt(1 - WGS84_E2 * s2)
    return np.radians(dlon_deg) * normal * np.cos(np.radians(lat_deg)), np.radians(dlat_deg) * meridian


def sensing_error(flown: FlightLog, truth: TrueFlight, boot_s: Array) -> SensingError:
    """The figures of ``flown`` (a fly log's rows: lat/lon/alt/v_up as read from GLOBAL_POSITION_INT) against
    ``truth`` at the same rows, whose autopilot times are ``boot_s``."""
    boot_s = np.asarray(boot_s, float)
    if not (len(flown) == truth.alt_m.size == boot_s.size):
        raise RecordError(f"{len(flown)} flight rows, {truth.alt_m.size} truth rows, {boot_s.size} times")
    ok = np.isfinite(truth.alt_m) & np.isfinite(boot_s) & np.isfinite(flown.alt_m)
    if ok.sum() < 8:
        raise RecordError(f"only {int(ok.sum())} rows have the truth: too few to measure the sensing on")
    t, climb = boot_s[ok], flown.v_up_mps[ok]
    alt_err = flown.alt_m[ok] - truth.alt_m[ok]
    design = np.column_stack([np.ones_like(climb), -climb])
    coef = np.linalg.lstsq(design, alt_err, rcond=None)[0]
    alt_noise = alt_err - design @ coef
    east, north = _east_north_m(truth.lat_deg[ok], flown.lat_deg[ok] - truth.lat_deg[ok],
                                flown.lon_deg[ok] - truth.lon_deg[ok])
    axes = (east - east.mean(), north - north.mean())
    tcs = [correlation_time_s(t, a) for a in axes]
    return SensingError(alt_lag_s=float(coef[1]), alt_std_m=float(alt_noise.std()), alt_tc_s=correlation_time_s(t, alt_noise),
                        horizontal_std_m=float(np.sqrt(np.mean(np.concatenate(axes) ** 2))),
                        horizontal_tc_s=float(np.nanmean(tcs)) if np.isfinite(tcs).any() else math.nan,
                        horizontal_rms_m=float(np.sqrt(np.mean(np.concatenate([east, north]) ** 2))),
                        rows=int(ok.sum()))


def receiver_error_m(dataflash: str | Path, boot_s: Array) -> tuple[Array, Array]:
    """The GNSS receiver's own position error over the span of autopilot times ``boot_s``: DataFlash GPS (the
    first receiver) minus SIM at each of its fixes, east and north, m. It includes the receiver's latency
    (SIM_GPS1_LAG_MS: 0.1 s x the ground speed, along the track), which the EKF takes out."""
    tables = read_messages(dataflash, ("SIM", "GPS"))
    if "GPS" not in tables or "SIM" not in tables:
        raise RecordError(f"{dataflash}: no GPS and SIM messages to compare the receiver with the truth")
    sim, gps = tables["SIM"], tables["GPS"]
    first = gps.get("I", np.zeros_like(gps["TimeUS"])) == 0
    t = gps["TimeUS"][first] * 1e-6
    inside = (t >= np.nanmin(boot_s)) & (t <= np.nanmax(boot_s))
    t, lat, lon = t[inside], gps["Lat"][first][inside], gps["Lng"][first][inside]
    sim_t = sim["TimeUS"] * 1e-6
    true_lat, true_lon = np.interp(t, sim_t, sim["Lat"]), np.interp(t, sim_t, sim["Lng"])
    return _east_north_m(true_lat, lat - true_lat, lon - true_lon)
