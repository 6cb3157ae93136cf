"""Faults in the air on ArduCopter SITL (issue 22): a barometer step and a GNSS glitch mid-route, set from a
ground station as a real fault would come (PARAM_SET SIM_BARO_GLITCH / SIM_GPS1_GLTCH_X): fly stops with
the reason, and SITL's truth (DataFlash SIM against the DEM) never comes near the ground."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import shared_file
from terrafollow.replay.records import read_messages
from terrafollow.sitl import ParamInFlight, find_sitl, fly_on_sitl
from terrafollow.terrain import Terrain

pytestmark = [pytest.mark.sitl, pytest.mark.shared_data,
              pytest.mark.skipif(find_sitl() is None, reason="needs ArduCopter SITL in ../shared/sitl (absent here)"),
              # on the emulated flights' worker (tests/conftest.py), beside the other SITL flights: the two
              # workers' wall times balance, and one SITL flight at a time on each worker keeps up at 10x
              pytest.mark.xdist_group("emulated")]

SPEEDUP = 10.0
AGL_M = 40.0
FAULT_ROW = 250  # fly log rows (0.2 s): 50 s into the slope's climb


def _fly_with_fault(tmp_path, name: str, value: float):
    dem = [shared_file("dem", "N39W001.hgt")]
    mission = shared_file("sitl", "calicanto_slope_paper_L8", "calicanto_slope.kml")
    fault = ParamInFlight(tmp_path / "fly.csv", FAULT_ROW, name, value)
    flight = fly_on_sitl(dem, mission, tmp_path, ["--agl", f"{AGL_M:g}", "--controller", "preview", "--no-report"],
                         speedup=SPEEDUP, during=fault, timeout_s=240)
    with open(flight.log, newline="") as fh:
        rows = list(csv.DictReader(fh))
    boot_s = np.array([float(r["boot_s"]) for r in rows])
    sim = read_messages(flight.dataflash, ("SIM",))["SIM"]
    t = sim["TimeUS"] * 1e-6
    with Terrain.open([str(d) for d in dem]) as terrain:
        true_agl = sim["Alt"] - terrain.heights_m(sim["Lat"], sim["Lng"])
    after = t >= boot_s[fault.set_row]
    return flight, rows, boot_s, t[after], true_agl[after], sim["Alt"][after]


def test_a_barometer_step_is_a_safety_stop_that_climbs_on_the_gnss_altitude(tmp_path):
    """+10 m SIM_BARO_GLITCH: ArduCopter's EKF takes it in over ~5 s; following it, the vehicle would sink
    to 30 m and stay there (measured without the check). fly's cross-check with the receiver's altitude
    stops once 5 m have parted for 1 s and climbs on the lower altitude: never below the 30 m the whole
    step gives (less 1 m of the climb under way), back to within 4 m of the wanted height when the hold ends."""
    flight, rows, boot_s, t, agl, _ = _fly_with_fault(tmp_path, "SIM_BARO_GLITCH", 10.0)
    assert flight.exit_code == 13, flight.output[-2000:]
    assert "altitude sources disagree" in flight.output
    assert agl.min() >= AGL_M - 10.0 - 1.0, agl.min()
    stop = np.array([r["state"] == "stop" for r in rows])
    assert np.interp(boot_s[stop][-1], t, agl) >= AGL_M - 4.0
    # the stop's log reads the lower altitude: the receiver's, within its noise and 0.2 s of the climb of the truth
    logged = np.array([float(r["agl_m"]) for r in rows])[stop]
    assert np.max(np.abs(logged - np.interp(boot_s[stop], t, agl))) < 1.5


def test_a_gnss_glitch_is_a_safety_stop_without_descent(tmp_path):
    """SIM_GPS1_GLTCH_X 0.0005 deg (56 m north): the EKF jumps with it; fly's jump check stops at once and
    holds its altitude: the true altitude never falls, and the true height above the ground falls only by
    what the slope (up to 30 %) rises under the 16 m the vehicle brakes over from 8.9 m/s at 2.5 m/s^2."""
    flight, rows, boot_s, t, agl, alt = _fly_with_fault(tmp_path, "SIM_GPS1_GLTCH_X", 0.0005)
    assert flight.exit_code == 13, flight.output[-2000:]
    assert "GNSS position jump" in flight.output
    assert alt.min() >= alt[0] - 0.5, alt.min() - alt[0]
    assert agl.min() >= AGL_M - 0.3 * 16.0, agl.min()
