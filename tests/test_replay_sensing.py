"""The sensor figures of a flight against its truth (replay.sensing), on synthetic rows of known figures."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from terrafollow.replay.sensing import correlation_time_s, sensing_error
from terrafollow.replay.truth import TrueFlight
from terrafollow.sim.log import FlightLog

STEP_S = 0.2


def gauss_markov(rng, n, std, tc_s):
    decay = math.exp(-STEP_S / tc_s)
    x = np.empty(n)
    x[0] = std * rng.standard_normal()
    for k in range(1, n):
        x[k] = decay * x[k - 1] + std * math.sqrt(1 - decay * decay) * rng.standard_normal()
    return x


def test_correlation_time_of_a_gauss_markov_process():
    """2 s correlation time over 2000 s (1000 correlation times): the estimate's scatter is ~1/sqrt(1000)
    of it, so 10 % is many sigma; a repeated row (telemetry not yet refreshed) does not change it."""
    rng = np.random.default_rng(3)
    t = np.arange(10000) * STEP_S
    x = gauss_markov(rng, t.size, 0.5, 2.0)
    assert correlation_time_s(t, x) == pytest.approx(2.0, rel=0.1)
    assert correlation_time_s(np.repeat(t, 2), np.repeat(x, 2)) == pytest.approx(2.0, rel=0.1)


def test_sensing_error_recovers_lag_noise_and_position_error():
    """Rows of a climbing and descending flight whose altitude trails the truth by 0.1 s plus a 0.05 m, 1 s
    Gauss-Markov error, and whose position carries a 1.5 m, 20 s error per axis plus a 0.4 m north offset."""
    rng = np.random.default_rng(7)
    n = 20000
    t = np.arange(n) * STEP_S
    climb = 3.0 * np.sin(2 * math.pi * t / 17.0)
    true_alt = 200.0 + np.cumsum(climb) * STEP_S
    lat0, lon0 = 39.4, -0.55
    east_err, north_err = gauss_markov(rng, n, 1.5, 20.0), gauss_markov(rng, n, 1.5, 20.0) + 0.4
    meridian_m, parallel_m = 111_012.0, 111_012.0 * math.cos(math.radians(lat0))   # near enough at 39.4 deg
    true_lat, true_lon = lat0 + 8.5 * t / meridian_m, np.full(n, lon0)
    flown_alt = true_alt - 0.1 * climb + gauss_markov(rng, n, 0.05, 1.0)
    zeros = np.zeros(n)
    columns = {f.name: zeros for f in fields(FlightLog) if f.default is not None}
    flown = FlightLog(**{**columns, "t_s": t, "lat_deg": true_lat + north_err / meridian_m,
                         "lon_deg": true_lon + east_err / parallel_m, "alt_m": flown_alt, "v_up_mps": climb})
    truth = TrueFlight(lat_deg=true_lat, lon_deg=true_lon, alt_m=true_alt, ground_m=zeros, agl_m=true_alt,
                       estimate_error_m=flown_alt - true_alt)
    e = sensing_error(flown, truth, t + 1000.0)
    assert e.alt_lag_s == pytest.approx(0.1, abs=0.005)
    assert e.alt_std_m == pytest.approx(0.05, rel=0.05)
    assert e.alt_tc_s == pytest.approx(1.0, rel=0.1)
    # 4000 s / 20 s: 200 correlation times per axis, the std's scatter ~5 %; the offset counts in the RMS only
    assert e.horizontal_std_m == pytest.approx(1.5, rel=0.12)
    assert e.horizontal_tc_s == pytest.approx(20.0, rel=0.2)
    offset2 = (east_err.mean() ** 2 + north_err.mean() ** 2) / 2
    assert e.horizontal_rms_m ** 2 == pytest.approx(e.horizontal_std_m ** 2 + offset2, rel=0.02)
